"""SE(2) rigid transforms in the plane, as (x, y, yaw) triples in metres and radians.

Conventions used everywhere in trackcmp:

* A *pose* ``T_w_t = (x, y, yaw)`` places sensor frame t in the world frame: a point ``p`` in
  sensor coordinates is ``R(yaw) @ p + (x, y)`` in world coordinates.
* The *egomotion* ``T_{t,t-1}`` carries points from sensor frame t-1 into sensor frame t:
  ``p_t = R(dyaw) @ p_{t-1} + (dx, dy)``.  It equals ``inv(T_w_t) @ T_w_{t-1}``.
  For a static sensor it is the identity ``(0, 0, 0)``.

Arrays of transforms have shape ``(..., 3)``; the functions broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.zeros(3)


def wrap_angle(a):
    """Wrap angles (radians) to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _as_xyyaw(T) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape[-1] != 3:
        raise ValueError(f"an SE(2) transform is (x, y, yaw); got an array of shape {T.shape}")
    return T


def compose(A, B) -> np.ndarray:
    """``A @ B``: apply B first, then A."""
    A, B = _as_xyyaw(A), _as_xyyaw(B)
    c, s = np.cos(A[..., 2]), np.sin(A[..., 2])
    out = np.empty(np.broadcast_shapes(A.shape, B.shape))  # filled column by column: np.stack costs more on small arrays
    out[..., 0] = A[..., 0] + c * B[..., 0] - s * B[..., 1]
    out[..., 1] = A[..., 1] + s * B[..., 0] + c * B[..., 1]
    out[..., 2] = wrap_angle(A[..., 2] + B[..., 2])
    return out


def inverse(T) -> np.ndarray:
    T = _as_xyyaw(T)
    c, s = np.cos(T[..., 2]), np.sin(T[..., 2])
    out = np.empty(T.shape)
    out[..., 0] = -(c * T[..., 0] + s * T[..., 1])
    out[..., 1] = -(-s * T[..., 0] + c * T[..., 1])
    out[..., 2] = wrap_angle(-T[..., 2])
    return out


def apply(T, points) -> np.ndarray:
    """Transform points of shape (N, 2) (metres) by a single transform T."""
    T = _as_xyyaw(T)
    p = np.asarray(points, dtype=float)
    c, s = np.cos(T[2]), np.sin(T[2])
    out = np.empty(p.shape[:-1] + (2,))  # (x, y) of each point, whatever else a row holds
    out[..., 0] = c * p[..., 0] - s * p[..., 1] + T[0]
    out[..., 1] = s * p[..., 0] + c * p[..., 1] + T[1]
    return out


def egomotion_from_poses(poses) -> np.ndarray:
    """Per-frame egomotion ``T_{t,t-1} = inv(T_w_t) @ T_w_{t-1}`` from world poses of shape (N, 3).

    Frame 0 has no predecessor and gets the identity.
    """
    poses = _as_xyyaw(poses)
    if poses.ndim != 2:
        raise ValueError(f"poses must have shape (N, 3); got {poses.shape}")
    ego = np.zeros_like(poses)
    if len(poses) > 1:
        ego[1:] = compose(inverse(poses[1:]), poses[:-1])
    return ego


def excursion(poses) -> tuple[float, float]:
    """(metres, radians): the farthest any pose of ``poses`` (N, 3) lies from the first, and the most it has turned from it."""
    P = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0:
        return 0.0, 0.0
    d = np.hypot(P[:, 0] - P[0, 0], P[:, 1] - P[0, 1])
    return float(d.max()), float(np.abs(wrap_angle(P[:, 2] - P[0, 2])).max())


def to_matrix(T) -> np.ndarray:
    """(..., 3) -> homogeneous (..., 3, 3) matrices."""
    T = _as_xyyaw(T)
    c, s = np.cos(T[..., 2]), np.sin(T[..., 2])
    M = np.zeros(T.shape[:-1] + (3, 3))
    M[..., 0, 0], M[..., 0, 1], M[..., 0, 2] = c, -s, T[..., 0]
    M[..., 1, 0], M[..., 1, 1], M[..., 1, 2] = s, c, T[..., 1]
    M[..., 2, 2] = 1.0
    return M


def from_matrix(M) -> np.ndarray:
    """Homogeneous (..., 3, 3) SE(2) or (..., 4, 4) SE(3) matrices -> (..., 3) planar transforms.

    For SE(3) the planar part is taken: x, y of the translation and the yaw of the rotation
    (the rotation about z that best explains how the x axis moves in the plane).
    """
    M = np.asarray(M, dtype=float)
    if M.shape[-2:] not in ((3, 3), (4, 4)):
        raise ValueError(f"expected (..., 3, 3) or (..., 4, 4) matrices; got {M.shape}")
    t = M[..., :2, -1]
    yaw = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    return np.concatenate([t, yaw[..., None]], axis=-1)
