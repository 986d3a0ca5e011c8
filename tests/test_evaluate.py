"""The shared evaluator: hand-computed scores, masks, identical windows, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trackcmp.evaluation import EvaluationConfig, ResultsFormatError, TrackerOutputError, evaluate, load_results, save_results
from trackcmp.evaluation.masks import chain_egomotion, footprint_labels, predictable_masks
from trackcmp.evaluation.protocol import plan_windows, split_frames
from trackcmp.evaluation.scoring import average_precision, bootstrap_indices, bootstrap_interval
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_DTYPE, Sequence, SequenceWriter

from fakes import ConstantTracker, PersistenceTracker

G5 = GridGeometry(rows=5, cols=5, resolution_m=0.2, sensor_row=2, sensor_col=2)


# ------------------------------------------------------------------------------------------------
# Tiny trackers and sequences


class FixedTracker:
    """Returns the same grid at every step."""

    def __init__(self, grid, name="fixed"):
        self.grid = np.asarray(grid, np.float32)
        self.name = name

    def reset(self, geometry):
        pass

    def step(self, frame, egomotion=None):
        return self.grid


class OracleTracker:
    """Knows the future observation: returns the observed occupancy of each frame of the sequence."""

    name = "oracle"

    def __init__(self, seq):
        self.occ = np.asarray(seq.grids[:, 1], np.float32)
        self.t = 0

    def reset(self, geometry):
        pass

    def set_start(self, start):
        self.t = start

    def step(self, frame, egomotion=None):
        out = self.occ[self.t]
        self.t += 1
        return out


class RecordingTracker:
    """Records what the evaluator feeds it."""

    def __init__(self, name):
        self.name = name
        self.log = []

    def reset(self, geometry):
        self.log.append(("reset", geometry))
        self.shape = geometry.shape

    def step(self, frame, egomotion=None):
        self.log.append(("step", None if frame is None else frame.copy(), None if egomotion is None else np.array(egomotion)))
        return np.zeros(self.shape, np.float32)


def write_seq(path, grids, truth=None, objects=None, poses=None, geometry=G5, rate=8.0, sensor=None):
    with SequenceWriter(path, geometry, frame_rate_hz=rate, has_truth=truth is not None, has_objects=objects is not None, sensor=sensor) as w:
        for t, grid in enumerate(grids):
            w.append(
                grid,
                t / rate,
                pose=(0.0, 0.0, 0.0) if poses is None else poses[t],
                truth=None if truth is None else truth[t],
                objects=None if objects is None else objects[t],
            )
    return Sequence(path)


def random_seq(path, frames=40, seed=0, truth=False, geometry=G5):
    rng = np.random.default_rng(seed)
    vis = (rng.random((frames,) + geometry.shape) < 0.8).astype(np.uint8)
    tru = (rng.random((frames,) + geometry.shape) < 0.3).astype(np.uint8)
    grids = np.stack([vis, tru & vis], axis=1)
    return write_seq(path, grids, truth=tru if truth else None, geometry=geometry)


# ------------------------------------------------------------------------------------------------
# Hand-computed scores


def test_f1_precision_recall_hand_computed(tmp_path):
    # Frame 1 (the one blanked frame): visible everywhere but column 4; occupied (2,2), (2,3), (1,1).
    vis = np.ones((5, 5), np.uint8)
    vis[:, 4] = 0
    occ = np.zeros((5, 5), np.uint8)
    occ[2, 2] = occ[2, 3] = occ[1, 1] = 1
    g0 = np.stack([np.ones((5, 5), np.uint8), np.zeros((5, 5), np.uint8)])
    seq = write_seq(tmp_path / "s.tcseq", [g0, np.stack([vis, occ])])
    pred = np.zeros((5, 5), np.float32)
    pred[2, 2] = 0.9  # TP
    pred[0, 0] = 0.5  # FP (0.5 counts as occupied)
    pred[2, 4] = 1.0  # outside the visible cells: never counts
    pred[1, 1] = 0.49  # FN
    r, _ = evaluate(seq, {"fixed": FixedTracker(pred)}, EvaluationConfig(shown=1, hidden=1, bootstrap=0), progress=False)
    m = r["trackers"]["fixed"]["metrics"]["visible"]
    assert m["horizon"] == [0, 1]
    assert m["pooled"]["tp"][1] == 1 and m["pooled"]["fp"][1] == 1 and m["pooled"]["fn"][1] == 2
    assert m["pooled"]["tn"][1] == 20 - 4
    assert m["f1_mean"][1] == pytest.approx(2 * 1 / (2 * 1 + 1 + 2))
    assert m["precision_mean"][1] == pytest.approx(0.5)
    assert m["recall_mean"][1] == pytest.approx(1 / 3)
    # Shown frame 0: all visible, nothing occupied; the prediction has 3 positives -> F1 = 0, precision 0.
    assert m["f1_mean"][0] == 0.0 and m["pooled"]["fp"][0] == 3
    assert m["recall_mean"][0] is None  # no occupied cell: recall undefined
    # Brier on frame 1 over the 20 visible cells, by hand.
    err = (pred[:, :4] - occ[:, :4]) ** 2
    assert m["brier"][1] == pytest.approx(float(err.mean()), rel=1e-5)


def test_f1_is_mean_of_per_frame_scores_not_pooled(tmp_path):
    # Window A: target 1 cell hit (F1 1); window B: target 3 cells, 1 hit (F1 0.5). Mean 0.75; pooled 4/6.
    full = np.ones((5, 5), np.uint8)
    blank = np.zeros((5, 5), np.uint8)
    a = blank.copy()
    a[0, 0] = 1
    b = blank.copy()
    b[0, 0] = b[4, 4] = b[4, 3] = 1
    grids = [np.stack([full, blank]), np.stack([full, a]), np.stack([full, blank]), np.stack([full, b])]
    seq = write_seq(tmp_path / "s.tcseq", grids)
    pred = np.zeros((5, 5), np.float32)
    pred[0, 0] = 1
    r, _ = evaluate(seq, {"f": FixedTracker(pred)}, EvaluationConfig(shown=1, hidden=1, bootstrap=200), progress=False)
    m = r["trackers"]["f"]["metrics"]["visible"]
    assert m["f1_mean"][1] == pytest.approx(0.75)
    assert m["pooled_f1"][1] == pytest.approx(2 * 2 / (2 * 2 + 0 + 2))
    assert m["frames_scored"] == [2, 2]
    assert m["f1_ci_low"][1] <= 0.75 <= m["f1_ci_high"][1]


def test_average_precision_perfect_ranking_and_constant():
    pos = np.zeros(10, np.int64)
    neg = np.zeros(10, np.int64)
    pos[9], neg[0] = 5, 20  # every positive ranked above every negative
    assert average_precision(pos, neg) == pytest.approx(1.0)
    pos2 = np.zeros(10, np.int64)
    neg2 = np.zeros(10, np.int64)
    pos2[5], neg2[5] = 3, 9  # a constant predictor: AP = base rate
    assert average_precision(pos2, neg2) == pytest.approx(0.25)
    assert np.isnan(average_precision(np.zeros(10, np.int64), neg))


def test_bootstrap_is_seeded_and_brackets_the_mean():
    vals = np.random.default_rng(1).random((50, 3))
    i1, i2 = bootstrap_indices(50, 300, seed=4), bootstrap_indices(50, 300, seed=4)
    assert np.array_equal(i1, i2)
    lo, hi = bootstrap_interval(vals, i1, 0.95)
    assert np.all(lo < vals.mean(0)) and np.all(vals.mean(0) < hi)
    assert np.all(hi - lo < 0.3)


# ------------------------------------------------------------------------------------------------
# Masks


def test_cells_outside_the_mask_never_count(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=40, truth=True)
    vis = np.asarray(seq.grids[:, 0]) > 0

    class Noisy:
        name = "noisy"

        def __init__(self, outside_value):
            self.v = outside_value

        def reset(self, g):
            self.t = -1

        def step(self, frame, ego=None):
            self.t += 1
            return self.grid_at(self.t)

    # Predictions equal on visible cells; anything at all on the invisible ones.
    rng = np.random.default_rng(3)
    base = rng.random((40, 5, 5)).astype(np.float32)
    starts = plan_windows(seq, EvaluationConfig()).starts

    def tracker_with(outside):
        tr = Noisy(outside)
        frame_of_step = np.concatenate([np.arange(s, s + 20) for s in starts])
        it = iter(frame_of_step)

        def grid_at(_):
            f = next(it)
            p = base[f].copy()
            p[~vis[f]] = outside
            return p

        tr.grid_at = grid_at
        return tr

    cfg = EvaluationConfig(shown=10, hidden=10, bootstrap=50)
    r0, _ = evaluate(seq, {"t": tracker_with(0.0)}, cfg, progress=False)
    r1, _ = evaluate(seq, {"t": tracker_with(1.0)}, cfg, progress=False)
    v0, v1 = r0["trackers"]["t"]["metrics"], r1["trackers"]["t"]["metrics"]
    assert v0["visible"] == v1["visible"]
    # ...but the truth on the whole grid sees the difference, and the occluded cells do too.
    assert v0["occluded"]["pooled"] != v1["occluded"]["pooled"]


def test_occluded_target_uses_only_unseen_cells(tmp_path):
    vis = np.ones((5, 5), np.uint8)
    vis[:, 3:] = 0
    truth = np.zeros((5, 5), np.uint8)
    truth[2, 1] = truth[2, 3] = truth[2, 4] = 1
    grid = np.stack([vis, truth & vis])
    seq = write_seq(tmp_path / "s.tcseq", [grid, grid], truth=[truth, truth])
    pred = np.zeros((5, 5), np.float32)
    pred[2, 3] = 1.0  # an occluded object cell, tracked
    pred[0, 4] = 1.0  # an occluded free cell predicted occupied
    r, _ = evaluate(seq, {"f": FixedTracker(pred)}, EvaluationConfig(shown=1, hidden=1, bootstrap=0), progress=False)
    occl = r["trackers"]["f"]["metrics"]["occluded"]["pooled"]
    assert (occl["tp"][1], occl["fp"][1], occl["fn"][1], occl["tn"][1]) == (1, 1, 1, 7)
    whole = r["trackers"]["f"]["metrics"]["truth"]["pooled"]
    assert (whole["tp"][1], whole["fp"][1], whole["fn"][1]) == (1, 1, 2)


def test_predictable_mask_follows_the_egomotion():
    vis = np.zeros((5, 5), np.uint8)
    vis[:, :3] = 1  # columns 0..2 seen in the last shown frame
    # The sensor drives 0.2 m (one cell) forward per frame: points move by -0.2 m in x.
    ego = np.array([[-0.2, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    m = predictable_masks(vis, ego, G5)
    assert np.array_equal(m[0].any(axis=0), [True, True, False, False, False])
    assert np.array_equal(m[1].any(axis=0), [True, False, False, False, False])
    assert m[0].all(axis=0)[:2].all()
    assert np.allclose(chain_egomotion(ego)[-1], [-0.4, 0.0, 0.0])
    ahead = np.zeros((5, 5), np.uint8)
    ahead[2, 3:] = 1
    turned = predictable_masks(ahead, np.array([[0.0, 0.0, -np.pi / 2]]), G5)[0]
    # T_{t+1,t} = rotation by -90 deg: a point ahead (x > 0) in frame t lies at y < 0 (rows below the sensor).
    expect = np.zeros((5, 5), bool)
    expect[:2, 2] = True
    assert np.array_equal(turned, expect)


def test_moving_sensor_gets_moving_defaults_and_predictable_mask(tmp_path):
    frames = 12
    grids = np.zeros((frames, 2, 5, 5), np.uint8)
    grids[:, 0] = 1
    poses = [(0.2 * t, 0.0, 0.0) for t in range(frames)]
    seq = write_seq(tmp_path / "m.tcseq", grids, poses=poses, rate=10.0)
    plan = plan_windows(seq, EvaluationConfig())
    assert (plan.shown, plan.hidden, plan.moving, plan.predictable) == (5, 5, True, True)
    r, _ = evaluate(seq, {"c": ConstantTracker(0.7)}, EvaluationConfig(bootstrap=0), progress=False)
    cells = r["trackers"]["c"]["metrics"]["visible"]["cells_scored"]
    # Shown frames score all 25 visible cells; blanked +h only the columns still predictable: 5 * (5 - h).
    assert cells[:5] == [25] * 5
    assert cells[5:] == [5 * (5 - h) for h in range(1, 6)]


def test_footprint_labels_rasterise_objects_in_the_sensor_frame():
    obj = np.zeros(1, OBJECT_DTYPE)
    obj["x"], obj["y"], obj["length"], obj["width"], obj["cls"] = 1.4, 1.0, 0.6, 0.2, 2
    # The sensor sits at world (1.0, 1.0): the object is 0.4 m ahead, covering x = 0.2, 0.4, 0.6.
    lab = footprint_labels(obj, np.array([1.0, 1.0, 0.0]), G5)
    expect = np.full((5, 5), -1)
    expect[2, 3:5] = 2  # cols of x = 0.2, 0.4 (0.6 lies off this 5 x 5 grid)
    assert np.array_equal(lab, expect)
    # The sensor turned by 90 deg: the object (world +x) is now on the sensor's right (-y).
    lab2 = footprint_labels(obj, np.array([1.0, 1.0, np.pi / 2]), G5)
    expect2 = np.full((5, 5), -1)
    expect2[0:2, 2] = 2
    assert np.array_equal(lab2, expect2)


def test_occlusion_recall_by_class(tmp_path):
    vis = np.ones((5, 5), np.uint8)
    vis[:, 3:] = 0
    truth = np.zeros((5, 5), np.uint8)
    # A car hidden entirely (cells (2,3), (2,4)), a seen pedestrian (0,0), a cyclist half seen ((4,2) seen, (4,3) not).
    truth[2, 3] = truth[2, 4] = truth[0, 0] = truth[4, 2] = truth[4, 3] = 1
    objs = np.zeros(3, OBJECT_DTYPE)
    objs["x"] = [0.3, -0.4, 0.1]
    objs["y"] = [0.0, -0.4, 0.4]
    objs["length"] = [0.4, 0.1, 0.4]
    objs["width"] = [0.1, 0.1, 0.1]
    objs["cls"] = [0, 3, 2]
    grid = np.stack([vis, truth & vis])
    seq = write_seq(tmp_path / "s.tcseq", [grid, grid], truth=[truth, truth], objects=[objs, objs])
    pred = np.zeros((5, 5), np.float32)
    pred[2, 3] = 0.8
    pred[4, 3] = 0.9
    r, _ = evaluate(seq, {"f": FixedTracker(pred)}, EvaluationConfig(shown=1, hidden=1, bootstrap=0), progress=False)
    rec = r["trackers"]["f"]["occlusion_recall_by_class"]
    assert rec["car"]["occluded_cells_blanked"] == 2 and rec["car"]["recall_blanked"] == pytest.approx(0.5)
    assert rec["cyclist"]["occluded_cells_blanked"] == 1 and rec["cyclist"]["recall_blanked"] == 1.0
    assert rec["pedestrian"]["occluded_cells_blanked"] == 0 and rec["pedestrian"]["recall_blanked"] is None
    hid = r["trackers"]["f"]["hidden_object_recall_by_class"]
    assert hid["car"]["occluded_cells_blanked"] == 2 and hid["car"]["recall_blanked"] == pytest.approx(0.5)
    assert hid["cyclist"]["occluded_cells_blanked"] == 0  # partly seen: not a hidden object


def test_visible_recall_by_speed_on_footprint_truth(tmp_path):
    """Without visible-surface labels the seen footprint cells are scored by their object's speed: a walker crossing
    one 0.2 m cell a frame at 8 Hz (1.6 m/s) is kept by a last-frame copy while shown and lost once blanked."""
    frames = 4
    objs, truth = [], np.zeros((frames, 5, 5), np.uint8)
    for t in range(frames):
        o = np.zeros(1, OBJECT_DTYPE)
        o["x"], o["y"], o["vx"], o["length"], o["width"], o["cls"] = -0.4 + 0.2 * t, -0.4, 1.6, 0.1, 0.1, 3
        objs.append(o)
        truth[t, 0, t] = 1
    vis = np.ones((frames, 5, 5), np.uint8)
    seq = write_seq(tmp_path / "w.tcseq", np.stack([vis, truth], axis=1), truth=truth, objects=objs)

    class LastFrame:
        name = "last"

        def reset(self, geometry):
            self.last = None

        def step(self, frame, egomotion=None):
            if frame is not None:
                self.last = frame[1].astype(np.float32)
            return self.last

    r, _ = evaluate(seq, {"last": LastFrame()}, EvaluationConfig(shown=2, hidden=2, bootstrap=0), progress=False)
    rec = r["trackers"]["last"]["visible_recall_by_speed"]
    assert rec["1-2 m/s"]["visible_cells"] == [1, 1, 1, 1]
    assert rec["1-2 m/s"]["recall"] == [1.0, 1.0, 0.0, 0.0]
    assert rec["1-2 m/s"]["visible_cells_blanked"] == 2 and rec["1-2 m/s"]["recall_blanked"] == 0.0
    assert all(rec[b]["visible_cells_blanked"] == 0 for b in rec if b != "1-2 m/s")


def test_hidden_object_mask():
    from trackcmp.evaluation.masks import hidden_object_mask

    index = np.full((3, 4), -1, np.int16)
    index[0, :2] = 0  # object 0: one visible cell
    index[2, 1:4] = 1  # object 1: none visible
    vis = np.zeros((3, 4), np.uint8)
    vis[0, 0] = 1
    vis[1, :] = 1
    m = hidden_object_mask(index, vis)
    expect = np.zeros((3, 4), bool)
    expect[2, 1:4] = True
    assert np.array_equal(m, expect)
    assert not hidden_object_mask(np.full((3, 4), -1, np.int16), vis).any()


# ------------------------------------------------------------------------------------------------
# Protocol


def test_every_tracker_sees_identical_windows(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=50)
    a, b = RecordingTracker("a"), RecordingTracker("b")
    cfg = EvaluationConfig(shown=3, hidden=2, stride=4, chunk_frames=9)  # several chunks, overlapping windows
    r, _ = evaluate(seq, {"a": a, "b": b}, cfg, progress=False)
    assert r["protocol"]["starts"] == list(range(0, 46, 4))
    assert len(a.log) == len(b.log) == 12 * (1 + 5)
    grids = np.asarray(seq.grids)
    for (ka, *va), (kb, *vb) in zip(a.log, b.log):
        assert ka == kb
        if ka == "reset":
            assert va[0] == vb[0] == seq.geometry
            continue
        fa, ea = va
        fb, eb = vb
        assert (fa is None) == (fb is None)
        if fa is not None:
            assert np.array_equal(fa, fb)
        assert np.array_equal(ea, eb)
    # Frames 0..2 of each window are the sequence's frames, then two blanked steps.
    w = 0
    i = 0
    for entry in a.log:
        if entry[0] == "reset":
            s, i = r["protocol"]["starts"][w], 0
            w += 1
            continue
        if i < 3:
            assert np.array_equal(entry[1], grids[s + i])
        else:
            assert entry[1] is None
        i += 1


def test_frames_given_to_trackers_are_read_only(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=20)

    class Vandal:
        name = "vandal"

        def reset(self, g):
            pass

        def step(self, frame, ego=None):
            if frame is not None:
                frame[:] = 0
            return np.zeros((5, 5), np.float32)

    from trackcmp.evaluation import TrackerFailure

    with pytest.raises(TrackerFailure, match="'v' failed .* read-only"):
        evaluate(seq, {"v": Vandal()}, progress=False)


def test_test_split_is_the_last_fraction_of_frames(tmp_path):
    assert split_frames(100, "test", 0.2) == (80, 100)
    assert split_frames(100, "train", 0.2) == (0, 80)
    assert split_frames(100, "all", 0.2) == (0, 100)
    seq = random_seq(tmp_path / "s.tcseq", frames=100)
    plan = plan_windows(seq, EvaluationConfig(split="test", shown=5, hidden=5))
    assert plan.starts.tolist() == [80, 90]


def test_batched_mode_matches_stepping(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=60, truth=True)

    class Batched(PersistenceTracker):
        name = "batched"
        calls = 0

        def predict_windows(self, grids, shown, egomotion=None):
            Batched.calls += 1
            out = np.zeros(grids.shape[:2] + grids.shape[3:], np.float32)
            for b in range(len(grids)):
                self.reset(G5)
                for i in range(grids.shape[1]):
                    out[b, i] = self.step(grids[b, i] if i < shown else None)
            return out

    cfg = EvaluationConfig(shown=4, hidden=4, stride=3, bootstrap=100, batched="on")
    r1, _ = evaluate(seq, {"x": Batched()}, cfg, progress=False)
    r2, _ = evaluate(seq, {"x": PersistenceTracker()}, cfg, progress=False)
    assert Batched.calls >= 1
    assert r1["trackers"]["x"]["metrics"] == r2["trackers"]["x"]["metrics"]
    # "auto" batches only a tracker on an accelerator; "off" never batches.
    Batched.calls = 0
    evaluate(seq, {"x": Batched()}, EvaluationConfig(shown=4, hidden=4, bootstrap=0), progress=False)
    on_gpu = Batched()
    on_gpu.device = "cuda"
    evaluate(seq, {"x": on_gpu}, EvaluationConfig(shown=4, hidden=4, bootstrap=0, batched="off"), progress=False)
    assert Batched.calls == 0
    evaluate(seq, {"x": on_gpu}, EvaluationConfig(shown=4, hidden=4, bootstrap=0), progress=False)
    assert Batched.calls >= 1


# ------------------------------------------------------------------------------------------------
# Bad input


def test_wrong_shape_nan_and_range_are_named(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=20)
    with pytest.raises(TrackerOutputError, match=r"'bad'.*shape \(4, 5\).*\(5, 5\)"):
        evaluate(seq, {"bad": FixedTracker(np.zeros((4, 5)))}, progress=False)
    nan = np.zeros((5, 5))
    nan[1, 1] = np.nan
    with pytest.raises(TrackerOutputError, match=r"'nan'.*NaN in 1 cells.*frame 0, step 0"):
        evaluate(seq, {"nan": FixedTracker(nan)}, progress=False)
    with pytest.raises(TrackerOutputError, match=r"values in \[2, 2\].*lie in \[0, 1\]"):
        evaluate(seq, {"big": FixedTracker(np.full((5, 5), 2.0))}, progress=False)

    class ReturnsNone(ConstantTracker):
        def step(self, frame, egomotion=None):
            return None if frame is None else super().step(frame)

    with pytest.raises(TrackerOutputError, match=r"returned None.*blanked \+1"):
        evaluate(seq, {"none": ReturnsNone()}, progress=False)
    with pytest.raises(TypeError, match="not a Tracker"):
        evaluate(seq, {"x": object()}, progress=False)

    class Crashes(ConstantTracker):
        def step(self, frame, egomotion=None):
            if frame is None:
                raise KeyError("no track 7")
            return super().step(frame)

    from trackcmp.evaluation import TrackerFailure

    with pytest.raises(TrackerFailure, match=r"'boom' failed in the window starting at frame 0, step 10 \(blanked \+1\): KeyError"):
        evaluate(seq, {"boom": Crashes()}, progress=False)


def test_sequence_too_short_for_one_window(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=15)
    with pytest.raises(ValueError, match=r"15 frames are too few for one window of 10 shown \+ 10 blanked"):
        evaluate(seq, {"c": ConstantTracker()}, progress=False)
    with pytest.raises(ValueError, match=r"in the 'test' split"):
        plan_windows(random_seq(tmp_path / "t.tcseq", frames=40), EvaluationConfig(split="test"))


def test_bad_config_values():
    with pytest.raises(ValueError, match="shown must be a positive"):
        EvaluationConfig(shown=0)
    with pytest.raises(ValueError, match="split must be one of"):
        EvaluationConfig(split="val")
    with pytest.raises(ValueError, match="predictable_mask"):
        EvaluationConfig(predictable_mask="yes")


def test_results_round_trip_and_version_check(tmp_path):
    seq = random_seq(tmp_path / "s.tcseq", frames=40, truth=True)
    r, ex = evaluate(seq, {"c": ConstantTracker(), "last": PersistenceTracker()}, EvaluationConfig(bootstrap=20), progress=False)
    p = save_results(tmp_path / "r.json", r, ex)
    assert (tmp_path / "r.examples.npz").is_file() and not list(tmp_path.glob("*.partial"))
    doc = load_results(p)
    assert doc["trackers"]["last"]["metrics"]["visible"]["f1_mean"] == r["trackers"]["last"]["metrics"]["visible"]["f1_mean"]
    assert doc["sequence"]["frames"] == 40 and doc["config"]["bootstrap"] == 20
    raw = json.loads(p.read_text())
    raw["schema_version"] = 99
    (tmp_path / "v99.json").write_text(json.dumps(raw))
    with pytest.raises(ResultsFormatError, match="schema version 99"):
        load_results(tmp_path / "v99.json")
    (tmp_path / "foreign.json").write_text('{"hello": 1}')
    with pytest.raises(ResultsFormatError, match="not a trackcmp results file"):
        load_results(tmp_path / "foreign.json")
    with pytest.raises(FileNotFoundError, match="no such results file"):
        load_results(tmp_path / "missing.json")


def test_oracle_scores_one_and_persistence_decays(tmp_path):
    # A 3-cell object crossing a 21 x 21 grid at one cell per frame, fully visible.
    g = GridGeometry.centred(4.0, 0.2)
    frames = 40
    grids = np.zeros((frames, 2) + g.shape, np.uint8)
    grids[:, 0] = 1
    for t in range(frames):
        grids[t, 1, 10, t % 19 : t % 19 + 3] = 1
    seq = write_seq(tmp_path / "o.tcseq", grids, geometry=g)
    oracle = OracleTracker(seq)

    starts = iter(plan_windows(seq, EvaluationConfig()).starts)
    orig_reset = oracle.reset
    oracle.reset = lambda geometry: (orig_reset(geometry), oracle.set_start(int(next(starts))))
    r, _ = evaluate(seq, {"oracle": oracle, "last": PersistenceTracker()}, EvaluationConfig(bootstrap=50), progress=False)
    f1o = r["trackers"]["oracle"]["metrics"]["visible"]["f1_mean"]
    f1p = r["trackers"]["last"]["metrics"]["visible"]["f1_mean"]
    assert all(v == 1.0 for v in f1o)
    assert f1p[10] == pytest.approx(2 * 2 / (2 * 2 + 1 + 1))  # +1: 2 of 3 cells overlap
    assert f1p[12] == 0.0  # +3: no overlap left


def test_odometry_section_only_for_estimated_egomotion(tmp_path):
    from trackcmp import se2
    from trackcmp.evaluation.odometry import odometry_section
    from trackcmp.odometry.poses import integrate_egomotion

    frames = 30
    grids = np.zeros((frames, 2, 5, 5), np.uint8)
    poses = np.array([(0.5 * t, 0.0, 0.0) for t in range(frames)])
    true_ego = se2.egomotion_from_poses(poses)
    assert np.allclose(integrate_egomotion(true_ego, poses[0]), poses)
    plain = write_seq(tmp_path / "p.tcseq", grids, poses=poses, rate=10.0)
    assert odometry_section(plain) is None
    # Odometry that under-estimates every step by 1 cm: 29 steps -> 0.29 m behind at the end.
    est_ego = true_ego.copy()
    est_ego[1:, 0] += 0.01  # T_{t,t-1} x = -0.5 m; +0.01 is 0.49 m forward per step
    with SequenceWriter(tmp_path / "o.tcseq", G5, frame_rate_hz=10.0, provenance={"egomotion": "kiss-icp"}) as w:
        for t in range(frames):
            w.append(grids[t], t / 10.0, pose=poses[t], egomotion=est_ego[t])
    sec = odometry_section(Sequence(tmp_path / "o.tcseq"))
    assert sec is not None and "kiss-icp" in sec["label"]
    e = sec["errors"]
    assert e["final_position_error_m"] == pytest.approx(0.29, abs=1e-9)
    assert e["distance_travelled_m"] == pytest.approx(14.5)
    assert e["drift_percent_of_distance"] == pytest.approx(100 * 0.29 / 14.5)
    assert e["per_frame_translation_error_rmse_m"] == pytest.approx(0.01)


def test_odometry_section_treats_the_worlds_of_a_pooled_sequence_as_cuts(tmp_path):
    """Pooled unseen worlds: each world starts with the identity egomotion at a pose of its own.  That is no
    odometry error (there was none: no section); an estimate is integrated per world from its first pose."""
    from trackcmp import se2
    from trackcmp.evaluation.odometry import odometry_section, scene_starts

    frames = 20
    grids = np.zeros((frames, 2, 5, 5), np.uint8)
    poses = np.array([(0.5 * t, 0.0, 0.0) if t < 10 else (100.0 + 0.5 * (t - 10), 30.0, 1.0) for t in range(frames)])
    true_ego = se2.egomotion_from_poses(poses)
    true_ego[10] = 0.0  # the second world's first frame: a cut
    worlds = {"worlds": [{"frames": [0, 10]}, {"frames": [10, 20]}]}

    def write(name, ego):
        with SequenceWriter(tmp_path / name, G5, frame_rate_hz=10.0, provenance={**worlds, "egomotion": "est"}) as w:
            for t in range(frames):
                w.append(grids[t], t / 10.0, pose=poses[t], egomotion=ego[t])
        return Sequence(tmp_path / name)

    seq = write("pooled.tcseq", true_ego)
    assert scene_starts(seq).tolist() == [0, 10]
    assert odometry_section(seq) is None  # before: a 100 m "jump" read as 30 % drift
    est = true_ego.copy()
    est[1:, 0] += 0.01  # 1 cm short a step: 9 steps a world
    est[10] = 0.0
    e = odometry_section(write("est.tcseq", est))["errors"]
    assert e["final_position_error_m"] == pytest.approx(0.09, abs=1e-9)  # the second world, from its own first pose
    assert e["distance_travelled_m"] == pytest.approx(9.0)  # 18 steps of 0.5 m; the cut is no travel
    assert e["drift_percent_of_distance"] == pytest.approx(100 * (0.09 + 0.09) / 9.0)


def test_evaluate_to_file_attaches_odometry(tmp_path):
    pytest.importorskip("baselines")
    from trackcmp import se2
    from trackcmp.evaluation.session import evaluate_to_file

    frames = 24
    grids = np.zeros((frames, 2, 5, 5), np.uint8)
    grids[:, 0] = 1
    poses = np.array([(0.2 * t, 0.0, 0.0) for t in range(frames)])
    ego = se2.egomotion_from_poses(poses)
    ego[1:, 2] += 0.001
    with SequenceWriter(tmp_path / "o.tcseq", G5, frame_rate_hz=10.0) as w:
        for t in range(frames):
            w.append(grids[t], t / 10.0, pose=poses[t], egomotion=ego[t])
    path, res = evaluate_to_file(tmp_path / "o.tcseq", ["persistence"], tmp_path / "r.json", EvaluationConfig(bootstrap=0), progress=False)
    doc = load_results(path)
    assert doc["odometry"]["errors"]["per_frame_rotation_error_rmse_deg"] == pytest.approx(np.degrees(0.001))
    assert doc["protocol"]["moving_sensor"] and doc["protocol"]["shown"] == 5


def test_paired_differences_are_signed_and_bracket(tmp_path):
    from trackcmp.metrics import f1_from_counts

    seq = random_seq(tmp_path / "s.tcseq", frames=200, seed=5)
    r, ex = evaluate(seq, {"last": PersistenceTracker(), "zero": ConstantTracker(0.0), "half": ConstantTracker(0.5)},
                     EvaluationConfig(shown=2, hidden=2, bootstrap=300), progress=False)
    p = r["paired_f1"]["visible"]
    assert set(p) == {"last|zero", "last|half", "zero|half"}
    # The paired mean is over the windows where both trackers' F1 is defined.
    a, b = f1_from_counts(ex["counts_0_visible"]), f1_from_counts(ex["counts_2_visible"])
    d = p["last|half"]
    assert d["mean"] == pytest.approx(list(np.nanmean(a - b, axis=0)))
    assert d["ci_low"][3] <= d["mean"][3] <= d["ci_high"][3]
    assert d["ci_low"][1] > 0  # on the last shown frame the observation itself beats a constant 0.5
    # A tracker that never predicts occupancy has F1 0 wherever the target has positives.
    assert p["last|zero"]["mean"][1] == pytest.approx(float(np.nanmean(a[:, 1])))


def test_trackers_can_be_told_another_egomotion_while_scores_keep_the_sequences(tmp_path):
    from trackcmp import se2

    frames = 20
    rng = np.random.default_rng(4)
    vis = (rng.random((frames, 5, 5)) < 0.9).astype(np.uint8)
    grids = np.stack([vis, vis & (rng.random((frames, 5, 5)) < 0.4)], axis=1)
    poses = np.array([(0.2 * t, 0.0, 0.01 * t) for t in range(frames)])
    seq = write_seq(tmp_path / "m.tcseq", grids, poses=poses, rate=10.0)
    told = np.asarray(seq.egomotion) + np.array([0.05, -0.02, 0.003])
    cfg = EvaluationConfig(bootstrap=0)
    a, b = RecordingTracker("a"), RecordingTracker("b")
    res_own, _ = evaluate(seq, {"a": a, "last": PersistenceTracker()}, cfg, progress=False)
    res_told, _ = evaluate(seq, {"b": b, "last": PersistenceTracker()}, cfg, progress=False, tracker_egomotion=told)
    plan = plan_windows(seq, cfg)
    steps_b = [e for e in b.log if e[0] == "step"]
    steps_a = [e for e in a.log if e[0] == "step"]
    L = plan.length
    for w, s in enumerate(plan.starts):
        for i in range(1, L):  # step 0 of a window always gets the identity
            np.testing.assert_allclose(steps_b[w * L + i][2], told[s + i])
            np.testing.assert_allclose(steps_a[w * L + i][2], np.asarray(seq.egomotion)[s + i])
        np.testing.assert_allclose(steps_b[w * L][2], se2.IDENTITY)
    # Persistence ignores motion here, so its scores must not move: the masks are the sequence's.
    assert res_told["trackers"]["last"]["metrics"]["visible"]["f1_mean"] == res_own["trackers"]["last"]["metrics"]["visible"]["f1_mean"]
    with pytest.raises(ValueError, match=r"shape \(20, 3\)"):
        evaluate(seq, {"b": b}, cfg, progress=False, tracker_egomotion=told[:-1])


def test_egomotion_files_are_read_and_checked(tmp_path):
    from trackcmp import se2
    from trackcmp.evaluation.odometry import load_egomotion

    ego = np.array([[0.0, 0.0, 0.0], [-0.5, 0.1, 0.02], [-0.4, 0.0, -0.01]])
    p5 = tmp_path / "egomotion.txt"
    p5.write_text("# time_s dx_m dy_m dyaw_rad valid\n" + "".join(f"{0.1 * t} {e[0]} {e[1]} {e[2]} 1\n" for t, e in enumerate(ego)))
    np.testing.assert_allclose(load_egomotion(p5, 3), ego)
    # A KITTI pose file of the same motion gives the same egomotion.
    poses = np.zeros((3, 3))
    for t in range(1, 3):
        poses[t] = se2.compose(poses[t - 1], se2.inverse(ego[t]))
    lines = []
    for x, y, yaw in poses:
        c, s = np.cos(yaw), np.sin(yaw)
        lines.append(" ".join(map(str, [c, -s, 0, x, s, c, 0, y, 0, 0, 1, 0])))
    pk = tmp_path / "poses.kitti"
    pk.write_text("\n".join(lines) + "\n")
    np.testing.assert_allclose(load_egomotion(pk, 3), ego, atol=1e-12)
    with pytest.raises(ValueError, match="holds 3 frames of egomotion; the sequence has 4"):
        load_egomotion(p5, 4)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 4\n")
    with pytest.raises(ValueError, match="4 numbers a line"):
        load_egomotion(bad, 1)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_egomotion(tmp_path / "nope.txt", 1)


def test_example_predictions_are_stored_quantised_but_threshold_exactly(tmp_path):
    from trackcmp.evaluation import load_examples

    rng = np.random.default_rng(0)
    pred = rng.random((2, 4, 5, 5)).astype(np.float32)
    pred[0, 0, 0, :4] = [0.5, np.nextafter(np.float32(0.5), np.float32(0)), 0.498, 0.502]
    doc = {"schema": "trackcmp-results", "schema_version": 1, "trackers": {"a": {}}}
    from trackcmp.evaluation.results import SCHEMA_NAME, SCHEMA_VERSION

    doc.update(schema=SCHEMA_NAME, schema_version=SCHEMA_VERSION)
    path = save_results(tmp_path / "r.json", doc, {"pred_0": pred, "grids": np.zeros((2, 4, 2, 5, 5), np.uint8)})
    with np.load(tmp_path / "r.examples.npz") as z:
        assert z["pred_0"].dtype == np.uint8
    back = load_examples(load_results(path))["pred_0"]
    assert back.dtype == np.float32 and np.abs(back - pred).max() <= 0.5 / 255 + 1e-7
    np.testing.assert_array_equal(back >= 0.5, pred >= 0.5)


def test_verdict_names_the_leader_and_whether_its_lead_over_each_family_holds():
    from trackcmp.evaluation.results import verdict

    def tracker(family, f1):
        return {"family": family, "metrics": {"dynamic": {"horizon": [0, 1, 2], "f1_mean": f1}}}

    results = {
        "config": {"confidence": 0.95},
        "trackers": {"net": tracker("learned", [1.0, 0.70, 0.60]), "kalman": tracker("classical", [1.0, 0.75, 0.50]),
                     "persistence": tracker("reference", [1.0, 0.74, None])},
        "paired_f1": {"dynamic": {
            "net|kalman": {"mean": [0.0, -0.05, 0.10], "ci_low": [0.0, -0.08, 0.04], "ci_high": [0.0, -0.02, 0.16]},
            "net|persistence": {"mean": [0.0, -0.04, None], "ci_low": [0.0, -0.09, None], "ci_high": [0.0, 0.01, None]},
            "kalman|persistence": {"mean": [0.0, 0.01, None], "ci_low": [0.0, -0.02, None], "ci_high": [0.0, 0.03, None]},
        }},
    }
    lines = verdict(results)
    assert lines[0] == "verdict at +1, dynamic cells: kalman (classical) is first at 0.750"
    # kalman is the first name of the pair "net|kalman": the difference and its interval are turned round
    assert lines[1] == "  vs the best learned, net at 0.700: paired difference +0.050, 95% interval +0.020..+0.080: the lead holds"
    assert lines[2].startswith("  vs the best reference, persistence at 0.740: paired difference +0.010") and lines[2].endswith("within the noise")
    assert lines[3] == "verdict at +2, dynamic cells: net (learned) is first at 0.600"  # persistence has no score at +2
    assert lines[4].endswith("+0.040..+0.160: the lead holds") and len(lines) == 5
    one = {**results, "trackers": {"net": results["trackers"]["net"]}}
    assert verdict(one) == []
