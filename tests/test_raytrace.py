"""Ray-traced grids: hand-computed scans, invariants over random scans, and bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackcmp.geometry import GridGeometry
from trackcmp.raytrace import (
    OCCUPANCY,
    VISIBILITY,
    ScanRaytracer,
    cloud_to_grid,
    cloud_to_scan,
    scan_to_grid,
)

# 4 x 4 m at 0.2 m: 21 x 21 cells, sensor in cell (10, 10); cell col c spans x in [(c-10.5)*0.2, (c-9.5)*0.2).
G = GridGeometry.centred(4.0, 0.2)


def cells(mask):
    return {(int(r), int(c)) for r, c in zip(*np.nonzero(mask))}


def test_geometry_defaults_match_the_paper():
    s, m = GridGeometry.static_default(), GridGeometry.moving_default()
    assert (s.rows, s.cols, s.sensor_row, s.sensor_col) == (101, 101, 50, 50)
    assert (m.rows, m.cols, m.sensor_row, m.sensor_col) == (91, 91, 45, 45)
    assert s.x_min_m == pytest.approx(-10.1) and s.x_max_m == pytest.approx(10.1)
    row, col, inside = s.cell_of(np.array([0.0, 0.29, -10.2]), np.array([0.0, -0.11, 0.0]))
    assert list(row) == [50, 49, 50] and list(col) == [50, 51, -1] and list(inside) == [True, True, False]


def test_single_beam_forward_hand_computed():
    # Beam along +x, return at 0.75 m: it enters col 11 at 0.1 m, 12 at 0.3, 13 at 0.5, 14 at 0.7.
    grid = scan_to_grid([0.0], [0.75], 30.0, G)
    assert cells(grid[VISIBILITY]) == {(10, c) for c in range(10, 15)}
    assert cells(grid[OCCUPANCY]) == {(10, 14)}


def test_beam_along_minus_y_and_a_return_in_the_sensor_cell():
    grid = scan_to_grid([-np.pi / 2], [0.45], 30.0, G)
    assert cells(grid[VISIBILITY]) == {(r, 10) for r in (8, 9, 10)}
    assert cells(grid[OCCUPANCY]) == {(8, 10)}
    grid = scan_to_grid([1.0], [0.05], 30.0, G)
    assert cells(grid[VISIBILITY]) == {(10, 10)} and cells(grid[OCCUPANCY]) == {(10, 10)}


def test_wall_ahead():
    # A wall at x = 1.0 m (inside col 15) seen over +-30 deg: the wall cells are occupied, none behind it is seen.
    a = np.deg2rad(np.linspace(-30, 30, 601))
    r = 1.0 / np.cos(a)
    grid = scan_to_grid(a, r, 30.0, G)
    assert cells(grid[OCCUPANCY]) == {(row, 15) for row in range(7, 14)}
    vis = grid[VISIBILITY]
    assert not vis[:, 16:].any()
    assert vis[10, 10:16].all()
    # Outside the wedge (e.g. straight up, behind the sensor) nothing is visible.
    assert not vis[20, 10] and not vis[10, 5]


def test_corner():
    # Two walls, x = 1.0 and y = 1.0 m, seen from 0 to 90 deg.
    a = np.deg2rad(np.linspace(0, 90, 901))
    r = np.minimum(1.0 / np.maximum(np.cos(a), 1e-12), 1.0 / np.maximum(np.sin(a), 1e-12))
    grid = scan_to_grid(a, r, 30.0, G)
    expected = {(row, 15) for row in range(10, 16)} | {(15, col) for col in range(10, 16)}
    assert cells(grid[OCCUPANCY]) == expected
    assert not grid[VISIBILITY][16:].any() and not grid[VISIBILITY][:, 16:].any()
    # The free inside of the corner is seen, free.
    free = grid[VISIBILITY].astype(bool) & ~grid[OCCUPANCY].astype(bool)
    assert free[11:15, 11:15].all()


def test_return_at_max_range_is_a_return_and_beyond_is_none():
    at_max = scan_to_grid([0.0], [1.0], 1.0, G)
    assert cells(at_max[OCCUPANCY]) == {(10, 15)}
    for no_return in (1.0001, np.inf):
        grid = scan_to_grid([0.0], [no_return], 1.0, G)
        assert not grid[OCCUPANCY].any()
        # Cleared up to max range: col 15 is entered at 0.9 m < 1.0 m, col 16 at 1.1 m.
        assert cells(grid[VISIBILITY]) == {(10, c) for c in range(10, 16)}


def test_no_return_with_long_range_clears_to_the_grid_edge():
    grid = scan_to_grid([np.pi], [np.inf], 100.0, G)
    assert cells(grid[VISIBILITY]) == {(10, c) for c in range(0, 11)}
    assert not grid[OCCUPANCY].any()


def test_min_range_drops_beams():
    grid = scan_to_grid([0.0, np.pi / 2], [0.05, 0.45], 30.0, G, min_range_m=0.1)
    assert cells(grid[OCCUPANCY]) == {(12, 10)}
    assert (10, 11) not in cells(grid[VISIBILITY])


def _segment_cell_reference(angles, ranges, max_range, g):
    """Brute force: for every cell and beam, where the beam's segment enters and leaves the cell square."""
    reach = np.where(ranges <= max_range, ranges, max_range)
    xc, yc = g.cell_centres()
    h = g.resolution_m / 2
    lo_x, hi_x = (xc - h)[..., None], (xc + h)[..., None]
    lo_y, hi_y = (yc - h)[..., None], (yc + h)[..., None]
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx1, tx2 = lo_x / c, hi_x / c
        ty1, ty2 = lo_y / s, hi_y / s
    # Axis-parallel beams: inside the slab for all t or never.
    tx_lo = np.where(np.abs(c) > 1e-12, np.minimum(tx1, tx2), np.where((lo_x <= 0) & (0 < hi_x), -np.inf, np.inf))
    tx_hi = np.where(np.abs(c) > 1e-12, np.maximum(tx1, tx2), np.where((lo_x <= 0) & (0 < hi_x), np.inf, -np.inf))
    ty_lo = np.where(np.abs(s) > 1e-12, np.minimum(ty1, ty2), np.where((lo_y <= 0) & (0 < hi_y), -np.inf, np.inf))
    ty_hi = np.where(np.abs(s) > 1e-12, np.maximum(ty1, ty2), np.where((lo_y <= 0) & (0 < hi_y), np.inf, -np.inf))
    t_in = np.maximum(np.maximum(tx_lo, ty_lo), 0.0)
    t_out = np.minimum(tx_hi, ty_hi)
    return t_in, t_out, reach


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 40),
    seed=st.integers(0, 2**31 - 1),
    max_range=st.floats(0.3, 5.0),
)
def test_invariants_over_random_scans(n, seed, max_range):
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(-np.pi, np.pi, n))
    ranges = rng.uniform(0.0, 4.0, n)
    ranges[rng.random(n) < 0.2] = np.inf
    grid = scan_to_grid(angles, ranges, max_range, G)
    vis, occ = grid[VISIBILITY].astype(bool), grid[OCCUPANCY].astype(bool)

    # Occupied is a subset of visible.
    assert not (occ & ~vis).any()

    # Every return that lands on the grid marks its cell occupied, and only returns do.
    is_ret = ranges <= max_range
    row, col, inside = G.cell_of(ranges[is_ret] * np.cos(angles[is_ret]), ranges[is_ret] * np.sin(angles[is_ret]))
    endpoints = set(zip(row[inside].tolist(), col[inside].tolist()))
    assert cells(occ) == endpoints

    # Visibility equals the cells some beam passes through before its return (brute force), up to
    # beams that graze a cell by less than 1e-6 m or end within 1e-6 m of its boundary.
    t_in, t_out, reach = _segment_cell_reference(angles, ranges, max_range, G)
    certainly = ((t_out - t_in) > 1e-6) & (t_in < reach - 1e-6)
    possibly = ((t_out - t_in) > -1e-6) & (t_in < reach + 1e-6)
    certainly_seen = certainly.any(axis=-1)
    possibly_seen = possibly.any(axis=-1) | occ
    assert not (certainly_seen & ~vis).any(), "a cell on a line of sight is not visible"
    assert not (vis & ~possibly_seen).any(), "a cell behind every return on its rays is visible"

    # The line of sight is free: cells a beam crosses well before its return hold no obstacle unless
    # some return ends in them.
    assert not (certainly_seen & occ & ~np.isin(np.arange(occ.size).reshape(occ.shape), [r * G.cols + c for r, c in endpoints])).any()


