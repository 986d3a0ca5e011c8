"""Bounds from the simulator (trackcmp.simulate.bounds): a predictor that knows the world, served through
the Tracker protocol and scored by the shared evaluator."""

import numpy as np
import pytest

from trackcmp.evaluation import EvaluationConfig
from trackcmp.evaluation.runner import evaluate
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import Sequence, SequenceWriter
from trackcmp.simulate.bounds import FrameLookupTracker, bound_predictions
from trackcmp.simulate.world_sequences import write_worlds_sequence
from trackcmp.simulate.world_spec import WorldRanges


def _grids(n, seed=0):
    """n random (2, 3, 3) observations, occupancy within visibility, no two alike."""
    rng = np.random.default_rng(seed)
    while True:
        g = rng.integers(0, 2, (n, 2, 3, 3)).astype(np.uint8)
        g[:, 1] &= g[:, 0]
        if len({x.tobytes() for x in g}) == n:
            return g


def test_frame_lookup_serves_the_frame_it_is_at():
    grids = _grids(8)
    probs = np.arange(8, dtype=np.float32)[:, None, None] * np.ones((8, 3, 3), np.float32)
    tr = FrameLookupTracker(probs, grids, "lookup")
    tr.reset(GridGeometry(3, 3, 1.0, 1, 1))
    outs = [tr.step(grids[3]), tr.step(grids[4]), tr.step(None), tr.step(None)]
    assert [float(o[0, 0]) for o in outs] == [3, 4, 5, 6]
    tr.reset(None)  # a new window starts anywhere
    assert float(tr.step(grids[0])[0, 0]) == 0


def test_frame_lookup_tells_repeated_scenes_apart_by_the_frames_that_follow():
    grids = _grids(8)
    grids[5] = grids[1]  # the scene at 1 repeats at 5; what follows differs
    probs = np.arange(8, dtype=np.float32)[:, None, None] * np.ones((8, 3, 3), np.float32)
    tr = FrameLookupTracker(probs, grids)
    tr.reset(None)
    tr.step(grids[5])
    tr.step(grids[6])  # only 5 is followed by 6
    assert float(tr.step(None)[0, 0]) == 7
    # shown frames that occur at two places are refused once something must be predicted
    grids[6] = grids[2]
    tr = FrameLookupTracker(probs, grids)
    tr.reset(None)
    tr.step(grids[1]), tr.step(grids[2])
    with pytest.raises(ValueError, match="occur at 2 places"):
        tr.step(None)


def test_frame_lookup_refuses_what_it_cannot_place():
    grids = _grids(4)
    with pytest.raises(ValueError, match="3 predicted frames for a sequence of 4"):
        FrameLookupTracker(np.zeros((3, 3, 3), np.float32), grids)
    tr = FrameLookupTracker(np.zeros((4, 3, 3), np.float32), grids, "lookup")
    tr.reset(None)
    with pytest.raises(ValueError, match="lookup: the tracker must see a window's first frame"):
        tr.step(None)
    tr.reset(None)
    with pytest.raises(ValueError, match="not frames of this sequence"):
        tr.step(np.stack([np.ones((3, 3), np.uint8), 1 - grids[:, 1].max(axis=0)]))


