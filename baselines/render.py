"""Rasterising tracks into occupancy probabilities.

A track is a footprint (cell centres relative to its centroid) carried by a position that the
filter knows up to a Gaussian ``N(mu, C)``.  The probability that a cell is occupied by the object
is the probability that the (rigid) displacement of the footprint lands one of its cells there:
the footprint mask convolved with the displacement distribution.  The displacement is discretised
to whole cells, with weights ``exp(-d^T Sigma^-1 d / 2)`` normalised to sum to one and
``Sigma = spread_scale^2 C`` (``spread_scale = 0`` draws the footprint at the mean only).
For one object this is exact up to that discretisation; objects are united by adding their
probabilities and clipping at 1 (exact while footprints of different objects do not overlap).

Shape templates (the ``template`` drawing): a track's template is a (2T+1)^2 grid of decayed
sighting counts in the object's own frame (centred on the track's position, x along its heading,
cells of the sensor grid's size).  :func:`template_index` maps world points into it (accumulation);
:func:`template_lookup` maps sensor cells back into it (drawing), so a rotated template is drawn
without holes.
"""

from __future__ import annotations

import numpy as np

from trackcmp.geometry import GridGeometry


_OFFSETS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def square_offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
    """(row offsets, col offsets) of the (2r+1)^2 cells of a square of radius r, row-major (cached)."""
    if radius not in _OFFSETS:
        d = np.arange(-radius, radius + 1)
        dr, dc = np.meshgrid(d, d, indexing="ij")
        _OFFSETS[radius] = (dr.ravel(), dc.ravel())
    return _OFFSETS[radius]


def _square_moments(radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dc^2, dc dr, dr^2) of the square's offsets, in cells^2 (cached with :func:`square_offsets`)."""
    key = -1 - radius  # beside the offsets in the same cache
    if key not in _OFFSETS:
        dr, dc = square_offsets(radius)
        _OFFSETS[key] = (dc * dc, dc * dr, dr * dr)
    return _OFFSETS[key]


def displacement_kernels(covs: np.ndarray, resolution_m: float, radius: int) -> np.ndarray:
    """(N, (2r+1)^2) normalised displacement weights of N covariances (N, 2, 2) m^2 over a square of radius r cells."""
    xx, xy, yy = _square_moments(radius)  # col offset = x, row offset = y, in cells
    # A floor on the covariance keeps the kernel a delta, not a NaN, when the spread is zero.
    floor = (0.05 * resolution_m) ** 2
    a = covs[:, 0, 0] + floor
    b = covs[:, 0, 1]
    c = covs[:, 1, 1] + floor
    k = resolution_m**2 / (a * c - b * b)  # C^-1 = [[c, -b], [-b, a]] / det, offsets in metres = cells * resolution
    # Squared Mahalanobis length of each displacement, [dx dy] C^-1 [dx dy]^T: >= 0, and 0 at the
    # centre, so the largest weight is exp(0) = 1 and no kernel underflows to all zeros.
    m = (c * k)[:, None] * xx - (2 * b * k)[:, None] * xy + (a * k)[:, None] * yy
    w = np.exp(-0.5 * m)
    return w / w.sum(axis=1, keepdims=True)


def kernel_radius(covs: np.ndarray, resolution_m: float, max_radius: int) -> np.ndarray:
    """Cells out to 3 std along the widest axis of each covariance, clipped to ``max_radius``."""
    if len(covs) == 0:
        return np.zeros(0, np.int64)
    a, b, c = covs[:, 0, 0], covs[:, 1, 1], covs[:, 0, 1]
    lam = 0.5 * (a + b) + np.sqrt(np.maximum(0.25 * (a - b) ** 2 + c * c, 0.0))
    r = np.ceil(3.0 * np.sqrt(np.maximum(lam, 0.0)) / resolution_m).astype(np.int64)
    return np.clip(r, 0, max_radius)


