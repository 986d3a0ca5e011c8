"""MOT metrics by hand, and the baseline run over a tiny hand-made sequence (splits, protocol, CLI, tuning)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from baselines.config import TrackerConfig
from baselines.mot import mot_summary, observed_objects
from baselines.run import evaluate_sequence, mot_of_run, occupancy_f1, run_tracker, split_range
from baselines.tracker import KalmanOccupancyTracker
from baselines.tune import tune
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_CLASSES, OBJECT_DTYPE, Sequence, SequenceWriter

G = GridGeometry.centred(10.0, 0.2)  # 51 x 51


def test_mot_summary_by_hand():
    # One object for 4 frames; the hypothesis changes id halfway: 1 switch, 0.1 m off throughout.
    frames = [([1], [[0.0, 0.0]], [10 if t < 2 else 11], [[0.1, 0.0]]) for t in range(4)]
    m = mot_summary(frames, max_distance_m=1.0)
    assert m["num_switches"] == 1 and m["num_misses"] == 0 and m["num_false_positives"] == 0
    assert m["mota"] == pytest.approx(1 - 1 / 4)
    assert m["motp"] == pytest.approx(0.1)
    assert m["idf1"] == pytest.approx(2 * 2 / (4 + 4))  # best id mapping covers 2 of 4 frames
    # Too far to match: a miss and a false positive per frame.
    m = mot_summary([([1], [[0.0, 0.0]], [5], [[3.0, 0.0]])], max_distance_m=2.0)
    assert (m["num_misses"], m["num_false_positives"], m["mota"]) == (1, 1, -1.0)
    with pytest.raises(ValueError, match="no frames"):
        mot_summary([], 1.0)


def test_observed_objects_needs_an_occupied_cell_inside_the_footprint():
    objs = np.zeros(3, OBJECT_DTYPE)
    objs["x"], objs["y"], objs["length"], objs["width"] = [1.0, -2.0, 30.0], [0.0, 0.0, 30.0], 1.0, 0.6
    objs["cls"] = [0, 3, 0]  # car, pedestrian, car far off the grid
    f = np.zeros((2,) + G.shape, np.uint8)
    f[:, 25, 30] = 1  # (x=1, y=0): inside the first object's footprint only
    seen = observed_objects(objs, np.zeros(3), G, f, OBJECT_CLASSES)
    assert seen.tolist() == [True, False, False]
    assert observed_objects(objs, np.zeros(3), G, None, OBJECT_CLASSES).tolist() == [True, True, False]
    objs["cls"][0] = OBJECT_CLASSES.index("static")
    assert observed_objects(objs, np.zeros(3), G, f, OBJECT_CLASSES)[0]
    assert not observed_objects(objs, np.zeros(3), G, f, OBJECT_CLASSES, skip=("static",))[0]


def make_sequence(path, frames=60, moving=False):
    """A pedestrian (3x3 cells) walking a circle of 3 m radius at 1.5 m/s, and a wall; every cell visible."""
    rate = 8.0
    with SequenceWriter(path, G, frame_rate_hz=rate, has_truth=True, has_objects=True) as w:
        for t in range(frames):
            a = 0.5 * t / rate  # 0.5 rad/s: 1.5 m/s on the circle, 0.75 m/s^2 towards its centre
            x, y = 3.0 * np.cos(a), 3.0 * np.sin(a)
            pose = np.array([0.05 * t, 0.0, 0.0]) if moving else np.zeros(3)
            g = np.zeros((2,) + G.shape, np.uint8)
            g[0] = 1
            g[1, 48, 5:45] = 1  # a wall 4.6 m to the left (moves with the sensor here: simple, not physical)
            r, c, inside = G.cell_of(x - pose[0], y)
            assert inside
            g[1, r - 1 : r + 2, c - 1 : c + 2] = 1
            o = np.zeros(1, OBJECT_DTYPE)
            o["id"], o["cls"], o["x"], o["y"] = 7, 3, x, y
            o["vx"], o["vy"], o["length"], o["width"] = -1.5 * np.sin(a), 1.5 * np.cos(a), 0.6, 0.6
            w.append(g, t / rate, pose=pose, truth=g[1].copy(), objects=o)
    return Sequence(path)


def test_run_protocol_mot_and_f1_on_a_tiny_sequence(tmp_path):
    seq = make_sequence(tmp_path / "s.tcseq")
    assert split_range(60, "train") == (0, 30) and split_range(60, "test") == (30, 60)
    cfg = TrackerConfig(frame_period_s=0.125)
    run = run_tracker(seq, KalmanOccupancyTracker(cfg), 0, 60)
    m = mot_of_run(seq, run)
    assert m["num_unique_objects"] == 1 and m["num_switches"] == 0
    assert m["mota"] > 0.8 and m["idf1"] > 0.8
    f1 = occupancy_f1(seq, {"kalman": KalmanOccupancyTracker(cfg)}, "all")["kalman"]
    assert len(f1["f1_vs_truth"]) == len(f1["f1_vs_observed"]) == 10
    assert f1["f1_vs_truth"][0] > 0.9 and all(0 <= v <= 1 for v in f1["f1_vs_truth"])
    report = evaluate_sequence(seq, split="test")
    assert set(report["occupancy"]) == {"kalman", "persistence", "static"}
    assert report["frames"] == [30, 60] and "mot" in report
    # the static reference keeps only what stays put (the wall); the Kalman tracker also carries the walker on
    occ = report["occupancy"]
    assert occ["static"]["f1_vs_observed"][0] < occ["kalman"]["f1_vs_observed"][0]
    json.dumps(report)  # the report is plain JSON


def test_occupancy_f1_is_the_shared_evaluators_score(tmp_path):
    """The baseline's F1 per blanked frame is the evaluator's pooled F1 on the same split: one protocol for all trackers."""
    from trackcmp.evaluation import EvaluationConfig, evaluate

    seq = make_sequence(tmp_path / "s.tcseq", frames=80)
    cfg = TrackerConfig(frame_period_s=0.125)
    ours = occupancy_f1(seq, {"kalman": KalmanOccupancyTracker(cfg)}, "test", train_fraction=0.5)["kalman"]
    res, _ = evaluate(seq, {"kalman": KalmanOccupancyTracker(cfg)},
                      EvaluationConfig(shown=10, hidden=10, split="test", test_fraction=0.5, bootstrap=0, examples=0), progress=False)
    visible = res["trackers"]["kalman"]["metrics"]["visible"]
    assert res["protocol"]["split_frames"] == [40, 80]
    assert ours["f1_vs_observed"] == [f for h, f in zip(visible["horizon"], visible["pooled_f1"]) if h >= 1]


def test_moving_sensor_sequence_needs_and_uses_egomotion(tmp_path):
    seq = make_sequence(tmp_path / "m.tcseq", frames=40, moving=True)
    report = evaluate_sequence(seq, split="all")
    assert report["config"]["require_egomotion"] is True
    assert report["mot"]["num_switches"] == 0


def test_tuning_uses_only_the_training_split(tmp_path, monkeypatch):
    seq = make_sequence(tmp_path / "s.tcseq", frames=80)
    seen = []
    import baselines.tune as tune_mod

    real_f1, real_evaluate = tune_mod.occupancy_f1, tune_mod.evaluate

    def spy_f1(seq_, trackers, split, train_fraction, *args):
        seen.append(split_range(seq_.frames, split, train_fraction))
        return real_f1(seq_, trackers, split, train_fraction, *args)

    def spy_evaluate(*args, **kwargs):
        results, examples = real_evaluate(*args, **kwargs)
        seen.append(tuple(results["protocol"]["split_frames"]))
        return results, examples

    monkeypatch.setattr(tune_mod, "occupancy_f1", spy_f1)
    monkeypatch.setattr(tune_mod, "evaluate", spy_evaluate)
    for objective in ("headline", "observed"):
        seen.clear()
        best, trials = tune(seq, trials=4, seed=1, objective=objective)
        assert len(seen) == len(trials) and all(stop <= 40 for _, stop in seen)  # frames 0..39 only
        assert isinstance(best, TrackerConfig) and trials[0]["objective"] >= trials[-1]["objective"]
    with pytest.raises(ValueError, match="shorter than one shown"):
        tune(make_sequence(tmp_path / "short.tcseq", frames=30), trials=1)


def test_tuning_maximises_the_headline_on_what_moves_and_says_what_it_scored(tmp_path):
    from baselines.tune import evaluator_objective

    seq = make_sequence(tmp_path / "s.tcseq", frames=80)  # a walker at 1.5 m/s: the truth knows its velocity
    _, trials = tune(seq, trials=2, seed=1)
    assert {t["target"] for t in trials} == {"moving"}  # the evaluator's headline where velocities are known
    _, trials = tune(seq, trials=1, seed=1, objective="visible")
    assert trials[0]["target"] == "visible"
    value, parts = evaluator_objective(seq, "kalman", KalmanOccupancyTracker(TrackerConfig(frame_period_s=0.125)), "train",
                                       0.5, 10, 10, "moving")
    assert value == pytest.approx(parts["mean_blanked_f1"]) and 0 < value <= 1 and parts["f1_+1"] >= parts["f1_+10"]
    with pytest.raises(ValueError, match="objective must be one of"):
        tune(seq, trials=1, objective="mota")
    with pytest.raises(ValueError, match="never on 'test'"):
        tune(seq, trials=1, split="test")
    _, half = tune(seq, trials=1)
    _, whole = tune(seq, trials=1, split="all")  # validation worlds are tuned on whole: other frames, another score
    assert whole[0]["target"] == half[0]["target"] == "moving" and whole[0]["objective"] != half[0]["objective"]
    # A recording whose truth holds no objects: no moving-object score to tune by, and the error says what to do.
    plain = tmp_path / "plain.tcseq"
    with SequenceWriter(plain, G, frame_rate_hz=8.0) as w:
        for t in range(40):
            g = np.zeros((2,) + G.shape, np.uint8)
            g[0], g[1, 20:23, 10 + t // 4 : 13 + t // 4] = 1, 1
            w.append(g, t / 8.0, pose=np.zeros(3))
    with pytest.raises(ValueError, match="no moving objects score.*tune by another objective"):
        tune(Sequence(plain), trials=1, objective="moving")
    _, trials = tune(Sequence(plain), trials=1)  # the headline falls back to what the recording offers
    assert trials[0]["target"] in ("dynamic", "visible")


def test_track_cli_on_a_sequence(tmp_path):
    from trackcmp.cli import app

    seq = make_sequence(tmp_path / "s.tcseq")
    out = tmp_path / "tracks.json"
    r = CliRunner().invoke(app, ["track", str(seq.path), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "MOTA" in r.output and "IDF1" in r.output
    data = json.loads(out.read_text())
    assert len(data["frames"]) == 60 and any(f["tracks"] for f in data["frames"])
    cfg = tmp_path / "c.json"
    cfg.write_text('{"min_hits": 0}')
    r = CliRunner().invoke(app, ["track", str(seq.path), "--config", str(cfg)])
    assert r.exit_code == 2 and "min_hits" in r.output
    r = CliRunner().invoke(app, ["track", str(tmp_path / "nope.tcseq")])
    assert r.exit_code == 2 and "no such sequence" in r.output
    best = tmp_path / "best.json"  # a new file: an existing one is replaced only with --overwrite (issue 14)
    r = CliRunner().invoke(app, ["track", str(seq.path), "--tune", "--trials", "2", "--save-config", str(best)])
    assert r.exit_code == 0, r.output
    assert "test split" in r.output and TrackerConfig.from_json(best).frame_period_s == pytest.approx(0.125)
    assert "mean F1 on moving objects over the blanked frames" in r.output
    r = CliRunner().invoke(app, ["track", str(seq.path), "--tune", "--trials", "1", "--objective", "nosuch"])
    assert r.exit_code == 2 and "objective must be one of" in r.output
