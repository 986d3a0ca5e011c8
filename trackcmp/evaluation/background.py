"""Static structure, so that the headline score is about what moves and not about walls.

On a real static-laser recording 0.4 % of the cells are occupied and three quarters of the occupied
visible cell-frames fall on a few dozen wall cells, so an F1 over all visible cells is won by
predicting the walls.  The *dynamic* score leaves static structure out:

* **simulated data**: the simulator's static map (``static`` array: walls, poles, parked cars);
* **real data, static sensor**: the background estimated over the whole sequence: a cell is static
  when it is occupied in more than ``share`` (default :data:`DEFAULT_STATIC_SHARE` = 0.5) of the
  frames in which it is visible;
* **real data, moving sensor**: the same count in the *world* frame: every frame's cells are carried
  into a world grid of the same resolution with the sequence's poses (nearest world cell of each
  cell centre), counted there, and the static world cells are looked up again in each frame.  The
  poses are a registration's, off by a few centimetres and a fraction of a degree in every frame, so a
  wall lands on neighbouring world cells from frame to frame and, counted cell by cell, is occupied in
  fewer than half the frames that see each of them: it would count as dynamic.  So here a world cell
  counts as occupied in a frame when any cell within ``tolerance_m`` of it (a square neighbourhood;
  default :data:`DEFAULT_REGISTRATION_TOLERANCE_M`, the registration's error at the grid's reach) is
  occupied in that frame: *a cell is static structure when its neighbourhood is occupied in more than
  ``share`` of the frames that see it*.

Either map is then grown by ``margin_cells`` cells (a square neighbourhood), so that range noise
that puts a wall's return into the next cell does not count as a moving object.  The estimate uses
only the observations (never a tracker's output) and is computed once per evaluation, so every
tracker is scored on the same cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..geometry import GridGeometry
from ..sequence import OCCUPANCY, VISIBILITY, Sequence

#: A cell occupied in more than this share of the frames in which it is visible is static structure.
DEFAULT_STATIC_SHARE = 0.5
#: Static structure is grown by this many cells before it is left out of the dynamic score.
DEFAULT_STATIC_MARGIN_CELLS = 1
#: Moving sensor: a world cell's neighbourhood of this radius (metres) counts for it, since registered
#: poses put a wall on neighbouring cells from frame to frame: 0.1 m and 1 degree of pose error (a scan
#: matcher's on a poor scene) move a return 9 m away by up to 0.26 m.
DEFAULT_REGISTRATION_TOLERANCE_M = 0.4


def grow(mask: np.ndarray, margin_cells: int) -> np.ndarray:
    """``mask`` (..., rows, cols) bool grown by ``margin_cells`` in the last two axes (square neighbourhood,
    nothing beyond the edges): a separable dilation by shifted ORs, rows then columns (a few times
    faster than a maximum filter on the small margins used here, and it runs once per scored window)."""
    m = np.asarray(mask).astype(bool, copy=False)
    if margin_cells <= 0:
        return m
    out = m.copy()
    for axis in (-2, -1):
        src = out.copy() if axis == -1 else m
        n = out.shape[axis]
        for d in range(1, min(margin_cells, n - 1) + 1):
            lo = [slice(None)] * out.ndim
            hi = [slice(None)] * out.ndim
            lo[axis], hi[axis] = slice(0, n - d), slice(d, n)
            out[tuple(hi)] |= src[tuple(lo)]
            out[tuple(lo)] |= src[tuple(hi)]
    return out


def static_from_counts(occupied: np.ndarray, visible: np.ndarray, share: float) -> np.ndarray:
    """Cells occupied in more than ``share`` of the frames in which they are visible (never visible: not static)."""
    return (visible > 0) & (occupied > share * visible)


@dataclass
class StaticStructure:
    """Where static structure lies in each frame: from the simulator's map or a background estimate.

    source: ``simulator``, ``background, static sensor`` or ``background, moving sensor (world frame)``;
    share, margin_cells: the estimate's rule (see the module docstring).
    """

    source: str
    share: float
    margin_cells: int
    geometry: GridGeometry
    tolerance_cells: int = 0  # moving sensor: the neighbourhood (cells) whose occupancy counts for a world cell
    cells: np.ndarray | None = None  # static sensor: (rows, cols) bool, already grown
    world: np.ndarray | None = None  # moving sensor: (nx, ny) bool world grid, already grown
    world_origin: np.ndarray | None = None  # (x, y) metres of world cell (0, 0)'s lower corner

    def masks(self, static_map: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        """(L, rows, cols) bool static cells of L frames.

        static_map: the simulator's (L, rows, cols) map of those frames (source ``simulator``);
        poses: (L, 3) their sensor poses (moving-sensor background).
        """
        L = len(poses)
        if self.source == "simulator":
            return grow(np.asarray(static_map) > 0, self.margin_cells)
        if self.cells is not None:
            return np.broadcast_to(self.cells, (L,) + self.cells.shape)
        flat, inside = _world_cells(self.geometry, poses, self.world_origin, self.world.shape)
        out = np.zeros(flat.shape, bool)
        out[inside] = self.world.reshape(-1)[flat[inside]]
        return out.reshape((L,) + self.geometry.shape)

    def describe(self) -> str:
        if self.source == "simulator":
            return f"the simulator's static map, grown by {self.margin_cells} cell(s)"
        near = (f" (a cell counting as occupied where any cell within {self.tolerance_cells} of it is: registration error)"
                if self.tolerance_cells else "")
        return (f"{self.source}: cells occupied in more than {self.share:.0%} of the frames in which they are visible{near}, "
                f"grown by {self.margin_cells} cell(s)")

    def to_dict(self) -> dict:
        d = {"source": self.source, "share": self.share, "margin_cells": self.margin_cells, "rule": self.describe()}
        if self.tolerance_cells:
            d["tolerance_cells"] = self.tolerance_cells
        if self.cells is not None:
            d["static_cells"] = int(self.cells.sum())
        if self.world is not None:
            d["static_world_cells"] = int(self.world.sum())
        return d


def _world_cells(geometry: GridGeometry, poses: np.ndarray, origin: np.ndarray, shape: tuple[int, int],
                 with_xy: bool = False):
    """Flat world-grid index (L, rows*cols) of every cell centre of L frames, and whether it is inside
    (and, with_xy, the world cell's two indices)."""
    xs, ys = geometry.cell_centres()
    pts = np.stack([xs.ravel(), ys.ravel()], axis=-1)  # (P, 2) sensor frame
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    wx = poses[:, 0:1] + c * pts[None, :, 0] - s * pts[None, :, 1]
    wy = poses[:, 1:2] + s * pts[None, :, 0] + c * pts[None, :, 1]
    res = geometry.resolution_m
    ix = np.floor((wx - origin[0]) / res).astype(np.int64)
    iy = np.floor((wy - origin[1]) / res).astype(np.int64)
    inside = (ix >= 0) & (ix < shape[0]) & (iy >= 0) & (iy < shape[1])
    flat = np.where(inside, ix * shape[1] + iy, 0)
    return (flat, inside, ix, iy) if with_xy else (flat, inside)


def _near_occupied(frame: np.ndarray, ix: np.ndarray, iy: np.ndarray, shape: tuple[int, int], radius: int) -> np.ndarray:
    """Flat world cells within ``radius`` cells (square) of an occupied cell, once per frame: the
    occupied cells' frame index and world indices in, one entry per (frame, world cell) out."""
    d = np.arange(-radius, radius + 1)
    ox, oy = np.meshgrid(d, d, indexing="ij")
    jx = ix[:, None] + ox.ravel()[None, :]
    jy = iy[:, None] + oy.ravel()[None, :]
    ok = (jx >= 0) & (jx < shape[0]) & (jy >= 0) & (jy < shape[1])
    size = shape[0] * shape[1]
    key = np.unique(np.broadcast_to(frame[:, None], jx.shape)[ok].astype(np.int64) * size + (jx * shape[1] + jy)[ok])
    return key % size


def estimate_static(seq: Sequence, *, moving: bool, share: float = DEFAULT_STATIC_SHARE,
                    margin_cells: int = DEFAULT_STATIC_MARGIN_CELLS, chunk_frames: int = 512,
                    tolerance_m: float = DEFAULT_REGISTRATION_TOLERANCE_M) -> StaticStructure:
    """Static structure of ``seq``: its simulator map where stored, else the background estimate
    (tolerance_m: a moving sensor's registration tolerance, see the module docstring)."""
    if not (0.0 < share < 1.0):
        raise ValueError(f"the static share must lie strictly between 0 and 1; got {share}")
    if margin_cells < 0:
        raise ValueError(f"the static margin must be >= 0 cells; got {margin_cells}")
    g = seq.geometry
    if seq.static_map is not None:
        return StaticStructure("simulator", share, margin_cells, g)
    n = seq.frames
    if not moving:
        occ = np.zeros(g.shape, np.int64)
        vis = np.zeros(g.shape, np.int64)
        for a in range(0, n, chunk_frames):
            grids = np.asarray(seq.grids[a : a + chunk_frames])
            vis += grids[:, VISIBILITY].sum(axis=0, dtype=np.int64)
            occ += grids[:, OCCUPANCY].sum(axis=0, dtype=np.int64)
        cells = grow(static_from_counts(occ, vis, share), margin_cells)
        return StaticStructure("background, static sensor", share, margin_cells, g, cells=cells)
    poses = np.asarray(seq.poses, dtype=np.float64)
    reach = float(np.hypot(g.x_max_m - g.x_min_m, g.y_max_m - g.y_min_m))
    origin = poses[:, :2].min(axis=0) - reach
    shape = tuple(int(v) for v in np.ceil((poses[:, :2].max(axis=0) + reach - origin) / g.resolution_m) + 1)
    if shape[0] * shape[1] > 200_000_000:
        raise ValueError(f"{seq.path}: the trajectory spans {shape[0]} x {shape[1]} world cells, too many for the background estimate")
    if not (tolerance_m >= 0):
        raise ValueError(f"the registration tolerance must be >= 0 metres; got {tolerance_m}")
    radius = int(np.floor(tolerance_m / g.resolution_m + 1e-9))
    occ = np.zeros(shape[0] * shape[1], np.int64)
    vis = np.zeros_like(occ)
    step = max(1, chunk_frames // 4)
    for a in range(0, n, step):
        grids = np.asarray(seq.grids[a : a + step])
        flat, inside, ix, iy = _world_cells(g, poses[a : a + step], origin, shape, with_xy=True)
        v = grids[:, VISIBILITY].reshape(len(grids), -1) > 0
        o = grids[:, OCCUPANCY].reshape(len(grids), -1) > 0
        vis += np.bincount(flat[inside & v], minlength=vis.size)
        if radius == 0:
            occ += np.bincount(flat[inside & o], minlength=occ.size)
        else:
            f, _ = np.nonzero(inside & o)
            occ += np.bincount(_near_occupied(f, ix[inside & o], iy[inside & o], shape, radius), minlength=occ.size)
    world = grow(static_from_counts(occ, vis, share).reshape(shape), margin_cells)
    return StaticStructure("background, moving sensor (world frame)", share, margin_cells, g, tolerance_cells=radius,
                           world=world, world_origin=origin)