def test_tracer_reuses_its_table_and_matches_the_function():
    a = np.deg2rad(np.linspace(-135, 135, 1081))
    r = np.random.default_rng(0).uniform(0.1, 40, a.size)
    tracer = ScanRaytracer(a, GridGeometry.static_default())
    np.testing.assert_array_equal(tracer.trace(r, 30.0), scan_to_grid(a, r, 30.0))
    out = np.ones((2, 101, 101), np.uint8)
    assert tracer.trace(r, 30.0, out=out) is out
    np.testing.assert_array_equal(out, scan_to_grid(a, r, 30.0))


@pytest.mark.parametrize(
    "angles, ranges, match",
    [
        ([0.0, 1.0], [1.0], "2 beams but ranges_m has 1"),
        ([], [], "empty scan"),
        ([0.0, 1.0], [1.0, np.nan], "NaN values \\(first at beam 1\\)"),
        ([0.0, 1.0], [-1.0, 2.0], "negative values \\(first at beam 0"),
        ([0.0, 1.0], [[1.0, 2.0]], "one-dimensional"),
        ([np.nan], [1.0], "angles_rad holds 1 NaN"),
    ],
)
def test_bad_scans_are_named(angles, ranges, match):
    with pytest.raises(ValueError, match=match):
        scan_to_grid(angles, ranges, 30.0, G)


