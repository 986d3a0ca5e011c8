"""The odometry section of a results file: the egomotion the trackers were given, against the poses.

A sequence stores the sensor's world poses and the per-frame egomotion ``T_{t,t-1}``.  Where the
egomotion is an estimate (e.g. KISS-ICP, ``trackcmp grids --egomotion kiss-icp``) beside reference
poses, it no longer equals the egomotion derived from the poses; the trackers then ran on estimated
motion, and the report shows the trajectory that motion integrates to against the reference, with
its error.  Where the two agree (the poses were integrated from the egomotion, or the egomotion
derived from true poses) there is nothing to show and no section is written.
"""

from __future__ import annotations

import numpy as np

from .. import se2
from ..sequence import Sequence

#: Egomotion within this of the pose-derived one (metres, radians) is taken as derived from the poses.
AGREEMENT_TOLERANCE = 1e-6
#: Trajectories longer than this are subsampled in the results file (the errors use every frame).
MAX_POINTS = 2000


def integrate_egomotion(egomotion: np.ndarray, start_pose: np.ndarray) -> np.ndarray:
    """World poses ``T_w_t = T_w_{t-1} @ inv(T_{t,t-1})`` from per-frame egomotion, frame 0 at ``start_pose``."""
    ego = np.asarray(egomotion, dtype=np.float64)
    poses = np.empty_like(ego)
    poses[0] = start_pose
    for t in range(1, len(ego)):
        poses[t] = se2.compose(poses[t - 1], se2.inverse(ego[t]))
    return poses


def odometry_section(seq: Sequence) -> dict | None:
    """Estimated against reference trajectory and its errors, or None when the egomotion is the poses'."""
    if seq.frames < 2:
        return None
    ego = np.asarray(seq.egomotion, dtype=np.float64)
    ref = np.asarray(seq.poses, dtype=np.float64)
    derived = se2.egomotion_from_poses(ref)
    diff = np.abs(ego[1:] - derived[1:])
    diff[:, 2] = np.abs(se2.wrap_angle(ego[1:, 2] - derived[1:, 2]))
    if diff.max() <= AGREEMENT_TOLERANCE:
        return None
    est = integrate_egomotion(ego, ref[0])
    err = np.hypot(est[:, 0] - ref[:, 0], est[:, 1] - ref[:, 1])
    travelled = float(np.sum(np.hypot(np.diff(ref[:, 0]), np.diff(ref[:, 1]))))
    yaw_err = np.abs(se2.wrap_angle(est[:, 2] - ref[:, 2]))
    step = max(1, int(np.ceil(len(ref) / MAX_POINTS)))
    keep = np.unique(np.r_[np.arange(0, len(ref), step), len(ref) - 1])
    source = seq.provenance.get("egomotion") if isinstance(seq.provenance, dict) else None
    return {
        "label": f"integrated egomotion ({source})" if source else "integrated egomotion",
        "frames": keep.tolist(),
        "estimated": est[keep, :2].tolist(),
        "reference": ref[keep, :2].tolist(),
        "error": err[keep].tolist(),
        "errors": {
            "distance_travelled_m": travelled,
            "final_position_error_m": float(err[-1]),
            "drift_percent_of_distance": float(100.0 * err[-1] / travelled) if travelled > 0 else None,
            "position_rmse_m": float(np.sqrt(np.mean(err**2))),
            "max_position_error_m": float(err.max()),
            "final_yaw_error_deg": float(np.degrees(yaw_err[-1])),
            "per_frame_translation_error_rmse_m": float(np.sqrt(np.mean(np.sum((ego[1:, :2] - derived[1:, :2]) ** 2, axis=1)))),
            "per_frame_rotation_error_rmse_deg": float(np.degrees(np.sqrt(np.mean(diff[:, 2] ** 2)))),
        },
    }
