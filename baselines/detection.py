"""Detection: foreground cells (occupied, visible, not background) segmented into objects.

Cells whose centres are at most ``cluster_distance_m`` apart join one object (single linkage, a
DBSCAN with ``min_samples = 1``): the connected components of the graph of close pairs, found
with a KD-tree, so the distance is exact in metres rather than rounded to a structuring element.  Each object gets a centroid (the mean
of its cell centres, world frame, metres), the spread of its cells (2x2 covariance, m^2) and its
footprint (its cells' centres, world frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from trackcmp.geometry import GridGeometry

from .gridmap import sensor_to_world


@dataclass
class Detections:
    """M objects found in one frame.

    centroids: (M, 2) world frame, metres.
    spreads: (M, 2, 2) covariance of each object's cell centres, m^2 (world frame).
    sizes: (M,) number of cells.
    points: (K, 2) world-frame centres of all the objects' cells, object by object;
        object m owns ``points[offsets[m]:offsets[m + 1]]``.
    offsets: (M + 1,) int.
    """

    centroids: np.ndarray
    spreads: np.ndarray
    sizes: np.ndarray
    points: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.centroids)

    def footprint(self, m: int) -> np.ndarray:
        """Cell centres of object m relative to its centroid, world frame, metres (n, 2)."""
        return self.points[self.offsets[m] : self.offsets[m + 1]] - self.centroids[m]

    @classmethod
    def empty(cls) -> "Detections":
        return cls(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(1, np.int64))


class Segmenter:
    """Segments foreground masks of one grid geometry into :class:`Detections`.

    cluster_distance_m: cells whose centres are at most this far apart (metres) are one object.
    min_cells: objects with fewer cells are dropped (speckle).
    """

    def __init__(self, geometry: GridGeometry, cluster_distance_m: float = 0.45, min_cells: int = 1):
        if cluster_distance_m < 0:
            raise ValueError(f"cluster_distance_m must be >= 0 metres; got {cluster_distance_m}")
        self.geometry = geometry
        self.cluster_distance_m = float(cluster_distance_m)
        self.min_cells = int(min_cells)

    def __call__(self, foreground: np.ndarray, pose) -> Detections:
        """Objects in a (rows, cols) bool foreground mask observed at sensor pose ``pose``."""
        g = self.geometry
        rows, cols = np.nonzero(np.asarray(foreground, bool))
        k = len(rows)
        if k == 0:
            return Detections.empty()
        xs = (cols - g.sensor_col) * g.resolution_m
        ys = (rows - g.sensor_row) * g.resolution_m
        # Single-linkage clusters of the cell centres: the connected components of the graph of
        # pairs closer than the cluster distance (a DBSCAN with min_samples = 1), exact in metres.
        pairs = cKDTree(np.stack([xs, ys], axis=-1)).query_pairs(self.cluster_distance_m * (1 + 1e-9), output_type="ndarray")
        graph = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(k, k))
        n, lab = connected_components(graph, directed=False)
        lab = lab + 1  # labels 1..n, as ndimage would give
        order = np.argsort(lab, kind="stable")
        lab, xs, ys = lab[order], xs[order], ys[order]
        counts = np.bincount(lab, minlength=n + 1)[1:]
        keep = counts >= self.min_cells
        if not keep.any():
            return Detections.empty()
        sx = np.bincount(lab, xs, n + 1)[1:]
        sy = np.bincount(lab, ys, n + 1)[1:]
        sxx = np.bincount(lab, xs * xs, n + 1)[1:]
        syy = np.bincount(lab, ys * ys, n + 1)[1:]
        sxy = np.bincount(lab, xs * ys, n + 1)[1:]
        c = np.maximum(counts, 1)
        mx, my = sx / c, sy / c
        cov = np.empty((n, 2, 2))
        cov[:, 0, 0] = sxx / c - mx * mx
        cov[:, 1, 1] = syy / c - my * my
        cov[:, 0, 1] = cov[:, 1, 0] = sxy / c - mx * my
        # Keep the objects big enough; their cells are contiguous in the label-sorted arrays.
        cell_keep = keep[lab - 1]
        counts_k = counts[keep]
        pts_sensor = np.stack([xs[cell_keep], ys[cell_keep]], axis=-1)
        cen_sensor = np.stack([mx[keep], my[keep]], axis=-1)
        pose = np.asarray(pose, dtype=float)
        cth, sth = np.cos(pose[2]), np.sin(pose[2])
        R = np.array([[cth, -sth], [sth, cth]])
        offsets = np.zeros(len(counts_k) + 1, np.int64)
        np.cumsum(counts_k, out=offsets[1:])
        return Detections(
            centroids=sensor_to_world(pose, cen_sensor),
            spreads=R @ cov[keep] @ R.T,
            sizes=counts_k.astype(np.int64),
            points=sensor_to_world(pose, pts_sensor),
            offsets=offsets,
        )
