"""Tests of the classical baseline on small hand-drawn grids (boxes drawn into frames by hand)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from baselines import make_tracker
from baselines.association import associate, gate_threshold, mahalanobis_sq
from baselines.background import StaticBackground
from baselines.config import TrackerConfig
from baselines.detection import Segmenter
from baselines.kalman import ConstantVelocityBank, make_cv_filter
from baselines.reference import PersistenceTracker, StaticTracker
from baselines.render import render_tracks
from baselines.tracker import KalmanOccupancyTracker
from trackcmp import se2
from trackcmp.geometry import GridGeometry
from trackcmp.tracker import Tracker

G = GridGeometry.centred(10.0, 0.2)  # 51 x 51 cells, sensor in cell (25, 25)
DT = 0.125


def blank_frame(visible: bool = True) -> np.ndarray:
    f = np.zeros((2,) + G.shape, np.uint8)
    f[0] = 1 if visible else 0
    return f


def draw_box(f: np.ndarray, x: float, y: float, half_cells: int = 1) -> np.ndarray:
    """Mark the (2h+1)^2 cells around the cell containing (x, y) metres occupied (and visible)."""
    r, c, inside = G.cell_of(x, y)
    assert inside
    h = half_cells
    f[1, max(r - h, 0) : r + h + 1, max(c - h, 0) : c + h + 1] = 1
    f[0] |= f[1]
    return f


def box_cells(x: float, y: float, half_cells: int = 1) -> set[tuple[int, int]]:
    return {tuple(rc) for rc in np.argwhere(draw_box(blank_frame(False), x, y, half_cells)[1])}


def cells_over(p: np.ndarray, threshold: float = 0.5) -> set[tuple[int, int]]:
    return {tuple(rc) for rc in np.argwhere(p >= threshold)}


# ---------------------------------------------------------------------------------------------
def test_trackers_meet_the_protocol():
    for name in ("kalman", "kalman-imm", "persistence", "static"):
        t = make_tracker(name)
        assert isinstance(t, Tracker), name
        t.reset(G)
        out = t.step(blank_frame())
        assert out.shape == G.shape and out.dtype == np.float32
        out = t.step(None)
        assert out.shape == G.shape and np.all((out >= 0) & (out <= 1))
    with pytest.raises(ValueError, match="unknown baseline tracker"):
        make_tracker("magic")


def test_constant_velocity_object_is_predicted_to_the_right_cells_ten_frames_ahead():
    # 1.6 m/s along x = exactly one 0.2 m cell per 0.125 s frame.
    v = 1.6
    tr = KalmanOccupancyTracker(spread_scale=0.0, process_noise_accel=0.5)
    tr.reset(G)
    for t in range(10):
        tr.step(draw_box(blank_frame(), -3.0 + v * DT * t, 1.0))
    (track,) = tr.tracks()
    assert track["vx"] == pytest.approx(v, abs=0.05) and abs(track["vy"]) < 0.05
    for t in range(10, 20):
        out = tr.step(None)
        assert cells_over(out) == box_cells(-3.0 + v * DT * t, 1.0), f"frame {t}"
    # With the uncertainty blur, the most probable cell is still the object's centre cell.
    tr = KalmanOccupancyTracker(drawing="blur", spread_scale=1.0, process_noise_accel=0.5)
    tr.reset(G)
    for t in range(10):
        tr.step(draw_box(blank_frame(), -3.0 + v * DT * t, 1.0))
    for t in range(10, 20):
        out = tr.step(None)
    r, c, _ = G.cell_of(-3.0 + v * DT * 19, 1.0)
    assert np.unravel_index(np.argmax(out), out.shape) == (r, c)
    assert out.sum() == pytest.approx(9.0, rel=0.05)  # blurring moves probability, it does not make it


def test_two_crossing_objects_keep_their_identities():
    tr = KalmanOccupancyTracker(max_age=4)
    tr.reset(G)
    v = 1.6 / np.sqrt(2)  # 2.26 m/s along each axis, 3.2 m/s along the diagonal
    ids_a, ids_b = [], []
    for t in range(28):
        s = -3.0 + 2 * v * DT * t
        a, b = (s, s), (s, -s)  # the X: they meet at the origin at t ~ 10.6
        f = draw_box(draw_box(blank_frame(), *a, 0), *b, 0)
        tr.step(f)
        tracks = tr.tracks()
        if 2 <= t < 9 or t > 12:  # confirmed and apart (>= 0.8 m): each object has exactly one track near it
            for obj, ids in ((a, ids_a), (b, ids_b)):
                d = np.hypot(tracks["x"] - obj[0], tracks["y"] - obj[1])
                assert d.min() < 0.3, f"frame {t}: no track near {obj}"
                ids.append(int(tracks["id"][np.argmin(d)]))
    assert len(set(ids_a)) == 1 and len(set(ids_b)) == 1
    assert ids_a[0] != ids_b[0]


def test_static_wall_is_predicted_to_stay():
    for name in ("kalman", "static"):
        tr = make_tracker(name)
        tr.reset(G)
        f = blank_frame()
        f[1, 5:40, 45] = 1  # a wall 7 m long, 4 m ahead
        for _ in range(6):
            tr.step(f)
        for _ in range(10):
            out = tr.step(None)
        assert cells_over(out) == {tuple(rc) for rc in np.argwhere(f[1])}, name
    # The persistence baseline keeps it too, by construction.
    p = PersistenceTracker()
    p.reset(G)
    p.step(f)
    assert cells_over(p.step(None)) == {tuple(rc) for rc in np.argwhere(f[1])}


def test_background_forgets_nothing_it_cannot_see_and_needs_enough_sightings():
    bg = StaticBackground(G, hit_fraction=0.8, min_observations=3, decay=1.0)
    f = blank_frame()
    f[1, 10, 10] = 1
    bg.update(np.zeros(3), f)
    bg.update(np.zeros(3), f)
    assert not bg.mask(np.zeros(3))[10, 10]  # two sightings are not enough
    bg.update(np.zeros(3), f)
    assert bg.mask(np.zeros(3))[10, 10]
    occluded = blank_frame(visible=False)
    for _ in range(20):
        bg.update(np.zeros(3), occluded)
    assert bg.mask(np.zeros(3))[10, 10]  # unseen cells keep their counts
    for _ in range(2):
        bg.update(np.zeros(3), blank_frame())
    assert not bg.mask(np.zeros(3))[10, 10]  # 3 of 5 sightings occupied < 0.8


def test_background_is_kept_in_the_world_frame_under_egomotion():
    bg = StaticBackground(G, min_observations=2, decay=1.0)
    f = blank_frame()
    f[1, 25, 35] = 1  # 2 m ahead of the sensor
    pose = np.zeros(3)
    bg.update(pose, f)
    bg.update(pose, f)
    # The sensor drives 1 m forward: the landmark is now 1 m ahead, at column 30.
    pose = se2.compose(pose, se2.inverse(np.array([-1.0, 0.0, 0.0])))
    m = bg.mask(pose)
    assert m[25, 30] and m.sum() == 1
    # Driving far away scrolls the map; coming back finds the landmark forgotten only if it scrolled out.
    far = np.array([100.0, 0.0, 0.0])
    assert not bg.mask(far).any()


def test_gating_rejects_an_impossible_jump():
    tr = KalmanOccupancyTracker(max_age=5)
    tr.reset(G)
    for t in range(6):
        tr.step(draw_box(blank_frame(), -2.0 + 0.1 * t, -2.0, 0))
    (before,) = tr.tracks()
    # The object "teleports" 6 m: that detection must start a new track, not move the old one.
    tr.step(draw_box(blank_frame(), 3.5, 3.5, 0))
    tracks = tr.tracks(confirmed_only=False)
    old = tracks[tracks["id"] == before["id"]]
    assert len(old) == 1 and not old["updated"][0]
    assert np.hypot(old["x"][0] - before["x"], old["y"][0] - before["y"]) < 0.3
    new = tracks[tracks["id"] != before["id"]]
    assert len(new) == 1 and new["x"][0] == pytest.approx(3.6) and new["y"][0] == pytest.approx(3.6)  # cell of 3.5 m


def test_association_hungarian_beats_greedy_and_respects_the_gate():
    # Greedy takes the closest pair (0, 0) first and leaves track 1 without its only detection.
    d2 = np.array([[1.0, 2.0], [1.5, 100.0]])
    h = associate(d2, gate=10.0, method="hungarian")
    g = associate(d2, gate=10.0, method="greedy")
    assert sorted(map(tuple, h.matches.tolist())) == [(0, 1), (1, 0)]
    assert sorted(map(tuple, g.matches.tolist())) == [(0, 0)]
    assert list(g.unmatched_tracks) == [1] and list(g.unmatched_detections) == [1]
    none = associate(np.full((2, 2), 50.0), gate=gate_threshold(0.99))
    assert len(none.matches) == 0 and list(none.unmatched_detections) == [0, 1]
    with pytest.raises(ValueError, match="hungarian"):
        associate(d2, 10.0, method="auction")
    # Mahalanobis distance by hand: v = (2, 0), S = diag(4, 1) -> 1.
    assert mahalanobis_sq(np.zeros((1, 2)), np.diag([4.0, 1.0])[None], np.array([[2.0, 0.0]]))[0, 0] == pytest.approx(1.0)
    assert gate_threshold(0.99, 2) == pytest.approx(9.2103, abs=1e-3)


def test_birth_and_death_follow_min_hits_and_max_age():
    # A high background threshold: an object standing still for a few frames must not become background here.
    tr = KalmanOccupancyTracker(min_hits=3, max_age=2, background_min_observations=50)
    tr.reset(G)
    obj = draw_box(blank_frame(), 1.0, 1.0)
    tr.step(obj)
    assert len(tr.tracks()) == 0 and len(tr.tracks(confirmed_only=False)) == 1
    tr.step(obj)
    assert len(tr.tracks()) == 0  # two hits: still tentative
    tr.step(obj)
    assert len(tr.tracks()) == 1  # third hit: confirmed
    empty = blank_frame()  # the place is visible and empty: misses
    tr.step(empty)
    tr.step(empty)
    assert len(tr.tracks()) == 1  # max_age misses survived
    tr.step(empty)
    assert len(tr.tracks(confirmed_only=False)) == 0  # one more: gone
    # A tentative track dies at its first miss.
    tr.reset(G)
    tr.step(obj)
    tr.step(empty)
    assert len(tr.tracks(confirmed_only=False)) == 0
    # Blanked frames and occlusion are coasting, not misses.
    tr.reset(G)
    for _ in range(3):
        tr.step(obj)
    for _ in range(10):
        tr.step(None)
    for _ in range(5):
        tr.step(blank_frame(visible=False))
    assert len(tr.tracks()) == 1


def test_max_coast_frames_and_a_track_leaving_the_grid():
    tr = KalmanOccupancyTracker(max_coast_frames=4, max_age=2, background_min_observations=50)
    tr.reset(G)
    for _ in range(3):
        tr.step(draw_box(blank_frame(), 1.0, 1.0))
    for _ in range(4):
        tr.step(None)
    assert len(tr.tracks()) == 1
    tr.step(None)
    assert len(tr.tracks()) == 0
    # 4 m/s towards the +x edge (5 m away): drawn partly off the grid, then dropped, never a crash.
    tr = KalmanOccupancyTracker(max_coast_frames=200)
    tr.reset(G)
    for t in range(6):
        tr.step(draw_box(blank_frame(), 2.0 + 4.0 * DT * t, 0.0))
    seen_partial = False
    for _ in range(40):
        out = tr.step(None)
        if len(tr.tracks()):
            seen_partial |= 0 < np.count_nonzero(out >= 0.05) and out[:, -1].max() > 0
    assert seen_partial
    assert len(tr.tracks(confirmed_only=False)) == 0


def test_empty_frames_no_objects_and_hundreds_of_objects():
    tr = KalmanOccupancyTracker()
    tr.reset(G)
    for _ in range(3):
        assert not tr.step(blank_frame()).any()
        assert not tr.step(blank_frame(visible=False)).any()
        assert not tr.step(None).any()
    # 256 one-cell objects on a lattice 0.6 m apart (> the 0.45 m cluster distance): none merged.
    f = blank_frame()
    f[1, 2:50:3, 2:50:3] = 1
    n = int(f[1].sum())
    tr = KalmanOccupancyTracker(background_min_observations=50, spread_scale=0.0, leg_pair_distance_m=0.0)  # no leg pairs
    tr.reset(G)
    for _ in range(3):
        out = tr.step(f)
    assert len(tr.tracks()) == n == 256
    out = tr.step(None)
    assert cells_over(out) == {tuple(rc) for rc in np.argwhere(f[1])}


def test_bad_input_gives_clear_errors():
    tr = KalmanOccupancyTracker(require_egomotion=True)
    with pytest.raises(RuntimeError, match="reset"):
        tr.step(blank_frame())
    tr.reset(G)
    tr.step(blank_frame())  # the first step needs no egomotion
    with pytest.raises(ValueError, match="no egomotion given for a moving sensor"):
        tr.step(blank_frame(), None)
    with pytest.raises(ValueError, match="three finite numbers"):
        tr.step(blank_frame(), np.array([np.nan, 0, 0]))
    with pytest.raises(ValueError, match=r"frame of shape \(2, 51, 51\)"):
        tr.step(np.zeros((51, 51)), np.zeros(3))
    nan = np.zeros((2, 51, 51), np.float32)
    nan[1, 3, 4] = np.nan
    with pytest.raises(ValueError, match=r"step \d+: frame holds 1 NaN"):  # not silently read as free
        tr.step(nan, np.zeros(3))
    with pytest.raises(ValueError, match=r"must be 0 or 1; found 3\.\.3"):
        tr.step(np.full((2, 51, 51), 3, np.uint8), np.zeros(3))
    p = PersistenceTracker(require_egomotion=True)
    p.reset(G)
    p.step(blank_frame())
    with pytest.raises(ValueError, match="moving sensor"):
        p.step(None, None)
    with pytest.raises(ValueError, match="max_coast_frames"):
        TrackerConfig(max_age=10, max_coast_frames=5)


def test_config_round_trips_through_json_and_names_bad_fields(tmp_path):
    c = TrackerConfig(process_noise_accel=2.5, motion_model="imm")
    path = tmp_path / "c.json"
    c.to_json(path)
    assert TrackerConfig.from_json(path) == c
    path.write_text(json.dumps({"process_noise_accel": -1}))
    with pytest.raises(ValueError, match="process_noise_accel"):
        TrackerConfig.from_json(path)
    path.write_text(json.dumps({"cluster_radius": 1}))
    with pytest.raises(ValueError, match="cluster_radius"):
        TrackerConfig.from_json(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        TrackerConfig.from_json(path)


def test_batched_constant_velocity_equals_filterpy():
    rng = np.random.default_rng(0)
    bank = ConstantVelocityBank(DT, 1.3, 0.2, 2.0)
    z0 = rng.normal(size=(3, 2))
    bank.add(z0)
    kfs = [make_cv_filter(z, DT, 1.3, 0.2, 2.0) for z in z0]
    for _ in range(8):
        bank.predict()
        for kf in kfs:
            kf.predict()
        z = rng.normal(size=(2, 2))
        bank.update(np.array([0, 2]), z)
        kfs[0].update(z[0])
        kfs[2].update(z[1])
    for i, kf in enumerate(kfs):
        np.testing.assert_allclose(bank.x[i], np.asarray(kf.x).ravel(), atol=1e-10)
        np.testing.assert_allclose(bank.P[i], kf.P, atol=1e-10)


def test_vectorised_imm_bank_equals_one_filterpy_imm_per_track():
    """The ``imm`` bank against one filterpy IMMEstimator per track: births, coasting (several predicts without
    an update), updates of a subset with a far-off measurement (likelihoods that differ by orders) and removals."""
    from baselines.kalman import FilterpyIMMBank, IMMBank

    rng = np.random.default_rng(3)
    a, b = IMMBank(DT, 1.5, 0.15, 2.0), FilterpyIMMBank(DT, 1.5, 0.15, 2.0)
    for bank in (a, b):
        bank.add(rng.normal(size=(4, 2)) * 0 + np.arange(8).reshape(4, 2))
    for t in range(25):
        for bank in (a, b):
            bank.predict()
        n = len(a)
        rows = np.flatnonzero(rng.random(n) < 0.6)
        z = a.positions()[rows] + rng.normal(0, 0.3, (len(rows), 2))
        if len(rows) and t % 7 == 3:
            z[0] += 2.5  # a jump: the manoeuvre model's likelihood dominates
        for bank in (a, b):
            bank.update(rows, z)
        if t % 5 == 4:
            keep = rng.random(n) < 0.8
            born = rng.normal(size=(2, 2)) * 3
            for bank in (a, b):
                bank.remove(keep)
                bank.add(born)
        assert len(a) == len(b)
        np.testing.assert_allclose(a.positions(), b.positions(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.velocities(), b.velocities(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.position_covs(), b.position_covs(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.mu, np.array([f.mu for f in b.filters]).reshape(-1, 3), atol=1e-9)
    assert a.mu[:, 2].max() > 0.5 > a.mu[:, 2].min()  # the models really were told apart


def test_imm_tracks_a_constant_velocity_object():
    tr = make_tracker("kalman-imm", spread_scale=0.0)
    tr.reset(G)
    for t in range(12):
        tr.step(draw_box(blank_frame(), -3.0 + 1.6 * DT * t, 0.0))
    for t in range(12, 16):
        out = tr.step(None)
    (track,) = tr.tracks()
    assert track["vx"] == pytest.approx(1.6, abs=0.15)
    assert len(cells_over(out) & box_cells(-3.0 + 1.6 * DT * 15, 0.0)) >= 6


def test_segmenter_joins_by_metres_and_gives_centroids():
    seg = Segmenter(G, cluster_distance_m=0.45)
    fg = np.zeros(G.shape, bool)
    fg[10, 10] = fg[10, 12] = True  # 0.4 m apart: one object
    fg[30, 30] = fg[30, 34] = True  # 0.8 m apart: two objects
    d = seg(fg, np.zeros(3))
    assert len(d) == 3 and sorted(d.sizes.tolist()) == [1, 1, 2]
    pair = d.centroids[np.argmax(d.sizes)]
    np.testing.assert_allclose(pair, [(11 - 25) * 0.2, (10 - 25) * 0.2])
    # Under a pose, centroids come out in the world frame.
    d = seg(fg, np.array([1.0, 2.0, np.pi / 2]))
    world = se2.apply(np.array([1.0, 2.0, np.pi / 2]), np.array([[(11 - 25) * 0.2, (10 - 25) * 0.2]]))
    assert np.min(np.hypot(*(d.centroids - world).T)) < 1e-9
    assert len(seg(np.zeros(G.shape, bool), np.zeros(3))) == 0
    # Long links: a knight's move is sqrt(5) * 0.2 = 0.447 m (joins), two diagonal steps 0.566 m (does not);
    # a chain of knight's moves joins three 8-connected pieces into one.
    fg = np.zeros(G.shape, bool)
    fg[5, 5] = fg[6, 7] = fg[7, 9] = True
    fg[40, 40] = fg[42, 42] = True
    d = seg(fg, np.zeros(3))
    assert sorted(d.sizes.tolist()) == [1, 1, 3]


def test_render_spreads_probability_by_position_uncertainty():
    fp = [np.zeros((1, 2))]
    sharp = render_tracks(G, np.zeros((1, 2)), np.zeros((1, 2, 2)), fp)
    assert sharp[25, 25] == pytest.approx(1.0) and sharp.sum() == pytest.approx(1.0)
    blur = render_tracks(G, np.zeros((1, 2)), np.eye(2)[None] * 0.2**2, fp, min_weight=0.0)
    # A one-cell std: the centre keeps 1 / sum(exp(-|d|^2/2)) of the mass, neighbours exp(-1/2) of that.
    d = np.arange(-4, 5)  # 3 std = 3 cells, rounded up to a radius of 4
    var = 1.0 + 0.05**2  # one cell^2 plus the renderer's floor of (0.05 cell)^2
    w = np.exp(-0.5 * (d[:, None] ** 2 + d[None, :] ** 2) / var)
    assert blur[25, 25] == pytest.approx(1.0 / w.sum(), rel=1e-4)
    assert blur[25, 26] / blur[25, 25] == pytest.approx(np.exp(-0.5 / var), rel=1e-4)


def test_render_of_tracks_with_different_kernel_sizes_is_the_sum_of_each_alone():
    # One call draws kernels of radius 0, 1, 2, 4 and 8 cells together (and footprints of 1-3 cells);
    # apart, they must not overlap, so the joint rendering is each track's own added up.
    centres = np.array([[-3.0, -3.0], [-3.0, 2.0], [2.0, -3.0], [2.4, 2.2], [0.0, 0.0]])
    stds = np.array([0.0, 0.05, 0.12, 0.25, 0.5])  # metres; 3 std over 0.2 m cells -> radii 0, 1, 2, 4, 8
    covs = np.array([np.diag([s * s, 0.5 * s * s]) for s in stds])
    covs[3, 0, 1] = covs[3, 1, 0] = 0.3 * stds[3] ** 2  # one correlated
    fps = [np.zeros((1, 2)), np.array([[0.0, 0.0], [0.2, 0.0]]), np.array([[0.0, 0.0], [0.0, 0.2], [0.2, 0.2]]),
           np.zeros((1, 2)), np.array([[0.0, 0.0], [-0.2, 0.0]])]
    joint = render_tracks(G, centres, covs, fps, max_radius=8)
    alone = [render_tracks(G, centres[i : i + 1], covs[i : i + 1], fps[i : i + 1], max_radius=8) for i in range(5)]
    np.testing.assert_allclose(joint, sum(alone), atol=1e-6)
    for a, fp in zip(alone, fps):  # a footprint cell's mass, less the dropped tail and what clipping at 1 cuts
        assert 0.9 * len(fp) <= a.sum() <= len(fp) + 1e-4
    assert np.count_nonzero(alone[0]) == 1 and np.count_nonzero(alone[4]) > 100  # a delta; a wide kernel


def test_persistence_warps_under_egomotion():
    p = PersistenceTracker()
    p.reset(G)
    f = blank_frame()
    f[1, 25, 35] = 1  # 2 m ahead
    f[1, 30, 25] = 1  # 1 m to the left
    p.step(f)
    # Drive 1 m forward: T_{t,t-1} carries old points to x - 1.
    out = p.step(None, np.array([-1.0, 0.0, 0.0]))
    assert cells_over(out) == {(25, 30), (30, 20)}
    # Turn 90 degrees left on the spot (egomotion yaw -pi/2): ahead (1, 0) -> right (0, -1), (-1, 1) -> (1, 1).
    out = p.step(None, np.array([0.0, 0.0, -np.pi / 2]))
    assert cells_over(out) == {(20, 25), (30, 30)}
    # The static tracker's background follows the same egomotion.
    s = StaticTracker(background_min_observations=2)
    s.reset(G)
    s.step(f)
    s.step(f)
    out = s.step(None, np.array([-1.0, 0.0, 0.0]))
    assert cells_over(out) == {(25, 30), (30, 20)}


def test_kalman_tracker_under_egomotion_predicts_in_the_current_sensor_frame():
    # A static sensor world: an object at rest at world (2, 0); the sensor drives forward 0.2 m a frame.
    tr = KalmanOccupancyTracker(spread_scale=0.0, require_egomotion=True, background_min_observations=100)
    tr.reset(G)
    ego = np.array([-0.2, 0.0, 0.0])
    pose = np.zeros(3)
    for t in range(12):
        if t:
            pose = se2.compose(pose, se2.inverse(ego))
        x_s = se2.apply(se2.inverse(pose), np.array([[2.0, 0.5]]))[0]
        out = tr.step(draw_box(blank_frame(), *x_s), ego if t else None)
    for _ in range(4):
        pose = se2.compose(pose, se2.inverse(ego))
        out = tr.step(None, ego)
    x_s = se2.apply(se2.inverse(pose), np.array([[2.0, 0.5]]))[0]
    assert cells_over(out) == box_cells(*x_s)


# --- cell-size-aware defaults -------------------------------------------------------------------
def test_cell_scaled_defaults_resolve_to_the_tuned_metres_on_0_2_m_cells_and_scale_with_the_cell():
    from baselines.config import TrackerConfig

    c = TrackerConfig().for_resolution(0.2)
    assert (c.cluster_distance_m, c.measurement_noise_m, c.moving_min_travel_m, c.report_min_travel_m) == pytest.approx((0.45, 0.15, 1.0, 1.0))
    c1 = TrackerConfig().for_resolution(1.0)
    assert (c1.cluster_distance_m, c1.measurement_noise_m, c1.report_min_travel_m) == pytest.approx((2.25, 0.75, 5.0))
    # A value the user gave is kept.
    assert TrackerConfig(cluster_distance_m=0.6).for_resolution(1.0).cluster_distance_m == 0.6


def _discs_on_1_m_cells(path, frames: int, seed: int):
    """The original DeepTracking setting: 6 discs of 1.5 m radius at 2-5 m/s on 51 x 51 cells of 1 m, 10 Hz."""
    from trackcmp.geometry import GridGeometry
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.discs import write_discs_sequence

    g = GridGeometry.centred(51.0, 1.0)
    return Sequence(write_discs_sequence(path, g, frames, discs=6, radius_m=1.5, speed_mps=(2.0, 5.0),
                                         frame_rate_hz=10.0, beams=320, seed=seed))


def test_kalman_beats_persistence_on_moving_discs_on_1_m_cells(tmp_path):
    """Discs on 1 m cells, scored by the shared evaluator (10 shown / 10 blanked): the defaults in cells must carry over."""
    from baselines import make_tracker
    from baselines.config import TrackerConfig
    from trackcmp.evaluation import EvaluationConfig, evaluate

    seq = _discs_on_1_m_cells(tmp_path / "discs.tcseq", frames=200, seed=1)
    assert seq.geometry.resolution_m == 1.0
    cfg = TrackerConfig(frame_period_s=0.1)
    # With the metre values tuned for 0.2 m cells (clusters split below one 1 m cell, a 0.15 m centroid
    # std gating out every jittering centroid) the margin at +5 is far smaller.
    # (Split-detection merging off for it: merging on the tracks' templates would mend its split clusters.)
    metres = TrackerConfig(frame_period_s=0.1, cluster_distance_m=0.45, measurement_noise_m=0.15, report_min_travel_m=1.0, moving_min_travel_m=1.0,
                           merge_split_detections=False)
    trackers = {"kalman": make_tracker("kalman", cfg), "persistence": make_tracker("persistence", cfg),
                "metres": make_tracker("kalman", metres)}
    res, _ = evaluate(seq, trackers, EvaluationConfig(shown=10, hidden=10, bootstrap=0, examples=0), progress=False)
    at5 = {}
    for name, tr in res["trackers"].items():
        visible = tr["metrics"]["visible"]
        at5[name] = dict(zip(visible["horizon"], visible["pooled_f1"]))[5]
    assert at5["kalman"] > at5["persistence"] + 0.2, at5
    assert at5["kalman"] > at5["metres"] + 0.1, at5


# --- manoeuvre models: CA, CTRV in a vectorised IMM ----------------------------------------------
def test_ctrv_prediction_follows_the_arc_and_its_jacobian_is_right():
    from baselines.kalman import ctrv_predict

    v, w, dt = 5.0, 0.5, 0.1
    x = np.array([10.0, 0.0, 0.0, v, 0.0, 0.0, w])  # on a circle of radius v / w = 10 m about the origin, going anticlockwise
    for _ in range(20):
        x, _ = ctrv_predict(x, dt)
    a = w * 20 * dt
    np.testing.assert_allclose(x[:4], [10 * np.cos(a), 10 * np.sin(a), -v * np.sin(a), v * np.cos(a)], atol=1e-9)
    for w0 in (0.3, 1e-6):  # the general and the straight-line branch
        x0 = np.array([1.0, 2.0, 3.0, -1.0, 0.0, 0.0, w0])
        _, J = ctrv_predict(x0, dt)
        num = np.zeros((7, 7))
        for k in range(7):
            e = np.zeros(7)
            e[k] = 1e-6
            num[:, k] = (ctrv_predict(x0 + e, dt)[0] - ctrv_predict(x0 - e, dt)[0]) / 2e-6
        np.testing.assert_allclose(J, num, atol=1e-5)


def test_single_cv_model_imm_is_the_constant_velocity_filter():
    from baselines.kalman import ConstantVelocityBank, ManoeuvreIMMBank

    a = ConstantVelocityBank(0.1, 2.0, 0.15, 2.0)
    b = ManoeuvreIMMBank(("cv",), 0.1, 2.0, 0.15, 2.0)
    z = np.array([[1.0, 2.0], [5.0, -1.0]])
    a.add(z)
    b.add(z)
    for k in range(5):
        a.predict()
        b.predict()
        zk = z + 0.3 * (k + 1)
        a.update(np.array([0, 1]), zk)
        b.update(np.array([0, 1]), zk)
    np.testing.assert_allclose(b.positions(), a.positions(), atol=1e-9)
    np.testing.assert_allclose(b.velocities(), a.velocities(), atol=1e-9)
    np.testing.assert_allclose(b.position_covs(), a.position_covs(), atol=1e-9)


@pytest.mark.parametrize("model,turning", [("imm-ctrv", True), ("imm-ca", False)])
def test_manoeuvre_imm_predicts_a_manoeuvre_better_than_cv(model, turning):
    """A car turning at 0.4 rad/s (or braking at 3 m/s^2), seen 40 frames with 0.05 m noise, then predicted
    8 frames blind; mean error over 10 noise draws."""
    from baselines.kalman import make_bank

    dt, n, ahead = 0.1, 40, 8
    t = np.arange(n + ahead) * dt
    if turning:
        path = np.stack([12 * np.sin(0.4 * t), 12 * (1 - np.cos(0.4 * t))], -1)  # 4.8 m/s on a 12 m circle
    else:
        path = np.stack([12 * t - 1.5 * t**2, 0 * t], -1)  # 12 m/s, braking at 3 m/s^2
    errors = {"cv": [], model: []}
    for seed in range(10):
        noise = np.random.default_rng(seed).normal(0, 0.05, (n, 2))
        for name in errors:
            bank = make_bank(name, dt, 2.0, 0.05, 5.0)
            bank.add(path[0] + noise[0])
            for k in range(1, n):
                bank.predict()
                bank.update(np.array([0]), (path[k] + noise[k])[None])
            for k in range(ahead):
                bank.predict()
            errors[name].append(float(np.hypot(*(bank.positions()[0] - path[n + ahead - 1]))))
    mean = {k: np.mean(v) for k, v in errors.items()}
    assert mean[model] < 0.6 * mean["cv"], mean


def test_track_on_a_1_m_grid_offers_tune(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app

    path = _discs_on_1_m_cells(tmp_path / "discs.tcseq", frames=30, seed=0).path
    r = CliRunner().invoke(app, ["track", str(path)])
    assert r.exit_code == 0, r.output
    assert "1 m cells" in r.output and "--tune" in r.output


def test_tune_search_space_scales_its_cell_ranges_with_the_grid():
    from baselines.tune import SEARCH_SPACE, space_for_resolution

    s = space_for_resolution(SEARCH_SPACE, 1.0)
    assert s["cluster_distance_m"][1:] == pytest.approx((1.25, 6.0))  # 0.25-1.2 m on 0.2 m cells, five times on 1 m cells
    assert s["process_noise_accel"] == SEARCH_SPACE["process_noise_accel"]  # dynamics are physical: not scaled


# --- issue 43: shape templates, existence, split detections ------------------------------------
def test_coasting_walker_template_is_drawn_at_its_predicted_position_while_its_existence_holds():
    v = 1.6  # one 0.2 m cell per frame along x
    tr = KalmanOccupancyTracker()  # the default drawing: templates
    tr.reset(G)
    for t in range(10):
        tr.step(draw_box(blank_frame(), -3.0 + v * DT * t, 1.0, half_cells=1))
    for k, t in enumerate(range(10, 20)):
        out = tr.step(None)
        (track,) = tr.tracks()
        truth = box_cells(-3.0 + v * DT * t, 1.0)
        if track["existence"] > 0.5:
            assert truth <= cells_over(out), f"blanked frame {k + 1}: the walker is not drawn where it is"
            assert len(cells_over(out) - truth) <= 3, f"blanked frame {k + 1}: drawn far bigger than the walker"
            assert min(out[r, c] for r, c in truth) == pytest.approx(track["existence"], rel=1e-5)
        else:
            assert k >= 5
    # The blur drawing spreads the same walker under the threshold within a few frames (why templates).
    tr = KalmanOccupancyTracker(drawing="blur")
    tr.reset(G)
    for t in range(10):
        tr.step(draw_box(blank_frame(), -3.0 + v * DT * t, 1.0, half_cells=1))
    lost = [not box_cells(-3.0 + v * DT * t, 1.0) <= cells_over(tr.step(None)) for t in range(10, 20)]
    assert any(lost[:5])


def test_existence_fades_while_coasting_and_ends_the_drawing():
    tr = KalmanOccupancyTracker(existence_coast=0.5, existence_max=3.0)
    tr.reset(G)
    for t in range(8):
        tr.step(draw_box(blank_frame(), -3.0 + 1.6 * DT * t, 1.0))
    drawn = []
    for _ in range(10):
        out = tr.step(None)
        drawn.append(bool((out >= 0.5).any()))
    # log-odds 3 - 0.5 k: probability >= 0.5 for 6 frames, then under it: nothing drawn.
    assert drawn == [True] * 6 + [False] * 4


def test_template_accumulates_sightings_and_turns_with_the_heading():
    from baselines.render import template_index, template_lookup

    # A 1.0 x 0.4 m bar along x at the origin, template heading 0; drawn with heading 90 deg it stands along y.
    pts = np.array([[x, y] for x in np.arange(-0.4, 0.41, 0.2) for y in (-0.1, 0.1)])
    T = 5
    hits = np.zeros((1, 2 * T + 1, 2 * T + 1), np.float32)
    row, col, ok = template_index(pts + 0.1, np.array([[0.1, 0.1]]), np.zeros(len(pts)), 0.2, T)
    assert ok.all()
    hits[0, row, col] = 1
    extent = np.array([int(max(abs(row - T).max(), abs(col - T).max()))])
    pose = np.zeros(3)
    flat, track, frac = template_lookup(G, pose, np.array([[0.0, 0.0]]), np.array([0.0]), hits, extent, 0.5)
    r, c = np.divmod(flat, G.cols)
    assert np.ptp(c) == 4 and np.ptp(r) == 1  # 5 cells along x, 2 along y
    flat, track, frac = template_lookup(G, pose, np.array([[0.0, 0.0]]), np.array([np.pi / 2]), hits, extent, 0.5)
    r, c = np.divmod(flat, G.cols)
    assert np.ptp(r) == 4 and np.ptp(c) == 1 and len(flat) == 10  # turned: along y, no holes


def test_a_car_seen_as_two_segments_stays_one_track():
    v = 3.2  # two cells per frame along x
    tr = KalmanOccupancyTracker()
    tr.reset(G)

    def car(t: float, split: bool) -> np.ndarray:
        f = blank_frame()
        r, c, _ = G.cell_of(-4.0 + v * DT * t, -1.0)
        f[1, r - 4 : r + 5, c - 10 : c + 11] = 1  # 4.2 x 1.8 m
        if split:
            f[1, r - 4 : r + 5, c - 3 : c + 4] = 0  # a post in front hides its middle: two segments 1.4 m apart
        return f

    for t in range(6):
        tr.step(car(t, False))
    (before,) = tr.tracks()
    for t in range(6, 10):
        tr.step(car(t, True))
        assert len(tr.last_detections) == 1, f"frame {t}: the two segments were not merged"
        tracks = tr.tracks(confirmed_only=False)
        assert len(tracks) == 1 and tracks["id"][0] == before["id"], f"frame {t}"
    assert tracks["vx"][0] == pytest.approx(v, abs=0.3)
    # Without the merge the two segments are two detections, one of them starting a new track.
    tr = KalmanOccupancyTracker(merge_split_detections=False)
    tr.reset(G)
    for t in range(8):
        tr.step(car(t, t >= 6))
    assert len(tr.tracks(confirmed_only=False)) >= 2


def test_a_walkers_two_legs_are_one_detection_and_one_track():
    v = 1.2
    tr = KalmanOccupancyTracker()
    tr.reset(G)
    for t in range(12):
        f = blank_frame()
        x = -3.0 + v * DT * t
        # Legs 0.6 m apart (beyond the 0.45 m cluster distance) every other frame, 0.4 m (one cluster) between.
        gap = 0.6 if t % 2 else 0.4
        draw_box(f, x, 0.8, 0)
        draw_box(f, x, 0.8 + gap, 0)
        tr.step(f)
        assert len(tr.last_detections) == 1, f"frame {t}"
    (track,) = tr.tracks(confirmed_only=False)
    assert track["y"] == pytest.approx(1.05, abs=0.15) and track["vx"] == pytest.approx(v, abs=0.3)
    # Leg pairing off: the wide frames give two detections.
    tr = KalmanOccupancyTracker(leg_pair_distance_m=0.0)
    tr.reset(G)
    f = draw_box(draw_box(blank_frame(), 0.0, 0.8, 0), 0.0, 1.4, 0)
    tr.step(f)
    assert len(tr.last_detections) == 2


def test_detections_merge_and_leg_pairs():
    from baselines.detection import pair_legs

    seg = Segmenter(G, 0.45)
    f = blank_frame()
    for x, y in ((0.0, 0.0), (0.0, 0.6), (3.0, 0.0), (3.0, 2.0)):  # a leg pair, then two far apart
        draw_box(f, x, y, 0)
    f[1, 40:45, 5] = 1  # a 1 m bar: not leg-sized
    d = seg(f[1] > 0, np.zeros(3))
    assert len(d) == 5
    group = pair_legs(d, 0.7, 0.25)
    assert len(set(group.tolist())) == 4
    m = d.merged(group)
    assert len(m) == 4 and m.sizes.sum() == d.sizes.sum()
    c = m.centroids[np.argmin(np.hypot(*m.centroids.T))]
    assert c == pytest.approx([0.0, 0.3])
    assert sorted(m.flat_cells.tolist()) == sorted(d.flat_cells.tolist())
    assert d.merged(np.arange(5)) is d
