"""Static background: the cells that stay occupied, kept in the world frame.

For every world cell the map counts the frames in which the cell was *seen* (visible) and the
frames in which it was seen *occupied*, both with exponential forgetting (``decay`` per update of
that cell) so that a car that parks and later leaves is first learnt and then forgotten.  A cell
is background when it has been seen in at least ``min_observations`` (decayed) frames and was
occupied in at least ``hit_fraction`` of them.  Cells that are occluded now keep their counts:
a wall behind a passing pedestrian stays a wall.

The map is a dense array around the sensor that scrolls (by whole cells) when the sensor drives
away from its centre, so a long drive costs constant memory.  Cells are matched to world cells by
their centres (nearest neighbour), so under rotation the map is aliased at the cell scale.
"""

from __future__ import annotations

import numpy as np

from trackcmp.geometry import GridGeometry

from .gridmap import sensor_to_world


class StaticBackground:
    """Per-world-cell decayed hit / observed counts for one grid geometry.

    hit_fraction: occupied fraction of the observed frames above which a cell is background.
    min_observations: (decayed) observed count a cell needs before it can be background.
    decay: multiplier applied to a cell's counts each frame it is seen (1 = never forget).
    margin_cells: map cells kept on each side beyond the sensor grid's extent.
    """

    def __init__(
        self,
        geometry: GridGeometry,
        hit_fraction: float = 0.8,
        min_observations: float = 3.0,
        decay: float = 0.98,
        margin_cells: int | None = None,
    ):
        if not (0 < hit_fraction <= 1):
            raise ValueError(f"hit_fraction must lie in (0, 1]; got {hit_fraction}")
        if not (0 < decay <= 1):
            raise ValueError(f"decay must lie in (0, 1]; got {decay}")
        self.geometry = geometry
        self.hit_fraction = float(hit_fraction)
        self.min_observations = float(min_observations)
        self.decay = float(decay)
        # n consecutive sightings add up to 1 + d + ... + d^(n-1), not n: compare with that sum.
        n = self.min_observations
        self._min_count = (n if decay == 1 else (1 - decay**n) / (1 - decay)) - 1e-6
        g = geometry
        half = int(np.ceil(np.hypot(g.rows, g.cols) / 2)) + 1  # any rotation of the grid fits
        margin = half if margin_cells is None else int(margin_cells)
        self.size = 2 * (half + margin) + 1
        self.observed = np.zeros((self.size, self.size), np.float32)
        self.hits = np.zeros((self.size, self.size), np.float32)
        # World cell (i, j) (i along y, j along x) lives at array [i - i0, j - j0].
        self.i0 = self.j0 = -(self.size // 2)
        x, y = g.cell_centres()
        self._centres = np.stack([x.ravel(), y.ravel()], axis=-1)
        self._cache_pose: np.ndarray | None = None
        self._cache_index: np.ndarray | None = None

    # -----------------------------------------------------------------------------------------
    def _world_cells(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = sensor_to_world(pose, self._centres)
        res = self.geometry.resolution_m
        j = np.floor(p[:, 0] / res + 0.5).astype(np.int64)
        i = np.floor(p[:, 1] / res + 0.5).astype(np.int64)
        return i, j

    def _recentre(self, i_centre: int, j_centre: int) -> None:
        """Scroll the map so that world cell (i_centre, j_centre) sits in its middle; forgotten cells are dropped."""
        new_i0, new_j0 = i_centre - self.size // 2, j_centre - self.size // 2
        di, dj = new_i0 - self.i0, new_j0 - self.j0
        for name in ("observed", "hits"):
            old = getattr(self, name)
            new = np.zeros_like(old)
            src_i = slice(max(di, 0), self.size + min(di, 0))
            dst_i = slice(max(-di, 0), self.size + min(-di, 0))
            src_j = slice(max(dj, 0), self.size + min(dj, 0))
            dst_j = slice(max(-dj, 0), self.size + min(-dj, 0))
            if src_i.start < src_i.stop and src_j.start < src_j.stop:
                new[dst_i, dst_j] = old[src_i, src_j]
            setattr(self, name, new)
        self.i0, self.j0 = new_i0, new_j0
        self._cache_pose = None

    def map_index(self, pose) -> np.ndarray:
        """Flat map index of the world cell under every sensor cell (rows*cols,), scrolling as needed."""
        pose = np.asarray(pose, dtype=float)
        if self._cache_pose is not None and np.array_equal(pose, self._cache_pose):
            return self._cache_index
        i, j = self._world_cells(pose)
        if i.min() < self.i0 or j.min() < self.j0 or i.max() >= self.i0 + self.size or j.max() >= self.j0 + self.size:
            res = self.geometry.resolution_m
            self._recentre(int(np.floor(pose[1] / res + 0.5)), int(np.floor(pose[0] / res + 0.5)))
        index = (i - self.i0) * self.size + (j - self.j0)
        self._cache_pose, self._cache_index = pose.copy(), index
        return index

    def update(self, pose, frame: np.ndarray) -> None:
        """Count one observation (2, rows, cols) taken at sensor pose ``pose`` (x m, y m, yaw rad)."""
        index = self.map_index(pose)
        vis = frame[0].ravel() > 0
        occ = frame[1].ravel()[vis] > 0
        idx = index[vis]
        obs, hits = self.observed.reshape(-1), self.hits.reshape(-1)
        obs[idx] = obs[idx] * self.decay + 1.0
        hits[idx] = hits[idx] * self.decay + occ
        # A cell that was occupied in nearly every frame it was seen is the world's furniture.

    def mask(self, pose) -> np.ndarray:
        """(rows, cols) bool: which cells of the sensor grid at ``pose`` are background."""
        index = self.map_index(pose)
        obs = self.observed.reshape(-1)[index]
        hits = self.hits.reshape(-1)[index]
        bg = (obs >= self._min_count) & (hits >= self.hit_fraction * obs)
        return bg.reshape(self.geometry.shape)
