"""Static and moving structure of a simulated scene as vertical prisms over 2D footprints.

Everything the simulated sensors can see is a *shape*: an oriented box (buildings, facade parts,
cars, buses, cyclists, parked cars) or a circle (poles, tree trunks, pedestrians, bollards),
extruded from a base height (0: the ground; above it for balconies and overhanging storeys) up to
a top height.  A :class:`Shapes` holds many of them as parallel
arrays so that ray casting (:mod:`trackcmp.simulate.sensor`) and rasterising the ground truth
(:func:`rasterise`) are vectorised.

Units: metres and radians; positions in whatever frame the caller says (world or sensor).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .. import se2
from ..geometry import GridGeometry

BOX, CIRCLE = 0, 1


@dataclass
class Shapes:
    """Vertical prisms: ``kind`` BOX or CIRCLE, centre ``(x, y)``, heading ``yaw`` of the box's length axis,
    half extents ``half_length`` / ``half_width`` (a circle's radius is its ``half_length``),
    ``height`` (its top) above the ground, ``reflectivity`` in [0, 1] (the lidar intensity it returns)
    and ``base``, the height of its underside (0 for anything standing on the ground).
    """

    kind: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray
    height: np.ndarray
    reflectivity: np.ndarray
    base: np.ndarray

    def __len__(self) -> int:
        return int(self.x.size)

    @classmethod
    def empty(cls) -> "Shapes":
        return cls.build([], [], [], [], [], [], [], [])

    @classmethod
    def build(cls, kind, x, y, yaw, half_length, half_width, height, reflectivity, base=None) -> "Shapes":
        f = lambda a, t=np.float64: np.asarray(a, dtype=t).reshape(-1)  # noqa: E731
        base = np.zeros(np.asarray(x).size) if base is None else base
        s = cls(f(kind, np.int8), f(x), f(y), f(yaw), f(half_length), f(half_width), f(height), f(reflectivity),
                f(base))
        n = s.x.size
        for fld in fields(cls):
            if getattr(s, fld.name).size != n:
                raise ValueError(f"Shapes.{fld.name} has {getattr(s, fld.name).size} entries; expected {n}")
        if np.any(s.base >= s.height):
            raise ValueError("every shape's base must lie below its top (height)")
        return s

    @classmethod
    def boxes(cls, x, y, yaw, length, width, height, reflectivity=0.5, base=0.0) -> "Shapes":
        """Boxes from full ``length`` x ``width`` (metres), from ``base`` up to ``height``."""
        x = np.asarray(x, dtype=float).reshape(-1)
        n = x.size
        b = lambda a: np.broadcast_to(np.asarray(a, dtype=float), (n,))  # noqa: E731
        return cls.build(np.zeros(n), x, b(y), b(yaw), b(length) / 2, b(width) / 2, b(height), b(reflectivity),
                         b(base))

    @classmethod
    def circles(cls, x, y, radius, height, reflectivity=0.5) -> "Shapes":
        x = np.asarray(x, dtype=float).reshape(-1)
        n = x.size
        b = lambda a: np.broadcast_to(np.asarray(a, dtype=float), (n,))  # noqa: E731
        return cls.build(np.ones(n), x, b(y), np.zeros(n), b(radius), b(radius), b(height), b(reflectivity))

    @classmethod
    def concat(cls, parts) -> "Shapes":
        parts = [p for p in parts if p is not None]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    def select(self, mask) -> "Shapes":
        return Shapes(*(getattr(self, f.name)[mask] for f in fields(self)))

    @property
    def bounding_radius(self) -> np.ndarray:
        """Radius (metres) of the circle about the centre that holds the whole footprint."""
        return np.where(self.kind == BOX, np.hypot(self.half_length, self.half_width), self.half_length)

    def in_frame(self, pose) -> "Shapes":
        """The same shapes expressed in the frame whose world pose is ``pose`` (x, y, yaw)."""
        inv = se2.inverse(np.asarray(pose, dtype=float))
        xy = se2.apply(inv, np.stack([self.x, self.y], axis=-1))
        return Shapes(
            self.kind, xy[:, 0].copy(), xy[:, 1].copy(), se2.wrap_angle(self.yaw + inv[2]),
            self.half_length, self.half_width, self.height, self.reflectivity, self.base,
        )

    def near(self, x: float, y: float, radius: float) -> "Shapes":
        """Broad phase: the shapes whose footprint may come within ``radius`` metres of (x, y)."""
        d = np.hypot(self.x - x, self.y - y) - self.bounding_radius
        return self.select(d <= radius)


def _ranges(lo, hi):
    """Concatenated integer ranges lo[i]..hi[i] (inclusive): (owner index, value)."""
    cnt = np.maximum(hi - lo + 1, 0)
    owner = np.repeat(np.arange(lo.size), cnt)
    start = np.cumsum(cnt) - cnt
    value = np.repeat(lo, cnt) + (np.arange(int(cnt.sum())) - np.repeat(start, cnt))
    return owner, value


def rasterise(shapes: Shapes, geometry: GridGeometry, *, min_height_m: float = 0.0, max_base_m: float = np.inf,
              tolerance_m: float = 1e-4, out: np.ndarray | None = None) -> np.ndarray:
    """Occupancy (rows, cols) uint8 of the footprints of ``shapes`` given in the sensor frame.

    A cell is occupied when its square (closed, grown by ``tolerance_m`` to absorb float rounding)
    intersects a footprint: an exact separating-axis test for boxes and a closest-point test for
    circles.  So every point on or inside a footprint, in particular every true surface return of
    the sensor, lies in an occupied cell.  Shapes whose top is below ``min_height_m`` or whose base is
    above ``max_base_m`` are left out (they do not reach the scan plane or height band).
    """
    g = geometry
    if out is None:
        out = np.zeros(g.shape, dtype=np.uint8)
    keep = (shapes.height >= min_height_m) & (shapes.base <= max_base_m)
    if not keep.all():
        shapes = shapes.select(keep)
    if len(shapes) == 0:
        return out
    res, h, eps = g.resolution_m, g.resolution_m / 2.0, tolerance_m
    c, s = np.cos(shapes.yaw), np.sin(shapes.yaw)
    is_box = shapes.kind == BOX
    hl, hw = shapes.half_length, shapes.half_width
    ex = np.where(is_box, np.abs(hl * c) + np.abs(hw * s), hl)  # half extents of the axis-aligned bound
    ey = np.where(is_box, np.abs(hl * s) + np.abs(hw * c), hl)
    # Candidate cells: those whose closed square meets the bound.
    c0 = np.ceil((shapes.x - ex - eps) / res + g.sensor_col - 0.5).astype(np.int64)
    c1 = np.floor((shapes.x + ex + eps) / res + g.sensor_col + 0.5).astype(np.int64)
    r0 = np.ceil((shapes.y - ey - eps) / res + g.sensor_row - 0.5).astype(np.int64)
    r1 = np.floor((shapes.y + ey + eps) / res + g.sensor_row + 0.5).astype(np.int64)
    c0, r0 = np.maximum(c0, 0), np.maximum(r0, 0)
    c1, r1 = np.minimum(c1, g.cols - 1), np.minimum(r1, g.rows - 1)
    ncol = np.maximum(c1 - c0 + 1, 0)
    nrow = np.maximum(r1 - r0 + 1, 0)
    owner, j = _ranges(np.zeros_like(ncol), ncol * nrow - 1)
    if owner.size == 0:
        return out
    nc = ncol[owner]
    col = c0[owner] + j % nc
    row = r0[owner] + j // nc
    dx = (col - g.sensor_col) * res - shapes.x[owner]
    dy = (row - g.sensor_row) * res - shapes.y[owner]
    co, so = c[owner], s[owner]
    grow = h * (np.abs(co) + np.abs(so)) + eps
    inside_box = (np.abs(co * dx + so * dy) <= hl[owner] + grow) & (np.abs(-so * dx + co * dy) <= hw[owner] + grow)
    qx = np.maximum(np.abs(dx) - h, 0.0)
    qy = np.maximum(np.abs(dy) - h, 0.0)
    inside_circle = qx * qx + qy * qy <= (hl[owner] + eps) ** 2
    hit = np.where(is_box[owner], inside_box, inside_circle)
    out.reshape(-1)[row[hit] * g.cols + col[hit]] = 1
    return out