def test_bad_dtypes_and_max_range():
    with pytest.raises(TypeError, match="real numeric"):
        scan_to_grid(["a"], [1.0], 30.0, G)
    with pytest.raises(ValueError, match="max_range_m"):
        scan_to_grid([0.0], [1.0], np.inf, G)
    with pytest.raises(ValueError, match="max_range_m"):
        scan_to_grid([0.0], [1.0], -1.0, G)


def test_cloud_band_and_azimuth_reduction():
    # Sensor 1.7 m above ground.  A wall point at 1 m height 2 m ahead, a ground point 1 m ahead
    # (height 0, outside the band), a tall point 1 m to the left at 2.5 m (outside), and a band point
    # 1.5 m to the left.
    pts = np.array(
        [
            [2.0, 0.0, -0.7, 0.1],
            [1.0, 0.0, -1.7, 0.1],
            [0.0, 1.0, 0.8, 0.1],
            [0.0, 1.5, -0.5, 0.1],
            [3.0, 0.0, -0.7, 0.1],  # farther than the first in the same bin: the nearest wins
        ],
        dtype=np.float32,
    )
    angles, ranges = cloud_to_scan(pts, sensor_height_m=1.7, n_bins=360)
    assert angles.size == 360 and np.all(np.diff(angles) > 0)
    finite = np.isfinite(ranges)
    assert finite.sum() == 2
    np.testing.assert_allclose(sorted(ranges[finite]), [1.5, 2.0], atol=1e-6)
    np.testing.assert_allclose(sorted(np.rad2deg(angles[finite])), [0.5, 90.5], atol=1e-9)

    grid = cloud_to_grid(pts, 1.7, G, n_bins=3600)
    assert cells(grid[OCCUPANCY]) == {(10, 20), (17, 10)}


def test_cloud_band_is_configurable_and_bad_clouds_are_named():
    pts = np.array([[1.0, 0.0, 0.0]])
    _, r = cloud_to_scan(pts, 2.0, band_m=(1.9, 2.1), n_bins=8)
    assert np.isfinite(r).sum() == 1
    _, r = cloud_to_scan(pts, 2.0, n_bins=8)
    assert np.isfinite(r).sum() == 0
    with pytest.raises(ValueError, match="empty point cloud"):
        cloud_to_scan(np.zeros((0, 4)), 1.7)
    with pytest.raises(ValueError, match="shape \\(N, 3\\)"):
        cloud_to_scan(np.zeros((5, 2)), 1.7)
    with pytest.raises(ValueError, match="low < high"):
        cloud_to_scan(pts, 1.7, band_m=(1.5, 0.6))
    # NaN points are ignored, not propagated.
    nan_pts = np.array([[np.nan, 0, -1.0], [2.0, 0.0, -0.7]])
    _, r = cloud_to_scan(nan_pts, 1.7, n_bins=4)
    assert np.isfinite(r).sum() == 1
