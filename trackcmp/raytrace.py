"""Ray-traced visibility/occupancy grids from 2D scans and 3D point clouds.

The rule is the paper's: a cell in which a return ends is *occupied*; every cell a beam crosses
on its way from the sensor to its return is *visible* (free unless some return ends in it);
cells beyond the return, and cells no beam reaches, are *unobserved*.  A beam with no return
(range ``inf`` or beyond ``max_range_m``) clears the cells up to ``max_range_m`` and marks nothing
occupied.

Output grids are ``uint8`` arrays of shape ``(2, rows, cols)`` with channels in the order of
:data:`trackcmp.sequence.CHANNELS`: ``[0] = visibility``, ``[1] = occupancy``, so that
``occupancy <= visibility`` everywhere.

Speed: for a given sensor (beam angles) and grid, the cells each beam traverses, with the
distance at which the beam enters them, are computed once (a grid traversal in the manner of
Amanatides & Woo) and cached.  Tracing a scan is then one vectorised comparison of entry
distances against ranges.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .geometry import GridGeometry

VISIBILITY, OCCUPANCY = 0, 1


def _check_vector(name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a real numeric array; got dtype {a.dtype}")
    if a.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional (one value per beam); got shape {a.shape}")
    return a.astype(np.float64, copy=False)


def validate_scan(angles_rad, ranges_m, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Check a scan and return (angles, ranges) as float64; raises with the reason when it is bad.

    ``+inf`` ranges are legal (no return); NaN and negative ranges are not.
    """
    angles = _check_vector("angles_rad", angles_rad)
    ranges = _check_vector("ranges_m", ranges_m)
    if angles.shape != ranges.shape:
        raise ValueError(f"angles_rad has {angles.size} beams but ranges_m has {ranges.size}")
    if angles.size == 0:
        raise ValueError("empty scan: no beams")
    if not np.all(np.isfinite(angles)):
        raise ValueError(f"angles_rad holds {int(np.sum(~np.isfinite(angles)))} NaN or infinite values")
    if not (np.isfinite(max_range_m) and max_range_m > 0):
        raise ValueError(f"max_range_m must be a positive finite number of metres; got {max_range_m}")
    bad = np.isnan(ranges)
    if bad.any():
        i = np.flatnonzero(bad)
        raise ValueError(f"ranges_m holds {i.size} NaN values (first at beam {i[0]})")
    neg = ranges < 0
    if neg.any():
        i = np.flatnonzero(neg)
        raise ValueError(f"ranges_m holds {i.size} negative values (first at beam {i[0]}: {ranges[i[0]]})")
    return angles, ranges


class ScanRaytracer:
    """Ray-traces scans of a fixed set of beam angles into grids of a fixed geometry.

    Build one per sensor and grid, then call :meth:`trace` per scan.  Beams point along
    ``angle`` in the sensor frame (0 = +x forward, counter-clockwise positive), from the sensor.
    """

    def __init__(self, angles_rad, geometry: GridGeometry):
        self.geometry = geometry
        self.angles = _check_vector("angles_rad", angles_rad).copy()
        if self.angles.size == 0:
            raise ValueError("empty scan: no beams")
        self.beam, self.cell, self.t_entry = _traversal_table(self.angles, geometry)

    def trace(self, ranges_m, max_range_m: float, *, min_range_m: float = 0.0, out=None) -> np.ndarray:
        """Grid (2, rows, cols) uint8 from one scan's ranges (metres), one per beam angle.

        Ranges below ``min_range_m`` are treated as no information: the beam marks nothing.
        """
        _, ranges = validate_scan(self.angles, ranges_m, max_range_m)
        return self._trace(ranges, max_range_m, min_range_m, out)

    def _trace(self, ranges: np.ndarray, max_range_m: float, min_range_m: float, out) -> np.ndarray:
        """:meth:`trace` on ranges already checked by :func:`validate_scan` (float64, one per beam)."""
        angles = self.angles
        g = self.geometry
        if out is None:
            out = np.zeros((2, g.rows, g.cols), dtype=np.uint8)
        else:
            if out.shape != (2, g.rows, g.cols) or out.dtype != np.uint8:
                raise ValueError(f"out must be uint8 of shape {(2, g.rows, g.cols)}; got {out.dtype} {out.shape}")
            out[...] = 0
        is_return = ranges <= max_range_m
        reach = np.where(is_return, ranges, max_range_m)
        if min_range_m > 0:
            usable = ranges >= min_range_m
            reach = np.where(usable, reach, 0.0)
            is_return &= usable
        reach = reach.astype(np.float32)

        vis = out[VISIBILITY].reshape(-1)
        occ = out[OCCUPANCY].reshape(-1)
        vis[self.cell[self.t_entry < reach[self.beam]]] = 1

        r = ranges[is_return]
        a = angles[is_return]
        row, col, inside = g.cell_of(r * np.cos(a), r * np.sin(a))
        hit = row[inside] * g.cols + col[inside]
        occ[hit] = 1
        vis[hit] = 1
        return out


