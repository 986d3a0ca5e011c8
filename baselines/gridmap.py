"""Moving between the sensor grid and the world: poses from egomotion, cell centres, grid warps.

The trackers keep their state (background map, tracks) in a *world* frame: the sensor frame of the
first step after ``reset``.  Each step's egomotion ``T_{t,t-1}`` (see :mod:`trackcmp.se2`) updates
the sensor pose ``T_w_t = T_w_{t-1} @ inv(T_{t,t-1})``.
"""

from __future__ import annotations

import numpy as np

from trackcmp import se2
from trackcmp.geometry import GridGeometry
from trackcmp.tracker import check_frame as tracker_check_frame


def check_egomotion(egomotion, step_index: int, require: bool) -> np.ndarray:
    """The egomotion of one step as a finite (3,) array; ``None`` means a standstill unless ``require``.

    Raises ValueError when the sensor is declared moving (``require``) but no egomotion came, or
    when the egomotion is not three finite numbers.
    """
    if egomotion is None:
        if require and step_index > 0:
            raise ValueError(
                f"step {step_index}: no egomotion given for a moving sensor; pass T_(t,t-1) = (dx m, dy m, dyaw rad) "
                "every step (or configure the tracker for a static sensor)"
            )
        return se2.IDENTITY.copy()
    e = np.asarray(egomotion, dtype=np.float64).reshape(-1)
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise ValueError(f"step {step_index}: egomotion must be three finite numbers (dx m, dy m, dyaw rad); got {egomotion!r}")
    return e


def check_frame(frame, geometry: GridGeometry, step_index: int) -> np.ndarray:
    """A (2, rows, cols) observation as uint8 {0, 1}; raises ValueError/TypeError naming the problem
    (the protocol's checks, :func:`trackcmp.tracker.check_frame`)."""
    g = tracker_check_frame(frame, geometry.shape, f"step {step_index}: ")
    return (g > 0).astype(np.uint8, copy=False)


def advance_pose(pose: np.ndarray, egomotion: np.ndarray) -> np.ndarray:
    """``T_w_t`` from ``T_w_{t-1}`` and the egomotion ``T_{t,t-1}``."""
    return se2.compose(pose, se2.inverse(egomotion))


def sensor_to_world(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) points, metres, from the sensor frame at ``pose`` into the world frame."""
    return se2.apply(pose, points)


def world_to_sensor(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    return se2.apply(se2.inverse(pose), points)


def rotate_covariances(covs: np.ndarray, yaw: float) -> np.ndarray:
    """(N, 2, 2) covariances rotated by ``yaw`` radians: R C R^T."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    return R @ covs @ R.T


class GridWarp:
    """Nearest-neighbour warps of grids between consecutive sensor frames of one geometry."""

    def __init__(self, geometry: GridGeometry):
        self.geometry = geometry
        x, y = geometry.cell_centres()
        self._centres = np.stack([x.ravel(), y.ravel()], axis=-1)

    def previous_cells(self, egomotion) -> tuple[np.ndarray, np.ndarray]:
        """For every cell of frame t, the flat index of the frame t-1 cell it came from, and whether it lies on the grid."""
        g = self.geometry
        src = se2.apply(se2.inverse(np.asarray(egomotion, dtype=float)), self._centres)
        row, col, inside = g.cell_of(src[:, 0], src[:, 1])
        flat = np.where(inside, row * g.cols + col, 0)
        return flat, inside

    def warp(self, grid: np.ndarray, egomotion, fill=0) -> np.ndarray:
        """A grid (..., rows, cols) of frame t-1 resampled in frame t; cells coming from off-grid get ``fill``."""
        e = np.asarray(egomotion, dtype=float)
        if not np.any(e):
            return grid.copy()
        flat, inside = self.previous_cells(e)
        lead = grid.shape[:-2]
        src = grid.reshape(lead + (-1,))
        out = np.where(inside, src[..., flat], fill).astype(grid.dtype, copy=False)
        return out.reshape(grid.shape)
