"""Odometry accuracy against reference poses: KITTI relative errors, ATE, drift, and a trajectory plot.

The KITTI metric (kiss-icp's :func:`kiss_icp.metrics.sequence_error`) averages over segments of
100..800 m and is undefined on shorter runs; :func:`relative_error` computes the same quantity over
segment lengths of one's choice (by default scaled to the run), so short recordings are scored too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import atomic
from .poses import relative_to_first


def _rotation_angle(R: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))


def path_length(poses: np.ndarray) -> np.ndarray:
    """Cumulative distance travelled (metres) along (N, 4, 4) poses, starting at 0."""
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)])


def relative_error(reference, estimate, lengths_m=None, step: int = 1) -> dict:
    """KITTI-style relative error over segments: mean translation error (% of segment length) and
    rotation error (deg/m), for segments starting every ``step`` frames.

    lengths_m: segment lengths in metres (default: 10%, 20%, ..., 80% of the reference path, the
    KITTI 100..800 m ladder scaled to the run).  Returns NaN where the path is too short.
    """
    ref, est = np.asarray(reference, float), np.asarray(estimate, float)
    if ref.shape != est.shape or ref.ndim != 3:
        raise ValueError(f"reference {ref.shape} and estimate {est.shape} must both be (N, 4, 4)")
    dist = path_length(ref)
    total = dist[-1]
    if lengths_m is None:
        lengths_m = [total * f for f in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)]
    t_err, r_err = [], []
    for L in lengths_m:
        if not L > 0:
            continue
        for i in range(0, len(ref), step):
            j = int(np.searchsorted(dist, dist[i] + L))
            if j >= len(ref):
                break
            d_ref = np.linalg.inv(ref[i]) @ ref[j]
            d_est = np.linalg.inv(est[i]) @ est[j]
            e = np.linalg.inv(d_est) @ d_ref
            t_err.append(np.linalg.norm(e[:3, 3]) / L)
            r_err.append(_rotation_angle(e[:3, :3]) / L)
    if not t_err:
        return {"translation_pct": float("nan"), "rotation_deg_per_m": float("nan"), "segments": 0}
    return {"translation_pct": 100.0 * float(np.mean(t_err)), "rotation_deg_per_m": float(np.degrees(np.mean(r_err))),
            "segments": len(t_err), "lengths_m": [float(x) for x in lengths_m]}


def _planar(poses: np.ndarray) -> np.ndarray:
    """SE(3) poses flattened to the plane (x, y, yaw; z, roll, pitch zero): what the trackers use."""
    from .. import se2

    p = se2.from_matrix(poses)
    out = np.tile(np.eye(4), (len(p), 1, 1))
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
    out[:, 0, 3], out[:, 1, 3] = p[:, 0], p[:, 1]
    return out


def evaluate(reference, estimate, valid=None) -> dict:
    """All odometry figures of a run against reference poses (both re-based on their first frame).

    Returns translation/rotation relative errors (KITTI's 100..800 m via kiss-icp, and run-scaled
    segments, in 3D and flattened to the plane), ATE/ARE (kiss-icp's aligned absolute trajectory error, metres / radians), end-point
    drift as % of the distance travelled, path lengths and the count of frames marked invalid.
    """
    from kiss_icp.metrics import absolute_trajectory_error, sequence_error

    ref = relative_to_first(np.asarray(reference, float))
    est = relative_to_first(np.asarray(estimate, float))
    if len(ref) != len(est):
        raise ValueError(f"{len(ref)} reference poses for {len(est)} estimated poses")
    if len(ref) < 2:
        raise ValueError("need at least two poses to evaluate odometry")
    kitti_t, kitti_r = sequence_error(ref, est)
    are, ate = absolute_trajectory_error(ref, est)
    rel = relative_error(ref, est)
    rel2 = relative_error(_planar(ref), _planar(est))
    dist = path_length(ref)[-1]
    # Per-frame egomotion T_{t,t-1} (what a tracker is handed) against the reference's, on trusted frames.
    from .. import se2

    e_est = se2.egomotion_from_poses(se2.from_matrix(est))[1:]
    e_ref = se2.egomotion_from_poses(se2.from_matrix(ref))[1:]
    ok = np.ones(len(e_est), bool) if valid is None else np.asarray(valid, bool)[1:] & np.asarray(valid, bool)[:-1]
    d_xy = np.hypot(*(e_est[ok, :2] - e_ref[ok, :2]).T) if ok.any() else np.array([np.nan])
    d_yaw = np.abs(se2.wrap_angle(e_est[ok, 2] - e_ref[ok, 2])) if ok.any() else np.array([np.nan])
    end = float(np.linalg.norm(est[-1, :3, 3] - ref[-1, :3, 3]))
    # What the trackers see is planar: the end-point error in x, y and yaw alone.
    end_xy = float(np.linalg.norm(est[-1, :2, 3] - ref[-1, :2, 3]))
    end_yaw = np.arctan2(est[-1, 1, 0], est[-1, 0, 0]) - np.arctan2(ref[-1, 1, 0], ref[-1, 0, 0])
    end_yaw = float((end_yaw + np.pi) % (2 * np.pi) - np.pi)
    return {
        "frames": int(len(ref)),
        "reference_path_m": float(dist),
        "estimated_path_m": float(path_length(est)[-1]),
        "kitti_translation_pct": float(kitti_t),
        "kitti_rotation_deg_per_m": float(kitti_r),  # kiss-icp returns deg/m already
        "relative_translation_pct": rel["translation_pct"],
        "relative_rotation_deg_per_m": rel["rotation_deg_per_m"],
        "planar_relative_translation_pct": rel2["translation_pct"],
        "planar_relative_rotation_deg_per_m": rel2["rotation_deg_per_m"],
        "ate_m": float(ate),
        "are_rad": float(are),
        "end_error_m": end,
        "drift_pct": 100.0 * end / dist if dist > 0 else float("nan"),
        "planar_end_error_m": end_xy,
        "planar_drift_pct": 100.0 * end_xy / dist if dist > 0 else float("nan"),
        "end_yaw_error_deg": float(np.degrees(end_yaw)),
        "egomotion_xy_rmse_m": float(np.sqrt(np.mean(d_xy**2))),
        "egomotion_yaw_rmse_deg": float(np.degrees(np.sqrt(np.mean(d_yaw**2)))),
        "egomotion_xy_median_m": float(np.median(d_xy)),
        "invalid_frames": int(np.sum(~np.asarray(valid, bool))) if valid is not None else 0,
    }


def plot_trajectories(path, estimate, reference=None, *, title: str = "", labels=("KISS-ICP", "reference")) -> Path:
    """Top view (x, y) of the estimated and reference trajectories, saved as a PNG (written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    est = relative_to_first(np.asarray(estimate, float))
    fig, ax = plt.subplots(figsize=(6, 6), dpi=120)
    if reference is not None:
        ref = relative_to_first(np.asarray(reference, float))
        ax.plot(ref[:, 0, 3], ref[:, 1, 3], "k-", lw=1.5, label=labels[1] or "reference")
    ax.plot(est[:, 0, 3], est[:, 1, 3], "-", color="tab:red", lw=1.2, label=labels[0])
    ax.plot(est[0, 0, 3], est[0, 1, 3], "go", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    return atomic.save_figure(fig, path, bbox_inches="tight")