def test_without_sensor_noise_the_clairvoyant_scores_one(tmp_path):
    """With noise-free scans the observation is a function of the world's state, so the predictor that
    knows the state predicts every blanked frame exactly; the others know less and score no more."""
    path = write_worlds_sequence(tmp_path / "w.tcseq", "test", [0], 40,
                                 ranges=WorldRanges(range_noise_m=(0.0, 0.0), dropout=(0.0, 0.0)))
    seq = Sequence(path)
    p = bound_predictions(seq, draws=1, seed=0, shown=10, hidden=10)
    assert set(p) == {"clairvoyant", "perfect-cv", "perfect-frozen", "clairvoyant-map"}
    vis, occ = seq.grids[:, 0] > 0, seq.grids[:, 1] > 0
    assert np.array_equal(p["clairvoyant"][vis] >= 0.5, occ[vis])
    # the shown frames' present is known to the perfect trackers too (where a cell is never seen, the
    # clairvoyant falls back on the truth and the others on the map: compare where those agree)
    shown = np.r_[0:10, 20:30]
    same = (seq.truth[shown] > 0) == (seq.static_map[shown] > 0)
    assert np.array_equal(p["perfect-cv"][shown][same], p["clairvoyant"][shown][same])
    trackers = {n: FrameLookupTracker(q, seq.grids, n) for n, q in p.items()}
    res, _ = evaluate(seq, trackers, EvaluationConfig(shown=10, hidden=10, split="all", bootstrap=0), progress=False)
    f1 = {n: np.asarray(res["trackers"][n]["metrics"]["visible"]["f1_mean"]) for n in p}
    blanked = np.asarray(res["trackers"]["clairvoyant"]["metrics"]["visible"]["horizon"]) >= 1
    assert np.allclose(f1["clairvoyant"][blanked], 1.0)
    for n in ("perfect-cv", "perfect-frozen", "clairvoyant-map"):
        assert np.all(f1[n][blanked] <= 1.0 + 1e-9)
    assert f1["clairvoyant-map"][blanked].mean() < 1.0  # the traffic is seen, and the map alone misses it


def test_bounds_need_generated_worlds(tmp_path):
    g = GridGeometry(3, 3, 1.0, 1, 1)
    with SequenceWriter(tmp_path / "s.tcseq", g, frame_rate_hz=8.0) as w:
        for i in range(4):
            w.append(_grids(1, i)[0], i / 8.0, egomotion=np.zeros(3))
    with pytest.raises(ValueError, match="generated worlds with truth"):
        bound_predictions(Sequence(tmp_path / "s.tcseq"), draws=1, seed=0, shown=2, hidden=2)


def test_a_drive_scanned_again_from_its_state_gives_its_frames():
    """DrivingSimulator.lidar_scan of other_agents() from the frame's own pose and tilt is the frame's
    scan (noise-free, so exactly): the perfect-tracker bounds of a drive re-cast scenes this way."""
    from trackcmp.simulate.driving import DrivingSimulator
    from trackcmp.simulate.worlds import draw_driving

    sim = DrivingSimulator(draw_driving(2_000_000_001, frames=6, noise_free=True))
    rng = np.random.default_rng(0)
    n = 0
    for f in sim.frames():
        shapes, objects = sim.other_agents()
        assert len(shapes) == len(objects) and sim.ego_id not in set(objects["id"].tolist())
        grid, ranges, _ = sim.lidar_scan(shapes, f.pose, float(f.tilt[0]), float(f.tilt[1]), rng)
        assert np.array_equal(grid, f.grid) and np.array_equal(ranges, f.scan)
        n += 1
    assert n == 6


def test_bounds_of_a_drive(tmp_path):
    from trackcmp.simulate.world_sequences import write_driving_worlds_sequence

    seq = Sequence(write_driving_worlds_sequence(tmp_path / "d.tcseq", "test", [0], 20))
    p = bound_predictions(seq, draws=1, seed=0, shown=5, hidden=5)
    shown = np.r_[0:5, 10:15]
    for q in p.values():
        assert q.shape == (20,) + seq.geometry.shape and q.min() >= 0 and q.max() <= 1
    same = (seq.truth[shown] > 0) == (seq.static_map[shown] > 0)  # the never-seen cells' fallbacks agree
    assert np.array_equal(p["perfect-cv"][shown][same], p["clairvoyant"][shown][same])
    assert np.array_equal(p["perfect-frozen"][shown][same], p["clairvoyant"][shown][same])
    assert not np.array_equal(p["perfect-cv"], p["perfect-frozen"])  # the traffic moves on