def render_tracks(
    geometry: GridGeometry,
    centres: np.ndarray,
    covs: np.ndarray,
    footprints: list[np.ndarray],
    *,
    footprint_rotation: float = 0.0,
    spread_scale: float = 1.0,
    min_weight: float = 1e-3,
    max_radius: int = 12,
) -> np.ndarray:
    """(rows, cols) float32 occupancy probabilities of N tracks in the sensor frame.

    centres: (N, 2) track positions, sensor frame, metres.
    covs: (N, 2, 2) their position covariances, sensor frame, m^2.
    footprints: N arrays (n_i, 2), cell centres relative to the centre, metres, in a frame rotated by
        ``footprint_rotation`` radians from the sensor frame (pass ``-yaw`` for world-frame footprints).
    Parts of footprints that fall off the grid are dropped (a track leaving the grid).
    """
    g = geometry
    out = np.zeros(g.rows * g.cols, np.float64)
    n = len(centres)
    if n == 0:
        return out.reshape(g.shape).astype(np.float32)
    sizes = np.array([len(f) for f in footprints], np.int64)
    owner = np.repeat(np.arange(n), sizes)
    offsets = np.concatenate(footprints) if sizes.sum() else np.zeros((0, 2))
    if footprint_rotation:
        c, s = np.cos(footprint_rotation), np.sin(footprint_rotation)
        offsets = offsets @ np.array([[c, s], [-s, c]])  # row vectors: (R o)^T = o^T R^T
    pts = offsets + centres[owner]
    row, col, _ = g.cell_of(pts[:, 0], pts[:, 1])
    # Cells further off the grid than any blur can reach never show; drop them first.
    M = int(max_radius)
    near = (row >= -M) & (row < g.rows + M) & (col >= -M) & (col < g.cols + M)
    owner, row, col = owner[near], row[near] + M, col[near] + M
    # One entry per (track, cell): rotation can map two footprint points to one cell.
    R2, C2 = g.rows + 2 * M, g.cols + 2 * M
    key = np.unique((owner * R2 + row) * C2 + col)
    owner, rest = np.divmod(key, R2 * C2)
    row, col = np.divmod(rest, C2)
    row, col = row - M, col - M
    sigma = covs * (spread_scale**2)
    radius = kernel_radius(sigma, g.resolution_m, max_radius) if spread_scale > 0 else np.zeros(n, np.int64)
    # Each track's kernel is as wide as its own uncertainty needs (an uncertain coasting track must not
    # make every sharp track pay for its wide kernel), rounded up to 1, 2, 4, 8, ... cells.
    bucket = np.where(radius > 0, 2 ** np.ceil(np.log2(np.maximum(radius, 1))).astype(np.int64), 0)
    bucket = np.minimum(bucket, max(int(max_radius), 0))
    track, dr, dc, w = _kernel_entries(sigma, bucket, g.resolution_m, min_weight)
    _splat(out, g, row, col, owner, n, track, dr, dc, w)
    np.clip(out, 0.0, 1.0, out=out)
    return out.reshape(g.shape).astype(np.float32)


def _kernel_entries(sigma: np.ndarray, radius: np.ndarray, resolution_m: float, min_weight: float):
    """The significant entries of every track's displacement kernel (track i's over a square of
    ``radius[i]`` cells, :func:`displacement_kernels`), as flat arrays (track, row offset, col offset,
    weight) in which each track's entries are contiguous.

    The kernels of one size are evaluated together, and all sizes are then drawn in one pass: a
    pass per size costs more in overhead than the few hundred entries it draws."""
    tracks, drs, dcs, ws = [], [], [], []
    for R in np.unique(radius):
        members = np.flatnonzero(radius == R)
        w = displacement_kernels(sigma[members], resolution_m, int(R))  # (members, (2R+1)^2)
        t, k = np.nonzero(w >= min_weight)  # row-major: each member's entries together
        dr, dc = square_offsets(int(R))
        tracks.append(members[t])
        drs.append(dr[k])
        dcs.append(dc[k])
        ws.append(w[t, k])
    if len(tracks) == 1:
        return tracks[0], drs[0], dcs[0], ws[0]
    return np.concatenate(tracks), np.concatenate(drs), np.concatenate(dcs), np.concatenate(ws)


