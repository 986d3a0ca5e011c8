"""Pose files (KITTI and TUM formats, written atomically), SE(3) -> SE(2), and egomotion sources.

* KITTI: one line per frame, the 12 numbers of the row-major 3x4 matrix [R | t] of T_w_sensor.
* TUM: ``time tx ty tz qx qy qz qw`` per line (seconds, metres, unit quaternion).

Egomotion for the trackers is SE(2): the planar part of each SE(3) pose (:func:`trackcmp.se2.from_matrix`)
then ``T_{t,t-1} = inv(T_w_t) @ T_w_{t-1}`` (:func:`trackcmp.se2.egomotion_from_poses`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import se2
from ..atomic import write_text


def _check_poses(poses) -> np.ndarray:
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (N, 4, 4) matrices; got shape {P.shape}")
    return P


def write_kitti(path, poses) -> Path:
    P = _check_poses(poses)
    write_text(path, "".join(" ".join(f"{v:.9e}" for v in T[:3].reshape(-1)) + "\n" for T in P))
    return Path(path)


def write_tum(path, poses, times_s) -> Path:
    from scipy.spatial.transform import Rotation

    P = _check_poses(poses)
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if len(t) != len(P):
        raise ValueError(f"{len(t)} timestamps for {len(P)} poses")
    q = Rotation.from_matrix(P[:, :3, :3]).as_quat()  # x y z w
    lines = (f"{ti:.9f} {T[0, 3]:.9f} {T[1, 3]:.9f} {T[2, 3]:.9f} {qi[0]:.9f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f}\n"
             for ti, T, qi in zip(t, P, q))
    write_text(path, "".join(lines))
    return Path(path)


def number_lines(path, *, commas: bool = False) -> list[tuple[int, list[float]]]:
    """(line number, numbers) of each non-blank, non-``#`` line of a text file of numbers (pose and
    relation files); a line that is not all numbers is a ValueError naming it.  ``commas``: commas
    separate numbers too."""
    path = Path(path)
    out = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            out.append((k, [float(v) for v in (line.replace(",", " ") if commas else line).split()]))
        except ValueError:
            raise ValueError(f"{path}, line {k}: not a line of numbers") from None
    return out


def read_pose_file(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a KITTI (12 columns) or TUM (8 columns) pose file: (poses (N, 4, 4), times (N,) or None)."""
    from scipy.spatial.transform import Rotation

    path = Path(path)
    rows = [v for _, v in number_lines(path, commas=True)]
    if not rows:
        raise ValueError(f"{path}: no poses")
    widths = {len(r) for r in rows}
    if len(widths) != 1 or widths.pop() not in (8, 12):
        raise ValueError(f"{path}: pose lines must all hold 12 numbers (KITTI 3x4) or 8 (TUM: t x y z qx qy qz qw)")
    a = np.asarray(rows)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{path}: poses hold NaN or infinite values")
    P = np.tile(np.eye(4), (len(a), 1, 1))
    if a.shape[1] == 12:
        P[:, :3, :4] = a.reshape(-1, 3, 4)
        return P, None
    q = a[:, 4:8]
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 1e-9):
        raise ValueError(f"{path}: a TUM line holds a zero quaternion")
    P[:, :3, :3] = Rotation.from_quat(q / norms[:, None]).as_matrix()
    P[:, :3, 3] = a[:, 1:4]
    return P, a[:, 0]


def poses_to_se2(poses) -> np.ndarray:
    """(N, 4, 4) SE(3) poses -> (N, 3) planar poses (x m, y m, yaw rad)."""
    return se2.from_matrix(_check_poses(poses))


def egomotion_from_se3(poses) -> np.ndarray:
    """(N, 4, 4) world poses -> (N, 3) SE(2) egomotion T_{t,t-1} (identity for frame 0)."""
    return se2.egomotion_from_poses(poses_to_se2(poses))


def relative_to_first(poses) -> np.ndarray:
    """Poses re-expressed with the first frame as the world frame (inv(T_0) @ T_t)."""
    P = _check_poses(poses)
    return np.linalg.inv(P[0]) @ P


def perturb_egomotion(egomotion, *, sigma_xy_m: float = 0.0, sigma_yaw_rad: float = 0.0, seed: int = 0,
                      scale: float = 1.0) -> np.ndarray:
    """Egomotion with seeded Gaussian noise (and an optional scale error), to study tracker robustness.

    Every frame after the first gets independent N(0, sigma_xy_m) noise on dx, dy (metres) and
    N(0, sigma_yaw_rad) on dyaw (radians), after scaling the translation by ``scale``.  Frame 0 stays
    the identity (it has no predecessor).
    """
    e = np.array(egomotion, dtype=np.float64)
    if e.ndim != 2 or e.shape[1] != 3:
        raise ValueError(f"egomotion must have shape (N, 3); got {e.shape}")
    if sigma_xy_m < 0 or sigma_yaw_rad < 0:
        raise ValueError(f"noise sigmas must be non-negative; got {sigma_xy_m}, {sigma_yaw_rad}")
    rng = np.random.default_rng(seed)
    n = len(e) - 1
    if n > 0:
        e[1:, :2] *= scale
        e[1:, :2] += rng.normal(0.0, sigma_xy_m, size=(n, 2)) if sigma_xy_m > 0 else 0.0
        e[1:, 2] = se2.wrap_angle(e[1:, 2] + (rng.normal(0.0, sigma_yaw_rad, size=n) if sigma_yaw_rad > 0 else 0.0))
    return e


def integrate_egomotion(egomotion, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(N, 3) world poses from egomotion T_{t,t-1}: T_w_t = T_w_{t-1} @ inv(T_{t,t-1})."""
    e = np.asarray(egomotion, dtype=np.float64)
    poses = np.zeros_like(e)
    poses[0] = start
    for i in range(1, len(e)):
        poses[i] = se2.compose(poses[i - 1], se2.inverse(e[i]))
    return poses
