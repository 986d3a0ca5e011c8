"""What both scenarios share: the per-frame output and the ground-truth helpers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se2
from ..geometry import GridGeometry
from ..sequence import OBJECT_CLASSES, OBJECT_DTYPE

STATIC_CLASS = OBJECT_CLASSES.index("static")
STATIC_ID_BASE = 1_000_000_000  # ids of static objects (parked cars) start here; road users count from 0


@dataclass
class SimFrame:
    """One simulated frame.

    time_s: seconds since the first frame; pose: sensor pose T_w_t (x m, y m, yaw rad) in the world;
    grid: (2, rows, cols) uint8 visibility/occupancy ray-traced from the (noisy) scan;
    truth: (rows, cols) uint8 unoccluded occupancy y_t in the sensor frame;
    objects: OBJECT_DTYPE, world frame, the objects near the grid;
    scan: (beams,) float64 ranges in metres (inf = no return) at the simulator's ``scan_angles``;
    cloud: (P, 4) float32 x y z intensity in the sensor frame, or None for a 2D sensor;
    tilt: the lidar's (roll, pitch) in radians against the level vehicle pose (driving), or None;
    surface: visible-surface truth labels, each object ray-traced alone (:mod:`.surface`);
    static: the static structure's cells (walls, poles, parked cars), part of ``truth``.
    """

    index: int
    time_s: float
    pose: np.ndarray
    grid: np.ndarray
    truth: np.ndarray
    objects: np.ndarray
    scan: np.ndarray
    cloud: np.ndarray | None = None
    tilt: np.ndarray | None = None  # (roll, pitch) of the lidar in radians, driving only
    surface: np.ndarray | None = None  # (rows, cols) uint16 visible-surface labels (trackcmp.simulate.surface)
    static: np.ndarray | None = None  # (rows, cols) uint8 static structure alone, rasterised like truth


def near_grid(x, y, pose, geometry: GridGeometry, margin_m: float) -> np.ndarray:
    """Mask of world points (x, y) inside the grid's extent grown by ``margin_m`` metres, in sensor frame ``pose``."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size == 0:
        return np.zeros(0, bool)
    p = se2.apply(se2.inverse(np.asarray(pose, dtype=float)), np.stack([x, y], axis=-1))
    g = geometry
    return (
        (p[:, 0] >= g.x_min_m - margin_m) & (p[:, 0] <= g.x_max_m + margin_m)
        & (p[:, 1] >= g.y_min_m - margin_m) & (p[:, 1] <= g.y_max_m + margin_m)
    )


def static_objects(ids, x, y, yaw, length, width) -> np.ndarray:
    """OBJECT_DTYPE records of class ``static`` (parked cars), at rest."""
    out = np.zeros(len(ids), OBJECT_DTYPE)
    out["id"], out["cls"] = ids, STATIC_CLASS
    out["x"], out["y"], out["yaw"] = x, y, yaw
    out["length"], out["width"] = length, width
    return out