def _splat(out: np.ndarray, g: GridGeometry, row, col, owner, n: int, track, dr, dc, w) -> None:
    """Add, for every footprint cell (row, col) of track ``owner``, that track's kernel entries
    (flat arrays, each track's entries contiguous) into ``out`` (flat, rows * cols)."""
    # Every (footprint cell, kernel entry) pair of the same track by ragged expansion: the work is
    # proportional to what is actually drawn.  A track's entries are contiguous: its first is found by
    # writing every entry's index at its track, last to first.
    per_track = np.bincount(track, minlength=n)
    first = np.zeros(n, np.int64)
    first[track[::-1]] = np.arange(len(track) - 1, -1, -1)
    reps = per_track[owner]
    cell_of_pair = np.repeat(np.arange(len(owner)), reps)
    within = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps)
    e = first[owner[cell_of_pair]] + within
    rr = row[cell_of_pair] + dr[e]
    cc = col[cell_of_pair] + dc[e]
    inside = (rr >= 0) & (rr < g.rows) & (cc >= 0) & (cc < g.cols)
    out += np.bincount((rr * g.cols + cc)[inside], w[e][inside], minlength=g.rows * g.cols)


def template_index(points_w: np.ndarray, position_w: np.ndarray, heading: np.ndarray, resolution_m: float, half: int):
    """Template cells (row, col, inside) of world points (K, 2) relative to their track's world position
    (K, 2) and heading (K,) radians: row along the object's y, col along its x, T = ``half`` at the centre."""
    rel = np.asarray(points_w, float) - position_w
    c, s = np.cos(heading), np.sin(heading)
    u = c * rel[:, 0] + s * rel[:, 1]
    v = -s * rel[:, 0] + c * rel[:, 1]
    col = np.floor(u / resolution_m + 0.5).astype(np.int64) + half
    row = np.floor(v / resolution_m + 0.5).astype(np.int64) + half
    n = 2 * half + 1
    return row, col, (row >= 0) & (row < n) & (col >= 0) & (col < n)


def template_lookup(geometry: GridGeometry, pose: np.ndarray, positions_w: np.ndarray, headings: np.ndarray,
                    fractions: np.ndarray, extents: np.ndarray | None, min_fraction: float):
    """The sensor cells that N tracks' templates cover, seen from sensor pose ``pose`` (x, y, yaw, world).

    positions_w (N, 2), headings (N,): the tracks' world poses; fractions (N, S, S): each template's
    share of updates in which the object was seen in each cell; extents: unused (kept for callers).
    Returns flat arrays (flat sensor cell, track, fraction) of the covered cells with fraction >= ``min_fraction``,
    one entry per (cell, track).

    The template cells at or above the fraction are carried into the sensor grid; a template turned by other
    than a multiple of 90 degrees against the grid is sampled at four points per cell (a quarter cell
    from its centre either way), so that it is drawn without holes.
    """
    g = geometry
    n = len(positions_w)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))
    if n == 0:
        return empty
    half = (fractions.shape[1] - 1) // 2
    res = g.resolution_m
    track, tr, tc = np.nonzero(fractions >= min_fraction)
    if len(track) == 0:
        return empty
    frac = fractions[track, tr, tc]
    u = (tc - half) * res  # object frame, metres
    v = (tr - half) * res
    yaw = float(pose[2])
    a = np.asarray(headings, float) - yaw  # the template's turn against the sensor grid
    quarter = np.abs(np.remainder(a + np.pi / 4, np.pi / 2) - np.pi / 4) > 1e-6
    ca, sa = np.cos(a), np.sin(a)
    cy, sy = np.cos(yaw), np.sin(yaw)
    d = np.asarray(positions_w, float) - np.asarray(pose[:2], float)
    centre_s = np.stack([cy * d[:, 0] + sy * d[:, 1], -sy * d[:, 0] + cy * d[:, 1]], axis=-1)
    sub = quarter[track]
    if sub.any():
        k = np.flatnonzero(sub)
        q = 0.25 * res
        du = np.array([-q, q, -q, q])
        dv = np.array([-q, -q, q, q])
        track = np.concatenate([track[~sub], np.repeat(track[k], 4)])
        frac = np.concatenate([frac[~sub], np.repeat(frac[k], 4)])
        u = np.concatenate([u[~sub], (u[k, None] + du).ravel()])
        v = np.concatenate([v[~sub], (v[k, None] + dv).ravel()])
    x = centre_s[track, 0] + ca[track] * u - sa[track] * v
    y = centre_s[track, 1] + sa[track] * u + ca[track] * v
    row, col, inside = g.cell_of(x, y)
    flat = (row * g.cols + col)[inside]
    track, frac = track[inside], frac[inside].astype(np.float32)
    if sub.any():
        key, first = np.unique(track * (g.rows * g.cols) + flat, return_index=True)
        track, flat = np.divmod(key, g.rows * g.cols)
        frac = frac[first]
    return flat, track, frac
