"""Training data sources (sequences by weight, folders, streamed worlds), prefetching and run control."""

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from deeptracking.checkpoint import load_checkpoint
from deeptracking.data import (
    SUB_BITS, Prefetcher, TrainingData, WorldStream, WorldStreamConfig, open_training_data, split_key,
)
from deeptracking.models import build_model
from deeptracking.runcontrol import convergence, load_init, parse_duration
from trackcmp.simulate.discs import disc_ranges, write_discs_sequence
from deeptracking.config import TrainConfig
from deeptracking.train import train
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import Sequence
from trackcmp.simulate.world_spec import WorldRanges
from trackcmp.simulate.worlds import SEED_RANGES, split_of_seed

pytestmark = pytest.mark.usefixtures("one_torch_thread")

GEOM = GridGeometry.centred(4.0, 0.4)  # 11 x 11 cells


def tiny(**kw):
    base = dict(arch="gru3dilconv_16", seq_len=12, shown=4, hidden=2, batch=2, steps=6, lr=3e-3,
                val_every=100, checkpoint_every=3, val_windows=2, progress=False)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def seqs(tmp_path_factory):
    d = tmp_path_factory.mktemp("seqs")
    a = write_discs_sequence(d / "a.tcseq", GEOM, frames=90, discs=2, radius_m=0.5, speed_mps=1.2, seed=1)
    b = write_discs_sequence(d / "b.tcseq", GEOM, frames=60, discs=1, radius_m=0.5, speed_mps=0.8, seed=2)
    return a, b


# ------------------------------------------------------------------ sources


def test_sequences_are_sampled_by_weight_and_never_from_validation(seqs):
    data = open_training_data([(seqs[0], 3.0), (seqs[1], 1.0)], seed=5)
    data.prepare(12, 0.2)
    picks = []
    for step in range(400):
        for key in data.starts_for_step(step, 4, 12):
            item, frame = split_key(key)
            src = item >> SUB_BITS
            lo, hi = data.sources[src].split.train
            assert lo <= frame and frame + 12 <= hi  # inside the training part only
            picks.append(src)
    share = np.mean(np.asarray(picks) == 0)
    assert 0.72 < share < 0.78  # 3 : 1
    assert data.starts_for_step(17, 4, 12) == data.starts_for_step(17, 4, 12)  # a pure function of the step
    assert data.starts_for_step(17, 4, 12) != data.starts_for_step(18, 4, 12)
    for key in data.val_starts(12, 4):
        item, frame = split_key(key)
        lo, hi = data.sources[item >> SUB_BITS].split.val
        assert lo <= frame and frame + 12 <= hi
    w = data.train_view.window(data.starts_for_step(0, 4, 12)[0], 12)
    assert w.grids.shape == (12, 2, 11, 11)