def _traversal_table(angles: np.ndarray, g: GridGeometry):
    """For every beam, the cells it crosses in order and the range (metres) at which it enters each.

    Returns flat arrays (beam index, flat cell index, entry range), sorted by beam then range.
    """
    res = g.resolution_m
    c, s = np.cos(angles), np.sin(angles)
    # Lines between cells sit at half-cell offsets from the sensor's cell centre; the k-th line
    # crossed along an axis lies (k - 0.5) cells away.  The last line is the grid boundary.
    n_u = np.where(c >= 0, g.cols - g.sensor_col, g.sensor_col + 1)
    n_v = np.where(s >= 0, g.rows - g.sensor_row, g.sensor_row + 1)
    with np.errstate(divide="ignore"):
        inv_c = np.where(np.abs(c) > 1e-12, res / np.abs(c), np.inf)
        inv_s = np.where(np.abs(s) > 1e-12, res / np.abs(s), np.inf)
    k_u = np.arange(1, max(g.cols - g.sensor_col, g.sensor_col + 1) + 1)
    k_v = np.arange(1, max(g.rows - g.sensor_row, g.sensor_row + 1) + 1)
    t_u = (k_u[None, :] - 0.5) * inv_c[:, None]
    t_v = (k_v[None, :] - 0.5) * inv_s[:, None]
    t_exit = np.minimum((n_u - 0.5) * inv_c, (n_v - 0.5) * inv_s)
    t = np.concatenate([np.zeros((len(angles), 1)), t_u, t_v], axis=1)
    t[t >= t_exit[:, None] * (1 - 1e-12)] = np.inf
    t[:, 0] = 0.0
    t.sort(axis=1)
    t_next = np.concatenate([t[:, 1:], np.full((len(angles), 1), np.inf)], axis=1)
    t_next = np.minimum(t_next, t_exit[:, None])
    # Drop padding and the zero-length pieces where a beam passes exactly through a cell corner.
    valid = np.isfinite(t) & (t_next > t + 1e-9 * res)
    mid = 0.5 * (t + t_next)
    beam = np.broadcast_to(np.arange(len(angles))[:, None], t.shape)[valid]
    mid, t = mid[valid], t[valid]
    row, col, inside = g.cell_of(mid * c[beam], mid * s[beam])
    keep = inside
    cell = (row * g.cols + col)[keep]
    return beam[keep].astype(np.intp), cell.astype(np.intp), t[keep].astype(np.float32)


_CACHE: "OrderedDict[tuple, ScanRaytracer]" = OrderedDict()
_CACHE_SIZE = 16


def raytracer_for(angles_rad, geometry: GridGeometry) -> ScanRaytracer:
    """A cached :class:`ScanRaytracer` for these beam angles and grid (sensors repeat their angles)."""
    angles = _check_vector("angles_rad", angles_rad)
    key = (geometry, angles.size, angles.tobytes())
    tracer = _CACHE.get(key)
    if tracer is None:
        tracer = ScanRaytracer(angles, geometry)
        _CACHE[key] = tracer
        if len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return tracer


