"""The odometry section of a results file: the egomotion the trackers were given, against the poses.

A sequence stores the sensor's world poses and the per-frame egomotion ``T_{t,t-1}``.  Where the
egomotion is an estimate (e.g. KISS-ICP, ``trackcmp grids --egomotion kiss-icp``) beside reference
poses, it no longer equals the egomotion derived from the poses; the trackers then ran on estimated
motion, and the report shows the trajectory that motion integrates to against the reference, with
its error.  Where the two agree (the poses were integrated from the egomotion, or the egomotion
derived from true poses) there is nothing to show and no section is written.

The trackers' egomotion can also come from a file (``trackcmp evaluate --egomotion FILE``, e.g. the
``egomotion.txt`` or pose file of ``trackcmp odometry``): the same grids, masks and truth are scored,
only the motion the trackers are told differs, and the section compares that motion with the poses.
"""

from __future__ import annotations

import numpy as np

from .. import se2
from ..odometry.poses import integrate_egomotion
from ..sequence import Sequence

#: Egomotion within this of the pose-derived one (metres, radians) is taken as derived from the poses.
AGREEMENT_TOLERANCE = 1e-6
#: Trajectories longer than this are subsampled in the results file (the errors use every frame).
MAX_POINTS = 2000


def load_egomotion(path, frames: int) -> np.ndarray:
    """(frames, 3) egomotion T_{t,t-1} (dx m, dy m, dyaw rad) from a file, for a sequence of ``frames``.

    Reads ``trackcmp odometry``'s ``egomotion.txt`` (columns ``time_s dx_m dy_m dyaw_rad valid``, or
    just ``dx_m dy_m dyaw_rad``) or a KITTI / TUM pose file (converted to SE(2) egomotion).  The
    file must cover every frame of the sequence; extra lines are an error too, since they mean the
    file belongs to another recording.
    """
    from pathlib import Path

    from ..odometry.poses import egomotion_from_se3, read_pose_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"egomotion file {path} does not exist")
    rows = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if line:
            try:
                rows.append([float(v) for v in line.replace(",", " ").split()])
            except ValueError:
                raise ValueError(f"{path}, line {k}: not a line of numbers") from None
    widths = {len(r) for r in rows}
    if not rows:
        raise ValueError(f"{path}: no egomotion lines")
    if len(widths) != 1:
        raise ValueError(f"{path}: lines of different lengths {sorted(widths)}")
    width = widths.pop()
    if width in (8, 12):
        ego = egomotion_from_se3(read_pose_file(path)[0])
    elif width in (3, 5):
        a = np.asarray(rows, dtype=np.float64)
        ego = a[:, :3] if width == 3 else a[:, 1:4]
    else:
        raise ValueError(f"{path}: {width} numbers a line; expected egomotion (dx dy dyaw, or time dx dy dyaw valid) "
                         "or poses (KITTI 12, TUM 8)")
    if len(ego) != frames:
        raise ValueError(f"{path} holds {len(ego)} frames of egomotion; the sequence has {frames}")
    if not np.all(np.isfinite(ego)):
        raise ValueError(f"{path}: egomotion holds NaN or infinite values")
    return ego


def scene_starts(seq: Sequence) -> np.ndarray:
    """Frames where a new scene begins: 0, and the first frame of each world of a pooled sequence
    (``trackcmp simulate worlds`` lists them in the provenance).  A scene's first frame carries the
    identity egomotion by design, whatever its pose: that is a cut, not motion."""
    starts = {0}
    prov = seq.provenance if isinstance(seq.provenance, dict) else {}
    for w in prov.get("worlds") or []:
        frames = w.get("frames") if isinstance(w, dict) else None
        if frames:
            starts.add(int(frames[0]))
    return np.array(sorted(s for s in starts if 0 <= s < seq.frames), dtype=np.int64)


def odometry_section(seq: Sequence, egomotion: np.ndarray | None = None, source: str | None = None) -> dict | None:
    """Estimated against reference trajectory and its errors, or None when the egomotion is the poses'.

    egomotion: the motion the trackers were given, if not the sequence's own (then ``source`` names it).
    Each scene (:func:`scene_starts`) is integrated from its own first reference pose.
    """
    if seq.frames < 2:
        return None
    ego = np.asarray(seq.egomotion if egomotion is None else egomotion, dtype=np.float64)
    ref = np.asarray(seq.poses, dtype=np.float64)
    derived = se2.egomotion_from_poses(ref)
    starts = scene_starts(seq)
    linked = np.ones(seq.frames, bool)  # frames whose egomotion links them to the frame before
    linked[starts] = False
    if not linked.any():
        return None
    diff = np.abs(ego - derived)
    diff[:, 2] = np.abs(se2.wrap_angle(ego[:, 2] - derived[:, 2]))
    diff = diff[linked]
    if diff.max() <= AGREEMENT_TOLERANCE:
        return None
    est = np.empty_like(ref)
    ends = np.r_[starts[1:], seq.frames]
    for a, b in zip(starts, ends):
        est[a:b] = integrate_egomotion(ego[a:b], ref[a])
    err = np.hypot(est[:, 0] - ref[:, 0], est[:, 1] - ref[:, 1])
    travelled = float(np.sum(np.hypot(derived[linked, 0], derived[linked, 1])))
    yaw_err = np.abs(se2.wrap_angle(est[:, 2] - ref[:, 2]))
    step = max(1, int(np.ceil(len(ref) / MAX_POINTS)))
    keep = np.unique(np.r_[np.arange(0, len(ref), step), len(ref) - 1])
    if source is None and isinstance(seq.provenance, dict):
        source = seq.provenance.get("egomotion")
    return {
        "label": f"integrated egomotion ({source})" if source else "integrated egomotion",
        "frames": keep.tolist(),
        "estimated": est[keep, :2].tolist(),
        "reference": ref[keep, :2].tolist(),
        "error": err[keep].tolist(),
        "errors": {
            "distance_travelled_m": travelled,
            "final_position_error_m": float(err[-1]),
            # the scenes' end errors over the whole distance (one scene: the final error over the path)
            "drift_percent_of_distance": float(100.0 * err[ends - 1].sum() / travelled) if travelled > 0 else None,
            "position_rmse_m": float(np.sqrt(np.mean(err**2))),
            "max_position_error_m": float(err.max()),
            "final_yaw_error_deg": float(np.degrees(yaw_err[-1])),
            "per_frame_translation_error_rmse_m": float(np.sqrt(np.mean(np.sum((ego[linked, :2] - derived[linked, :2]) ** 2, axis=1)))),
            "per_frame_rotation_error_rmse_deg": float(np.degrees(np.sqrt(np.mean(diff[:, 2] ** 2)))),
        },
    }