def test_folder_of_sequences_and_bad_mixtures(seqs, tmp_path):
    data = open_training_data(seqs[0].parent, seed=0)
    assert [s.path.name for s in data.sources] == ["a.tcseq", "b.tcseq"]
    other = write_discs_sequence(tmp_path / "c.tcseq", GridGeometry.centred(6.0, 0.4), frames=40, seed=3)
    with pytest.raises(ValueError, match="different grids"):
        open_training_data([seqs[0], other], seed=0)
    moving = write_discs_sequence(tmp_path / "m.tcseq", GEOM, frames=40, sensor_speed_mps=3.0, seed=3)
    with pytest.raises(ValueError, match="moving and a static"):
        open_training_data([seqs[0], moving], seed=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no trackcmp sequences"):
        open_training_data(tmp_path / "empty", seed=0)
    with pytest.raises(ValueError, match="positive"):
        open_training_data([(seqs[0], 0.0)], seed=0)
    with pytest.raises(FileNotFoundError):
        open_training_data(tmp_path / "nope", seed=0)


def test_world_stream_pool_seeds_and_validation_worlds():
    ws = WorldStream(WorldStreamConfig(world_frames=30, pool=2, uses_per_world=3, val_worlds=2), run_seed=4)
    data = TrainingData([ws], seed=4)
    data.prepare(12, 0.2)
    assert data.geometry == GridGeometry.static_default() and not data.moving
    worlds_by_step = []
    for step in range(6):
        keys = data.starts_for_step(step, 2, 12)
        subs = [split_key(k)[0] & ((1 << SUB_BITS) - 1) for k in keys]
        worlds_by_step.append(subs)
        assert len(set(subs)) == 2  # each batch mixes the pool's two worlds
        assert all(s % 2 == 0 for s in subs)  # training items only
        assert all(split_of_seed(ws.world_seed_of(s)) == "train" for s in subs)
    # a pool of 2 used 3 times each: worlds 0, 1 for three steps, then 2, 3
    assert worlds_by_step[0] == worlds_by_step[2] and set(worlds_by_step[3]) == {4, 6}
    val = data.val_starts(12, 16)
    assert len(val) == 2
    for key in val:
        sub = split_key(key)[0] & ((1 << SUB_BITS) - 1)
        assert sub % 2 == 1 and split_of_seed(ws.world_seed_of(sub)) == "val"
    w = data.val_view.window(val[0], 12)
    assert w.grids.shape == (12, 2, 101, 101) and w.grids[:, 0].sum() > 0
    again = WorldStream(WorldStreamConfig(world_frames=30, pool=2, uses_per_world=3, val_worlds=2), run_seed=4)
    assert np.array_equal(again.window(1, 0, 12).grids, w.grids)  # regenerated identically
    assert ws.generated == 1 and ws.seed == 4
    with pytest.raises(ValueError, match="world_frames"):
        WorldStreamConfig(world_frames=8).validate(12)
    assert SEED_RANGES["val"][0] <= ws.world_seed_of(1) < SEED_RANGES["val"][1]


def test_prefetcher_keeps_order_and_passes_errors_on():
    made = []

    def make(k):
        made.append(k)
        if k == 5:
            raise KeyError("broken window")
        return k * 10

    p = Prefetcher(make, 2, 8, depth=2)
    assert [p.get() for _ in range(3)] == [20, 30, 40]
    with pytest.raises(KeyError, match="broken window"):
        p.get()
    p.close()
    q = Prefetcher(lambda k: time.sleep(0.01) or k, 0, 1000, depth=3)
    assert q.get() == 0
    q.close()  # stops the thread early
    assert not q._thread.is_alive()


def test_training_on_streamed_worlds_replays_on_resume(tmp_path):
    quick = WorldRanges(warmup_s=(4.0, 6.0))
    worlds = WorldStreamConfig(world_frames=14, pool=2, uses_per_world=1, val_worlds=1, ranges=quick)
    cfg = tiny(steps=2, checkpoint_every=1, val_every=2, seq_len=12, shown=4, hidden=2)
    full = train(worlds, tmp_path / "full", cfg)
    part = train(worlds, tmp_path / "part", cfg, stop_after=1)
    resumed = train(worlds, tmp_path / "part", cfg, resume=True)
    assert full.step == resumed.step == 2 and part.step == 1
    a, b = load_checkpoint(tmp_path / "full" / "last.pt"), load_checkpoint(tmp_path / "part" / "last.pt")
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert a["data"]["sources"][0]["kind"] == "worlds" and a["frames_seen"] == 2 * 2 * 12
    assert full.data_stats["worlds"]["worlds_generated"] == 5  # 1 validation + 2 per step
    assert "val_f1_last" in full.history[-1]
    with pytest.raises(ValueError, match="another sequence or data source"):
        train(WorldStreamConfig(world_frames=14, pool=2, uses_per_world=2, val_worlds=1, ranges=quick), tmp_path / "part", cfg,
              resume=True)


def test_a_world_run_saved_before_world_kinds_existed_still_resumes(tmp_path):
    """Checkpoints of world streams from before ``kind`` was added (always static) resume; another stream does not."""
    from deeptracking.checkpoint import save_checkpoint

    quick = WorldRanges(warmup_s=(4.0, 6.0))
    worlds = WorldStreamConfig(world_frames=14, pool=2, uses_per_world=1, val_worlds=1, ranges=quick)
    cfg = tiny(steps=2, checkpoint_every=1, val_every=2, seq_len=12, shown=4, hidden=2)
    train(worlds, tmp_path / "old", cfg, stop_after=1)
    ck = load_checkpoint(tmp_path / "old" / "last.pt")
    del ck["data"]["sources"][0]["config"]["kind"]
    ck["data"]["fingerprint"] = "made by an older trackcmp"
    save_checkpoint(tmp_path / "old" / "last.pt", {k: v for k, v in ck.items() if k not in ("format", "version", "path")})
    assert train(worlds, tmp_path / "old", cfg, resume=True).step == 2
    ck = load_checkpoint(tmp_path / "old" / "last.pt")
    ck["data"]["sources"][0]["config"]["kind"] = "driving"
    ck["data"]["fingerprint"] = "made by an older trackcmp"
    save_checkpoint(tmp_path / "old" / "last.pt", {k: v for k, v in ck.items() if k not in ("format", "version", "path")})
    with pytest.raises(ValueError, match="another sequence or data source"):
        train(worlds, tmp_path / "old", tiny(steps=3, checkpoint_every=1, val_every=2, seq_len=12, shown=4, hidden=2), resume=True)


# ------------------------------------------------------------------ run control


def test_parse_duration():
    assert parse_duration("90m") == 5400 and parse_duration("1h30m") == 5400 and parse_duration("2.5h") == 9000
    assert parse_duration("45s") == 45 and parse_duration("3600") == 3600 and parse_duration(12) == 12
    for bad in ("soon", "10x", "-5", "0", "1h 2q"):
        with pytest.raises(ValueError, match="duration"):
            parse_duration(bad)


def test_convergence_rule():
    flat = [{"step": s, "val_f1_last": 0.70 + 0.001 * (s >= 500)} for s in range(100, 1100, 100)]
    rising = [{"step": s, "val_f1_last": 0.5 + s / 10000} for s in range(100, 1100, 100)]
    v = convergence(flat)
    assert v["converged"] and v["gain"] == pytest.approx(0.0) and v["since_step"] == 800
    r = convergence(rising)
    assert not r["converged"] and r["gain"] == pytest.approx(0.02) and "not converged" in r["reason"]
    few = convergence(flat[:3])
    assert not few["converged"] and few["gain"] is None and "too few" in few["reason"]
    assert not convergence([{"step": 3, "train_loss": 1.0}])["converged"]
    zero = convergence([{"step": s, "val_f1_last": 0.0} for s in range(50, 550, 50)])
    assert not zero["converged"] and "nothing predicted yet" in zero["reason"]
    # only the last 20 % counts: an early rise does not matter
    late_flat = [{"step": s, "val_f1_last": min(0.8, s / 500)} for s in range(100, 2100, 100)]
    assert convergence(late_flat)["converged"]


def test_time_budget_stops_at_a_checkpoint_and_resume_equals_uninterrupted(seqs, tmp_path):
    cfg = tiny(steps=6, checkpoint_every=100)
    full = train(seqs[0], tmp_path / "full", cfg)
    short = train(seqs[0], tmp_path / "part", tiny(steps=6, checkpoint_every=100, time_budget_s=1e-6))
    assert short.stopped == "time budget" and short.step == 1
    assert load_checkpoint(tmp_path / "part" / "last.pt")["step"] == 1  # saved although not a checkpoint step
    verdict = json.loads((tmp_path / "part" / "convergence.json").read_text())
    assert verdict["stopped"] == "time budget" and verdict["frames_seen"] == 1 * 2 * 12
    # the run's steps, not the last validated one: stopped at step 1 before any validation
    assert verdict["steps"] == 1 and verdict["validated_to"] == 0
    resumed = train(seqs[0], tmp_path / "part", cfg, resume=True)
    assert resumed.step == 6 and resumed.stopped == "steps"
    a, b = load_checkpoint(tmp_path / "full" / "last.pt"), load_checkpoint(tmp_path / "part" / "last.pt")
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    with pytest.raises(ValueError, match="time_budget_s"):
        tiny(time_budget_s=0).validate()


def test_best_checkpoint_breaks_a_tie_in_f1_by_the_lower_loss_and_keeps_it_on_resume(seqs, tmp_path, monkeypatch):
    """Early in a run nothing is predicted above 0.5 (F1 0 at every validation): best.pt is then the
    lowest-loss validation, not the first; a higher F1 still wins whatever its loss."""
    import deeptracking.train as tr

    scripted = iter([(0.0, 0.30), (0.0, 0.20), (0.0, 0.25), (0.4, 0.50), (0.4, 0.45), (0.3, 0.10)])

    def fake_evaluate(*args, **kwargs):
        f1, loss = next(scripted)
        return {"val_loss": loss, "val_f1": f1, "val_f1_last": f1}

    monkeypatch.setattr(tr, "evaluate", fake_evaluate)
    out = tmp_path / "run"
    train(seqs[0], out, tiny(steps=3, val_every=1, checkpoint_every=1))
    assert load_checkpoint(out / "best.pt")["step"] == 2  # F1 0 three times: the loss 0.20 of step 2
    train(seqs[0], out, tiny(steps=6, val_every=1, checkpoint_every=1), resume=True)
    assert load_checkpoint(out / "best.pt")["step"] == 5  # F1 0.4 wins; then the tie at the lower loss
    rows = [r for r in load_checkpoint(out / "last.pt")["history"] if "val_f1" in r]
    assert [r["val_loss"] for r in rows] == [0.30, 0.20, 0.25, 0.50, 0.45, 0.10]


def test_init_fine_tunes_only_a_matching_architecture_and_grid(seqs, tmp_path):
    train(seqs[0], tmp_path / "base", tiny(steps=2))
    base = load_checkpoint(tmp_path / "base" / "last.pt")
    model = build_model("gru3dilconv_16", GEOM.shape)
    info = load_init(model, tmp_path / "base" / "last.pt", "gru3dilconv_16", GEOM)
    assert info["step"] == 2
    for k, v in model.state_dict().items():
        assert torch.equal(v, base["model"][k])
    with pytest.raises(ValueError, match="it is a gru3dilconv_16 model and this run trains rnn16"):
        load_init(build_model("rnn16", GEOM.shape), tmp_path / "base" / "last.pt", "rnn16", GEOM)
    # a feedback model grows from its feedback-free counterpart (models.grow_state_dict), not from another
    with pytest.raises(ValueError, match="it is a gru3dilconv_16 model and this run trains gru3dilconvfb_48"):
        load_init(build_model("gru3dilconvfb_48", GEOM.shape), tmp_path / "base" / "last.pt", "gru3dilconvfb_48", GEOM)
    train(seqs[0], tmp_path / "base48", tiny(steps=1, arch="gru3dilconv_48"))
    grown = build_model("gru3dilconvfb_48", GEOM.shape)
    info = load_init(grown, tmp_path / "base48" / "last.pt", "gru3dilconvfb_48", GEOM)
    assert info["architecture"] == "gru3dilconv_48" and info["grown_into"] == "gru3dilconvfb_48"
    assert torch.equal(grown.cells[0].gates.weight[:, 2:18], torch.zeros_like(grown.cells[0].gates.weight[:, 2:18]))
    big = GridGeometry.centred(6.0, 0.4)
    with pytest.raises(ValueError, match=r"its grid is 11 x 11 at 0.4 m .* the training data's is 17 x 17"):
        load_init(build_model("gru3dilconv_16", big.shape), tmp_path / "base" / "last.pt", "gru3dilconv_16", big)
    # through train(): the fine-tuned run starts from the base weights and records where they came from
    r = train(seqs[1], tmp_path / "ft", tiny(steps=1), init=tmp_path / "base" / "last.pt")
    ck = load_checkpoint(tmp_path / "ft" / "last.pt")
    assert ck["init"]["path"].endswith("last.pt") and r.step == 1
    with pytest.raises(ValueError, match="rnn16"):
        train(seqs[1], tmp_path / "ft2", tiny(steps=1, arch="rnn16"), init=tmp_path / "base" / "last.pt")
    # the export keeps the whole run's verdict (convergence.json beside it) and the init's frames, for reports
    from deeptracking.checkpoint import export_checkpoint, training_summary

    summary = training_summary(load_checkpoint(export_checkpoint(tmp_path / "ft" / "last.pt", tmp_path / "ft.pt")))
    run = json.loads((tmp_path / "ft" / "convergence.json").read_text())
    assert summary["frames_seen"] == 1 * 2 * 12 and summary["init_frames_seen"] == 2 * 2 * 12 and summary["run_steps"] == 1
    assert summary["converged"] is False and summary["convergence"] == run["reason"] and summary["init"] == "last.pt"
    assert summary["trained_on"] == Path(seqs[1]).name
    # a fine-tune of the fine-tune counts every frame behind its start: ft's own and base's
    train(seqs[0], tmp_path / "ft3", tiny(steps=1), init=tmp_path / "ft" / "last.pt")
    assert training_summary(load_checkpoint(tmp_path / "ft3" / "last.pt"))["init_frames_seen"] == (1 + 2) * 2 * 12
    # a convergence.json of a shorter run (not the one this checkpoint belongs to) is not taken
    (tmp_path / "base" / "convergence.json").write_text(json.dumps({**run, "steps": 1, "reason": "other run"}))
    assert "run" not in load_checkpoint(export_checkpoint(tmp_path / "base" / "last.pt", tmp_path / "b.pt"))


# ------------------------------------------------------------------ the CLI on recordings


def _carmen_recording(path, frames: int, people: bool = True, seed: int = 0):
    """A CARMEN log of a static 181-beam laser at 8 Hz watching discs (people) walk past in front of a
    wall 9 m away; ``people=False``: nothing but a wall 25 m away, outside the grid."""
    rng = np.random.default_rng(seed)
    angles = np.radians(np.linspace(-90, 90, 181))
    pos = rng.uniform([0.5, -4], [6, 4], size=(4, 2))  # x forward, y left
    vel = rng.uniform(-1.2, 1.2, size=(4, 2))
    lines = []
    for f in range(frames):
        r = np.minimum(disc_ranges(np.zeros(2), angles, pos, 0.3), 9.0) if people else np.full(181, 25.0)
        lines.append("FLASER 181 %s 0 0 0 0 0 0 %.6f host %.6f\n" % (" ".join(f"{x:.3f}" for x in r), f / 8.0, f / 8.0))
        pos = pos + vel / 8.0
        out = (pos[:, 0] < 0.5) | (pos[:, 0] > 7) | (pos[:, 1] < -5) | (pos[:, 1] > 5)
        vel[out] *= -1
    path.write_text("".join(lines))
    return path


def test_cli_train_on_a_recording_and_clean_errors(tmp_path, monkeypatch):
    from trackcmp.cli import app

    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    rec = _carmen_recording(tmp_path / "static.log", 60)
    runner = CliRunner()
    r = runner.invoke(app, ["train", str(rec), "--egomotion", "none", "--arch", "gru3dilconv_16", "--out", str(tmp_path / "run"),
                            "--steps", "2", "--batch", "2", "--seq-len", "12", "--shown", "4", "--hidden", "2",
                            "--val-every", "2", "--no-progress", "--time-budget", "5m"])
    assert r.exit_code == 0, r.output
    assert "all steps done" in r.output and "training frames seen" in r.output
    assert load_checkpoint(tmp_path / "run" / "last.pt")["geometry"] == GridGeometry.static_default().to_dict()
    r = runner.invoke(app, ["train", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "give training SEQUENCEs" in r.output
    r = runner.invoke(app, ["train", str(rec), "--egomotion", "none", "--out", str(tmp_path / "y"), "--weight", "1", "--weight", "2"])
    assert r.exit_code == 2 and "--weight was given 2 times for 1" in r.output
    r = runner.invoke(app, ["train", str(rec), "--egomotion", "none", "--out", str(tmp_path / "z"), "--time-budget", "soon"])
    assert r.exit_code == 2 and "cannot read the duration" in r.output


def test_compare_train_end_to_end_on_a_tiny_recording(tmp_path, monkeypatch):
    from trackcmp.cli import app

    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    rec = _carmen_recording(tmp_path / "people.log", 100)
    runner = CliRunner()
    args = ["compare", str(rec), "--train", "--egomotion", "none", "--arch", "gru3dilconv_16", "--train-steps", "3",
            "--train-budget", "2m", "--seq-len", "12", "--batch", "2", "--shown", "4", "--hidden", "2", "--train-dynamic-weight", "3",
            "--train-f1-weight", "0.05", "--train-f1-cells", "dynamic", "--train-f1-pool", "frame", "--train-val-every", "2",
            "--train-lr", "0.0007", "--train-seed", "3", "--bootstrap", "20", "--no-gif", "--no-progress", "--trackers", "kalman", "--out", str(tmp_path / "report")]
    r = runner.invoke(app, args)  # kalman is compared anyway: naming it too runs it once, not "two trackers named kalman"
    assert r.exit_code == 0, r.output
    assert "split by time: frames 0-69 train, 70-99 test (of 100)" in r.output
    (found,) = (tmp_path / "report").glob("people*-test-70-100.json")
    results = json.loads(found.read_text())
    names = list(results["trackers"])
    assert "selftrained-gru3dilconv_16" in names and {"kalman", "persistence", "static"} <= set(names)
    st = results["self_training"]
    assert st["steps"] == 3 and "by time" in st["split"]
    # the test part is never trained on: the model's training data is the first 70 frames only
    ck = load_checkpoint(st["checkpoint"])
    assert ck["data"]["frames"] == 70 and ck["data"]["provenance"]["frames_of_source"] == [0, 70]
    assert ck["config"]["dynamic_weight"] == 3.0
    # every --train-* option reaches its TrainConfig field; the schedule is the evaluation's
    assert {k: ck["config"][k] for k in ("arch", "steps", "seq_len", "batch", "lr", "seed", "shown", "hidden")} == {
        "arch": "gru3dilconv_16", "steps": 3, "seq_len": 12, "batch": 2, "lr": 0.0007, "seed": 3, "shown": 4, "hidden": 2}
    assert ck["config"]["f1_weight"] == 0.05 and ck["config"]["f1_cells"] == "dynamic" and ck["config"]["f1_pool"] == "frame"
    # --train-val-every reaches the trainer: validations at step 2 and at the last step, none at step 1
    assert [row["step"] for row in ck["history"] if "val_f1" in row] == [2, 3]
    # the report's headings are the results' names, not the cache entry's hash-keyed sequence name
    assert results["sequence_name"] == found.stem
    report = (tmp_path / "report" / "report.md").read_text()
    assert found.stem == "people-test-70-100" and "## people-test-70-100\n" in report and "## people.log-egomotion" not in report
    assert "Training of the learned trackers" in report and "| selftrained-gru3dilconv_16 | gru3dilconv_16 | people.log |" in report
    # no shipped gru3dilconv_16 fits: it says it starts from random weights, and 2 validations in 3 steps
    # are flagged in the terminal, the results and the report's first screen
    assert "start: random weights: no shipped gru3dilconv_16 model on this 101 x 101 grid" in r.output
    assert "warning: the model was validated 2 times in 3 steps" in r.output
    assert st["start"] is None and any("validated 2 times" in w for w in st["warnings"])
    assert report.index("**Warning:** the model was validated 2 times") < report.index("![")

    # a bad --trackers spec is refused before training, not after the budget is spent
    runs = sorted((tmp_path / "cache" / "selftrain").iterdir())
    assert args[-4:-2] == ["--trackers", "kalman"]  # replaced below
    bad = [*args[:args.index("--train-steps") + 1], "4", *args[args.index("--train-steps") + 2:-4],
           "--trackers", f"deeptracking={tmp_path / 'missing.pt'}", "--out", str(tmp_path / "r1")]
    r = runner.invoke(app, bad)
    assert r.exit_code == 2 and "tracker 'deeptracking': no checkpoint at" in r.output and "missing.pt" in r.output, r.output
    assert "training" not in r.output, r.output
    assert sorted((tmp_path / "cache" / "selftrain").iterdir()) == runs and not (tmp_path / "r1").exists()

    short = _carmen_recording(tmp_path / "short.log", 30)
    r = runner.invoke(app, [*args[:1], str(short), *args[2:-1], str(tmp_path / "r2")])
    assert r.exit_code == 2
    assert "30 frames are too few to split by time: the training part (21 frames) needs at least 24" in r.output
    empty = _carmen_recording(tmp_path / "empty.log", 100, people=False)
    r = runner.invoke(app, [*args[:1], str(empty), *args[2:-1], str(tmp_path / "r3")])
    assert r.exit_code == 2 and "no visible occupancy in 100 frames (0 occupied cells observed)" in r.output


def test_driving_world_stream_has_egomotion_and_the_moving_grid():
    from trackcmp.simulate.worlds import draw_driving, world_seed

    configs = [draw_driving(world_seed("train", i), frames=5) for i in range(12)]
    assert len({c.rings for c in configs}) >= 2 and len({c.sensor_height_m for c in configs}) == 12
    assert draw_driving(world_seed("val", 2), frames=5) == draw_driving(world_seed("val", 2), frames=5)
    ws = WorldStream(WorldStreamConfig(world_frames=12, pool=1, uses_per_world=1, val_worlds=1, kind="driving"), run_seed=0)
    data = TrainingData([ws], seed=0)
    data.prepare(12, 0.2)
    assert data.moving and data.geometry == GridGeometry.moving_default()
    w = data.train_view.window(data.starts_for_step(0, 1, 12)[0], 12)
    assert w.grids.shape == (12, 2, 91, 91)
    assert np.all(np.hypot(w.egomotion[1:, 0], w.egomotion[1:, 1]) < 3.0)  # metres a frame at 10 Hz
    assert np.hypot(w.egomotion[1:, 0], w.egomotion[1:, 1]).sum() > 0.1  # the ego drives
    with pytest.raises(ValueError, match="kind must be"):
        WorldStreamConfig(kind="flying").validate(12)


def test_sigterm_stops_cleanly_at_a_checkpoint(seqs, tmp_path, monkeypatch):
    import os
    import signal

    import deeptracking.loss as dloss

    calls = {"n": 0}
    real = dloss.masked_bce

    def signalling(logits, target, weight):
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # as `kill PID` would, in the middle of step 2
        return real(logits, target, weight)

    monkeypatch.setattr(dloss, "masked_bce", signalling)
    before = signal.getsignal(signal.SIGTERM)
    r = train(seqs[0], tmp_path / "sig", tiny(steps=6, checkpoint_every=100))
    assert r.stopped == "signal" and r.step == 2
    assert load_checkpoint(tmp_path / "sig" / "last.pt")["step"] == 2
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is put back


def test_a_folder_of_real_recordings_splits_by_file(tmp_path):
    from pathlib import Path

    from trackcmp.workflows.selftrain import plan_split
    from trackcmp.workflows.sources import training_sequences

    data = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "laser-static-people"
    if not data.is_dir():
        pytest.skip("../shared/data/laser-static-people is absent (real ROS bags)")
    folder = tmp_path / "bags"  # three of the seven bags keep the test quick (one conversion each)
    folder.mkdir()
    for i in (1, 2, 3):
        (folder / f"positive_{i}.bag").symlink_to((data / f"positive_{i}.bag").resolve())
    seqs = training_sequences(folder, tmp_path / "grids", ["--egomotion", "none"], progress=False)
    assert len(seqs) == 3 and all(Sequence(s).geometry == GridGeometry.static_default() for s in seqs)
    plan = plan_split(seqs, 0.3, 80, 20, tmp_path / "splits")
    assert [p.name.split(".")[0] for p in plan.train] == ["positive_1", "positive_2"]
    assert [p.name.split(".")[0] for p in plan.test] == ["positive_3"]
    data_ = open_training_data(plan.train, seed=0)
    data_.prepare(40, 0.2)
    assert len(data_.sources) == 2 and not data_.moving


def test_worlds_generated_in_worker_processes_equal_the_threads_own():
    quick = WorldRanges(warmup_s=(2.0, 3.0))
    cfg = dict(world_frames=12, pool=2, uses_per_world=1, val_worlds=1, ranges=quick)
    local = TrainingData([WorldStream(WorldStreamConfig(**cfg), run_seed=3)], seed=3)
    pooled = TrainingData([WorldStream(WorldStreamConfig(**cfg, workers=1), run_seed=3)], seed=3)
    try:
        for data in (local, pooled):
            data.prepare(12, 0.2)
        for step in range(2):
            ka, kb = local.starts_for_step(step, 2, 12), pooled.starts_for_step(step, 2, 12)
            assert ka == kb
            for k in ka:
                assert np.array_equal(local.train_view.window(k, 12).grids, pooled.train_view.window(k, 12).grids)
        assert pooled.sources[0]._futures  # the next block's worlds were handed to the worker ahead of need
    finally:
        pooled.close()


def test_compare_train_names_results_by_the_recording_not_the_cache_entry(tmp_path):
    from trackcmp.workflows.sources import display_names

    folder = tmp_path / "bags"
    folder.mkdir()
    for name in ("positive_6.bag", "positive_7.log.gz"):
        (folder / name).write_bytes(b"x")
    cached = [tmp_path / "cache" / "positive_6.bag-egomotion-none-10e600aac53b.tcseq",
              tmp_path / "cache" / "positive_7.log.gz-egomotion-none-b700a9323008.tcseq"]
    assert display_names(folder, cached) == {cached[0]: "positive_6", cached[1]: "positive_7.log"}
    one = tmp_path / "cache" / "walk.bag-egomotion-none-0123456789.tcseq"
    assert display_names(folder / "positive_6.bag", [one]) == {one: "positive_6"}
    assert display_names(folder, cached[:1]) == {cached[0]: cached[0].name.removesuffix(".tcseq")}  # no guessing when they differ


def test_compare_train_run_names_follow_the_options_and_the_init_weights(tmp_path):
    from deeptracking.config import TrainConfig
    from trackcmp.workflows.selftrain import SplitPlan, run_name

    plan = SplitPlan([tmp_path / "a.tcseq"], [tmp_path / "b.tcseq"], "by time")
    base = run_name(plan, TrainConfig(), None)
    assert run_name(plan, TrainConfig(), None) == base  # stable
    assert run_name(plan, TrainConfig(lr=5e-4), None) != base  # a continuation at another rate is a run of its own
    assert run_name(plan, TrainConfig(lr=5e-4), tmp_path / "m.pt") != run_name(plan, TrainConfig(lr=5e-4), None)
    assert run_name(plan, TrainConfig(dynamic_weight=5.0), None) not in (base, run_name(plan, TrainConfig(lr=5e-4), None))
    assert run_name(plan, TrainConfig(dynamic_weight=1.0), None) == base  # the default keeps the names of earlier runs
    f1 = {run_name(plan, TrainConfig(f1_weight=w, f1_cells=c), None) for w, c in [(0.03, "visible"), (0.03, "dynamic"), (0.1, "dynamic")]}
    assert len(f1) == 3 and base not in f1  # each F1 term is a run of its own
    assert run_name(plan, TrainConfig(f1_weight=0.0, f1_cells="dynamic"), None) == base  # no weight, no term: the same run
    pooled = run_name(plan, TrainConfig(f1_weight=0.03, f1_cells="dynamic", f1_pool="window"), None)
    assert pooled in f1 and run_name(plan, TrainConfig(f1_weight=0.03, f1_cells="dynamic", f1_pool="frame"), None) not in f1
    # --init names a file: the same path with other weights (a shipped model replaced) is another run
    (tmp_path / "m.pt").write_bytes(b"weights one")
    first = run_name(plan, TrainConfig(), tmp_path / "m.pt")
    assert run_name(plan, TrainConfig(), tmp_path / "m.pt") == first
    (tmp_path / "m.pt").write_bytes(b"weights two")
    assert run_name(plan, TrainConfig(), tmp_path / "m.pt") != first


def test_world_ranges_reach_training_worlds_and_validation_worlds_their_own(monkeypatch):
    """--world-ranges shape the training worlds and, unless --val-world-ranges says otherwise, the
    validation worlds; a run is resumable only on the ranges it was made with (the fingerprint)."""
    import deeptracking.data as data_mod

    asked = []

    def fake_world_arrays(seed, frames, ranges=None, kind="static"):
        asked.append((split_of_seed(seed), ranges))
        return np.zeros((frames, 2, 101, 101), np.uint8), np.zeros((frames, 3))

    monkeypatch.setattr(data_mod, "world_arrays", fake_world_arrays)
    busy, quiet = WorldRanges(car_rate_hz=(0.5, 0.6)), WorldRanges(car_rate_hz=(0.0, 0.01))
    base = dict(world_frames=30, pool=2, uses_per_world=1, val_worlds=2)
    for val_ranges, val_expected in ((None, busy), (quiet, quiet)):
        asked.clear()
        ws = WorldStream(WorldStreamConfig(**base, ranges=busy, val_ranges=val_ranges), run_seed=1)
        ws.window(0, 0, 12), ws.window(2, 0, 12), ws.window(1, 0, 12)
        assert asked == [("train", busy), ("train", busy), ("val", val_expected)]
    plain = WorldStream(WorldStreamConfig(**base), run_seed=1)
    prints = {plain.fingerprint(), ws.fingerprint(), WorldStream(WorldStreamConfig(**base, ranges=busy), run_seed=1).fingerprint()}
    assert len(prints) == 3
    # no val_ranges given: the provenance has no key for it, so the runs made before it existed resume
    assert "val_ranges" not in plain.provenance() and "val_ranges" in ws.provenance()
    with pytest.raises(ValueError, match="driving worlds take none"):
        WorldStreamConfig(**base, kind="driving", ranges=busy).validate(12)


def test_cli_world_ranges_need_worlds_and_a_valid_spec(tmp_path):
    from trackcmp.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["train", "--out", str(tmp_path / "run"), "--worlds", "--world-ranges", '{"car_rate_hz": [1, 0]}'])
    assert r.exit_code != 0 and "car_rate_hz must be a range" in r.output
    r = runner.invoke(app, ["train", str(tmp_path / "x.tcseq"), "--out", str(tmp_path / "run"), "--val-world-ranges", "{}"])
    assert r.exit_code != 0 and "give --worlds too" in r.output
    assert not (tmp_path / "run" / "last.pt").exists()


def test_compare_train_starts_from_the_shipped_model_of_its_grid_and_compares_it(tmp_path):
    """Without --init, compare --train fine-tunes the shipped model of the same architecture and grid, says
    so, and compares it beside the self-trained one; --from-scratch, or no such model, starts from random
    weights, saying why."""
    from trackcmp.sequence import SequenceWriter
    from trackcmp.workflows.selftrain import choose_start, start_spec

    g = GridGeometry.static_default()
    with SequenceWriter(tmp_path / "part.tcseq", g, frame_rate_hz=10.0, provenance={"made_by": "test"}) as w:
        w.append(np.zeros((2, *g.shape), np.uint8), 0.0, pose=(0.0, 0.0, 0.0))
    start, line = choose_start(None, False, TrainConfig(arch="gru3dilconv_48"), tmp_path / "part.tcseq")
    assert start is not None and start.name == "worlds_gru3dilconv_48.pt" and start.parent.name == "checkpoints"
    assert line.startswith("start: the shipped worlds_gru3dilconv_48 (same architecture and grid")
    assert start_spec(start, "selftrained-gru3dilconv_48") == "worlds_gru3dilconv_48"  # compared by its shipped name
    assert choose_start(None, True, TrainConfig(arch="gru3dilconv_48"), tmp_path / "part.tcseq") == (None, "start: random weights (--from-scratch)")
    none, why = choose_start(None, False, TrainConfig(arch="gru3dilconv_48", stm=True), tmp_path / "part.tcseq")
    assert none is None and "no shipped gru3dilconv_48 model on this 101 x 101 grid" in why  # the STM one is on the driving grid
    mine = tmp_path / "mine.pt"
    assert choose_start(mine, False, TrainConfig(), tmp_path / "part.tcseq")[0] == mine
    assert start_spec(mine, "selftrained-gru3dilconv_48") == f"deeptracking={mine}"
    assert start_spec(tmp_path / "selftrained-gru3dilconv_48.pt", "selftrained-gru3dilconv_48") is None  # its own export


def test_the_training_bar_counts_the_time_budget_not_the_step_limit():
    import io

    from deeptracking.train import TrainingBar

    out = io.StringIO()
    bar = TrainingBar(TrainConfig(arch="gru3dilconv_16", time_budget_s=180.0, steps=100_000), 0, 100_000, file=out)
    bar.advance(14, {"train_loss": 0.5}, {"val_f1": 0.25})
    bar.close()
    text = out.getvalue()
    assert bar.bar.total == 180 and "/180 s" in text and "time budget" in text and "step=14" in text and "100000" not in text
    out = io.StringIO()
    bar = TrainingBar(TrainConfig(arch="gru3dilconv_16", steps=40), 0, 40, file=out)
    bar.advance(3, {"train_loss": 0.5}, {})
    bar.close()
    assert bar.bar.total == 40 and "3/40" in out.getvalue()