def scan_to_grid(
    angles_rad,
    ranges_m,
    max_range_m: float,
    geometry: GridGeometry | None = None,
    *,
    min_range_m: float = 0.0,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Visibility/occupancy grid (2, rows, cols) uint8 of one 2D scan.

    angles_rad, ranges_m: one angle (radians, sensor frame, CCW from +x) and range (metres) per beam;
    ``inf`` or anything beyond ``max_range_m`` means no return.
    geometry: the grid; default the static 20 x 20 m at 0.2 m grid.
    """
    geometry = geometry or GridGeometry.static_default()
    # Check before building (and caching) a traversal table for these angles.
    angles, ranges = validate_scan(angles_rad, ranges_m, max_range_m)
    return raytracer_for(angles, geometry)._trace(ranges, max_range_m, min_range_m, out)


def azimuth_bins(n_bins: int) -> np.ndarray:
    """Centres (radians, in [-pi, pi)) of ``n_bins`` equal azimuth bins covering the full circle."""
    return -np.pi + (np.arange(n_bins) + 0.5) * (2 * np.pi / n_bins)


def cloud_to_scan(
    points,
    sensor_height_m: float,
    *,
    band_m: tuple[float, float] = (0.6, 1.5),
    n_bins: int = 1440,
    max_range_m: float = 50.0,
    min_range_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a 3D cloud to a 360 degree 2D scan, as the paper does for its Velodyne data.

    points: (N, 3+) array, x y z (metres) in the sensor frame (z up); extra columns are ignored.
    sensor_height_m: height of the sensor's origin above the ground, so that a point's height above
        the ground is ``z + sensor_height_m``.
    band_m: keep points whose height above the ground lies in [low, high] metres.
    n_bins: azimuth bins; each bin's range is the horizontal range of its nearest point in the band.
    Bins with no point in the band get ``inf`` (no return): in that direction the band is free up to
    the sensor's range.  Points closer than ``min_range_m`` (the vehicle itself) are dropped.

    Returns (angles_rad, ranges_m) for :func:`scan_to_grid`.
    """
    pts = np.asarray(points)
    if pts.dtype.kind not in "fiu":
        raise TypeError(f"points must be a real numeric array; got dtype {pts.dtype}")
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must have shape (N, 3) or (N, 4); got {pts.shape}")
    if pts.shape[0] == 0:
        raise ValueError("empty point cloud: no points")
    low, high = band_m
    if not low < high:
        raise ValueError(f"band_m must be (low, high) with low < high; got {band_m}")
    if n_bins < 1:
        raise ValueError(f"n_bins must be positive; got {n_bins}")
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    h = z + sensor_height_m
    keep = finite & (h >= low) & (h <= high)
    x, y = x[keep].astype(np.float64), y[keep].astype(np.float64)
    r = np.hypot(x, y)
    if min_range_m > 0:
        near = r >= min_range_m
        x, y, r = x[near], y[near], r[near]
    b = ((np.arctan2(y, x) + np.pi) * (n_bins / (2 * np.pi))).astype(np.intp)
    np.clip(b, 0, n_bins - 1, out=b)
    ranges = np.full(n_bins, np.inf)
    np.minimum.at(ranges, b, r)
    ranges[ranges > max_range_m] = np.inf
    return azimuth_bins(n_bins), ranges


def cloud_to_grid(
    points,
    sensor_height_m: float,
    geometry: GridGeometry | None = None,
    *,
    band_m: tuple[float, float] = (0.6, 1.5),
    n_bins: int = 1440,
    max_range_m: float = 50.0,
    min_range_m: float = 0.0,
) -> np.ndarray:
    """Visibility/occupancy grid of a 3D cloud: height band -> 2D scan by azimuth -> ray-trace.

    geometry defaults to the moving-vehicle 18 x 18 m grid at 0.2 m.
    """
    geometry = geometry or GridGeometry.moving_default()
    angles, ranges = cloud_to_scan(
        points, sensor_height_m, band_m=band_m, n_bins=n_bins, max_range_m=max_range_m, min_range_m=min_range_m
    )
    # cloud_to_scan's ranges are finite and non-negative or inf: no second check needed.
    return raytracer_for(angles, geometry)._trace(ranges, max_range_m, 0.0, None)
