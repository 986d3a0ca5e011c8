"""Detection: foreground cells (occupied, visible, not background) segmented into objects.

Cells whose centres are at most ``cluster_distance_m`` apart join one object (single linkage, a
DBSCAN with ``min_samples = 1``), exactly in metres: ``scipy.ndimage.label`` joins the
8-neighbourhood, and labels linked by any longer cell offset within the distance are merged.
Each object gets a centroid (the mean of its cell centres, world frame, metres) and a footprint
(its cells' centres, world frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from trackcmp.geometry import GridGeometry

from .gridmap import sensor_to_world


@dataclass
class Detections:
    """M objects found in one frame.

    centroids: (M, 2) world frame, metres.
    sizes: (M,) number of cells.
    points: (K, 2) world-frame centres of all the objects' cells, object by object;
        object m owns ``points[offsets[m]:offsets[m + 1]]``.
    offsets: (M + 1,) int.
    flat_cells: (K,) flat index (row * cols + col) of the same cells in the sensor grid they were seen in.
    """

    centroids: np.ndarray
    sizes: np.ndarray
    points: np.ndarray
    offsets: np.ndarray
    flat_cells: np.ndarray
    _relative: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.centroids)

    def anchor_footprints(self, anchors: np.ndarray) -> None:
        """Make :meth:`footprint` relative to ``anchors`` (M, 2), world metres, instead of the centroids.

        A track anchors its footprint at its *filtered* position, so that drawing it there
        reproduces exactly the cells just seen.
        """
        sizes = np.diff(self.offsets)
        self._relative = self.points - np.repeat(np.asarray(anchors, float), sizes, axis=0)
        self._relative.flags.writeable = False

    def footprint(self, m: int) -> np.ndarray:
        """Cell centres of object m relative to its centroid, world frame, metres (n, 2) (a read-only view)."""
        if self._relative is None:
            sizes = np.diff(self.offsets)
            self._relative = self.points - np.repeat(self.centroids, sizes, axis=0)
            self._relative.flags.writeable = False
        return self._relative[self.offsets[m] : self.offsets[m + 1]]

    def merged(self, group: np.ndarray) -> "Detections":
        """These detections with those of equal ``group`` (M,) int joined into one object each.

        The merged objects are numbered by their smallest member, in order; a centroid is the mean of
        all its cells (a car seen as two segments, a walker's two legs: one object, one centroid)."""
        group = np.asarray(group, np.int64)
        if len(group) != len(self):
            raise ValueError(f"one group per detection expected ({len(self)}); got {len(group)}")
        if len(self) == 0:
            return self
        _, first, inverse = np.unique(group, return_index=True, return_inverse=True)
        rank = np.argsort(np.argsort(first, kind="stable"), kind="stable")  # groups numbered by their first member
        new = rank[inverse]
        if len(first) == len(self) and np.array_equal(new, np.arange(len(self))):
            return self
        sizes = np.diff(self.offsets)
        cell_group = np.repeat(new, sizes)
        order = np.argsort(cell_group, kind="stable")
        counts = np.bincount(new, weights=sizes, minlength=len(first)).astype(np.int64)
        points = self.points[order]
        offsets = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        cg = cell_group[order]
        cx = np.bincount(cg, points[:, 0], len(counts)) / counts
        cy = np.bincount(cg, points[:, 1], len(counts)) / counts
        return Detections(np.stack([cx, cy], axis=-1), counts, points, offsets, self.flat_cells[order])

    def extents(self) -> np.ndarray:
        """(M,) largest distance of an object's cell centre from its centroid, metres."""
        if len(self) == 0:
            return np.zeros(0)
        sizes = np.diff(self.offsets)
        d = np.hypot(*(self.points - np.repeat(self.centroids, sizes, axis=0)).T)
        return np.maximum.reduceat(d, self.offsets[:-1]) if len(d) else np.zeros(len(self))

    @classmethod
    def empty(cls) -> "Detections":
        return cls(np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(1, np.int64), np.zeros(0, np.int64))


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
        # Cell offsets within the cluster distance, one of each +/- pair; the 8-neighbourhood is
        # joined by ndimage.label, the longer links below by merging labels.
        r = cluster_distance_m / geometry.resolution_m + 1e-9
        k = int(np.floor(r))
        links = [(dr, dc) for dr in range(0, k + 1) for dc in range(-k, k + 1) if (dr > 0 or dc > 0) and dr * dr + dc * dc <= r * r]
        self.eight_connected = r >= np.sqrt(2)
        if self.eight_connected:
            links = [(dr, dc) for dr, dc in links if max(abs(dr), abs(dc)) > 1]
            self.structure = np.ones((3, 3), bool)
        else:
            # Below a diagonal step only some neighbours join: 4-connectivity when r >= 1, none below.
            self.structure = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool) if r >= 1 else np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0]], bool)
            links = []
        self.links = links
        self._link_dr = np.array([d[0] for d in links], np.int64)
        self._link_dc = np.array([d[1] for d in links], np.int64)

    def _labels(self, fg: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, int]:
        """Cluster label (1..n) of every foreground cell (rows, cols), and n."""
        labels, n = ndimage.label(fg, structure=self.structure)
        lab = labels[rows, cols]
        if n < 2 or not self.links:
            return lab, n
        H, W = labels.shape
        # Every foreground cell looks along each long link for a foreground cell of another label.
        rr = rows[:, None] + self._link_dr[None, :]
        cc = cols[:, None] + self._link_dc[None, :]
        ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        other = np.zeros(rr.shape, labels.dtype)
        other[ok] = labels[rr[ok], cc[ok]]
        linked = (other > 0) & (other != lab[:, None])
        if not linked.any():
            return lab, n
        # Labels that touch through a long link are one object: union-find over the (few) linked
        # pairs, each set rooted at its smallest label; then the sets are numbered in that order
        # (background 0 stays 0).
        i = np.broadcast_to(lab[:, None], other.shape)[linked].astype(np.int64)
        j = other[linked].astype(np.int64)
        parent = list(range(n + 1))

        def find(x: int) -> int:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for key in np.unique(np.minimum(i, j) * (n + 1) + np.maximum(i, j)).tolist():
            ri, rj = find(key // (n + 1)), find(key % (n + 1))
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
        roots = np.array([find(x) for x in range(n + 1)])
        is_root = roots == np.arange(n + 1)
        number = np.cumsum(is_root) - 1  # the rank of each root among the roots
        return number[roots][lab], int(is_root.sum()) - 1

    def __call__(self, foreground: np.ndarray, pose, structure: np.ndarray | None = None, max_structure_fraction: float = 0.5) -> Detections:
        """Objects in a (rows, cols) bool mask observed at sensor pose ``pose``.

        structure: optional (rows, cols) bool mask of known static structure (background) among
            the mask's cells.  Clusters are formed over all cells; a cluster of which at least
            ``max_structure_fraction`` is structure is an extension of that structure (a wall
            coming into view) and is dropped; from the others the structure cells are removed.
        """
        g = self.geometry
        fg = np.asarray(foreground, bool)
        if not fg.any():
            return Detections.empty()
        rows, cols = np.nonzero(fg)
        lab, n = self._labels(fg, rows, cols)
        if structure is not None:
            is_structure = np.asarray(structure, bool)[rows, cols]
            if is_structure.any():
                frac = np.bincount(lab, is_structure, n + 1) / np.maximum(np.bincount(lab, minlength=n + 1), 1)
                keep_cell = ~is_structure & (frac[lab] < max_structure_fraction)
                rows, cols, lab = rows[keep_cell], cols[keep_cell], lab[keep_cell]
                if len(lab) == 0:
                    return Detections.empty()
        xs = (cols - g.sensor_col) * g.resolution_m
        ys = (rows - g.sensor_row) * g.resolution_m
        order = np.argsort(lab, kind="stable")
        lab, xs, ys = lab[order], xs[order], ys[order]
        flat = (rows * g.cols + cols)[order]
        counts = np.bincount(lab, minlength=n + 1)[1:]
        keep = counts >= self.min_cells
        if not keep.any():
            return Detections.empty()
        sx = np.bincount(lab, xs, n + 1)[1:]
        sy = np.bincount(lab, ys, n + 1)[1:]
        c = np.maximum(counts, 1)
        mx, my = sx / c, sy / c
        # Keep the objects big enough; their cells are contiguous in the label-sorted arrays.
        cell_keep = keep[lab - 1]
        counts_k = counts[keep]
        pts_sensor = np.stack([xs[cell_keep], ys[cell_keep]], axis=-1)
        cen_sensor = np.stack([mx[keep], my[keep]], axis=-1)
        pose = np.asarray(pose, dtype=float)
        offsets = np.zeros(len(counts_k) + 1, np.int64)
        np.cumsum(counts_k, out=offsets[1:])
        return Detections(
            centroids=sensor_to_world(pose, cen_sensor),
            sizes=counts_k.astype(np.int64),
            points=sensor_to_world(pose, pts_sensor),
            flat_cells=flat[cell_keep],
            offsets=offsets,
        )


def pair_legs(dets: Detections, pair_distance_m: float, leg_radius_m: float) -> np.ndarray:
    """(M,) group of every detection: leg-sized detections (every cell within ``leg_radius_m`` of the
    centroid) are paired, nearest pairs first and each at most once, when their centroids are at most
    ``pair_distance_m`` apart (a walker's two legs); every other detection is a group of its own."""
    m = len(dets)
    group = np.arange(m)
    if m < 2 or pair_distance_m <= 0:
        return group
    small = np.flatnonzero(dets.extents() <= leg_radius_m)
    if len(small) < 2:
        return group
    c = dets.centroids[small]
    d = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
    i, j = np.nonzero(np.triu(d <= pair_distance_m, 1))
    if len(i) == 0:
        return group
    used = np.zeros(len(small), bool)
    for k in np.argsort(d[i, j], kind="stable").tolist():
        a, b = int(i[k]), int(j[k])
        if not (used[a] or used[b]):
            used[a] = used[b] = True
            group[small[b]] = small[a]
    return group
