"""Self-supervised training, checkpoints, the online filter and DDP, on tiny synthetic sequences."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

import deeptracking.loss as dloss
from deeptracking.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from deeptracking.data import split_by_time, validation_starts
from deeptracking.filter import load_tracker
from deeptracking.models import build_model
from deeptracking.recurrence import Unrolled, schedule
from deeptracking.runcontrol import LOCK_NAME, RunInUse, run_lock
from trackcmp.simulate.discs import write_discs_sequence
from deeptracking.batches import make_batch
from deeptracking.config import TrainConfig
from deeptracking.loss import masked_bce
from deeptracking.train import TrainingDiverged, train
from deeptracking.validation import evaluate
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import Sequence


pytestmark = pytest.mark.usefixtures("one_torch_thread")


GEOM = GridGeometry.centred(4.0, 0.4)  # 11 x 11 cells


@pytest.fixture(scope="module")
def static_seq(tmp_path_factory):
    p = tmp_path_factory.mktemp("seq") / "discs.tcseq"
    return write_discs_sequence(p, GEOM, frames=90, discs=2, radius_m=0.5, speed_mps=1.2, seed=1)


@pytest.fixture(scope="module")
def moving_seq(tmp_path_factory):
    p = tmp_path_factory.mktemp("seq") / "moving.tcseq"
    return write_discs_sequence(p, GEOM, frames=60, discs=2, radius_m=0.5, sensor_speed_mps=3.2, frame_rate_hz=8, seed=2)


def tiny(**kw):
    base = dict(arch="gru3dilconv_16", seq_len=12, shown=4, hidden=2, batch=2, steps=6, lr=3e-3,
                val_every=100, checkpoint_every=3, val_windows=2, progress=False)
    base.update(kw)
    return TrainConfig(**base)


def test_schedule_blanks_the_right_frames():
    assert schedule(8, 3, 2).tolist() == [True, True, True, False, False, True, True, True]


def test_masked_loss_ignores_unobserved_cells():
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 5, 5)
    target = (torch.rand(2, 3, 5, 5) > 0.5).float()
    weight = (torch.rand(2, 3, 5, 5) > 0.4).float()
    base = masked_bce(logits, target, weight)
    off = weight == 0
    l2, t2 = logits.clone(), target.clone()
    l2[off] = torch.randn(int(off.sum())) * 10
    t2[off] = 1 - t2[off]
    torch.testing.assert_close(masked_bce(l2, t2, weight), base)
    l3 = logits.clone()
    l3[~off] += 1.0
    assert not torch.allclose(masked_bce(l3, target, weight), base)


def test_batch_blanks_inputs_and_masks_invisible_and_unpredictable(static_seq, moving_seq):
    seq = Sequence(static_seq)
    cfg = tiny()
    b = make_batch(seq, [0, 10], cfg, 4, 2, "cpu")
    show = schedule(12, 4, 2)
    assert torch.all(b.inputs[:, ~show] == 0) and torch.equal(b.inputs[:, show], torch.from_numpy(np.stack([seq.grids[0:12], seq.grids[10:22]])).float()[:, show])
    vis = torch.from_numpy(np.stack([seq.grids[0:12, 0], seq.grids[10:22, 0]])).float()
    assert torch.equal(b.weight, vis)  # static sensor, loss on every frame: the visible cells
    # moving sensor at 0.4 m/frame = 1 cell/frame along +x with the STM: blanked frame k of a run
    # loses the cells outside what the last shown frame saw (shifted by the motion)
    mseq = Sequence(moving_seq)
    m = make_batch(mseq, [0], tiny(stm=True), 4, 2, "cpu")
    vis_m = torch.from_numpy(np.array(mseq.grids[0:12, 0])).float()
    assert torch.all(m.weight[0, 4] <= vis_m[4])
    src = vis_m[3]  # last shown frame of the first blanked run
    # the sensor moves +x by one cell per frame: frame 5's cell (r, c) was frame 3's cell (r, c + 2)
    shifted = torch.zeros_like(src)
    shifted[:, :-2] = src[:, 2:]
    torch.testing.assert_close(m.weight[0, 5], vis_m[5] * shifted)


def test_dynamic_cells_are_the_occupied_cells_off_the_windows_static_structure():
    from deeptracking.batches import dynamic_cells

    vis = torch.ones(1, 5, 3, 4)
    occ = torch.zeros(1, 5, 3, 4)
    occ[0, :, 0, 0] = 1  # a wall: occupied whenever seen
    occ[0, :4, 0, 1] = 1  # parked for 4 of 5 frames (80 %): static too
    occ[0, [1, 2], 1, 1] = 1  # something passing through
    vis[0, 3:, 2, 2] = 0  # seen twice only: too few frames to call it static, so its hits are dynamic
    occ[0, :2, 2, 2] = 1
    d = dynamic_cells(vis, occ)
    assert d.shape == occ.shape and d.dtype == torch.bool
    assert not d[0, :, 0, :2].any()
    assert d[0, :, 1, 1].tolist() == [False, True, True, False, False]
    assert d[0, :, 2, 2].tolist() == [True, True, False, False, False]
    assert int(d.sum()) == 4  # nothing else: free cells are never dynamic


def _wall_and_walker(path):
    """A static sensor's 11 x 11 grid: a wall (column 1, occupied whenever seen) and one cell stepping
    along row 7 a cell a frame; every cell visible."""
    from trackcmp.sequence import SequenceWriter

    with SequenceWriter(path, GEOM, frame_rate_hz=8.0, overwrite=True) as w:
        for f in range(36):
            g = np.zeros((2, 11, 11), np.uint8)
            g[0] = 1
            g[1, :, 1] = 1
            g[1, 7, 3 + f % 7] = 1
            w.append(g, f / 8.0, pose=np.zeros(3))
    return path


def test_validation_scores_the_dynamic_cells_off_the_windows_static_structure(tmp_path):
    """val_f1_dynamic is F1 over the blanked frames' visible cells that are not the window's static
    structure, recomputed here by hand from the network's own output; a moving sensor gets none."""
    seq = Sequence(_wall_and_walker(tmp_path / "ww.tcseq"))
    cfg = tiny()
    torch.manual_seed(3)
    net = Unrolled(build_model(cfg.arch, GEOM.shape), GEOM)
    with torch.no_grad():
        net.model.decoder.bias.fill_(0.3)  # p > 0.5 on some cells, so that F1 is neither 0 nor undefined
    starts = [0, 12]
    out = evaluate(net, seq, starts, cfg, 4, 2, torch.device("cpu"), static_sensor=True)
    b = make_batch(seq, starts, TrainConfig.from_dict({**cfg.to_dict(), "loss_on_shown": False}), 4, 2, "cpu")
    with torch.no_grad():
        pred = (torch.sigmoid(net(b.inputs, b.egomotion)) >= 0.5).numpy()
    grids = np.stack([seq.grids[s:s + 12] for s in starts])  # (B, T, 2, H, W)
    occ = grids[:, :, 1] > 0
    static = occ.all(1)  # every cell is seen in every frame: static = occupied in >= 80 % of 12 frames
    assert static[:, :, 1].all() and not static[:, 7, 3:].any()  # the wall is, the walker's path is not
    hidden = b.hidden_mask
    last = [t for t in np.flatnonzero(hidden) if t + 1 == len(hidden) or not hidden[t + 1]]  # frames 5 and 11

    def f1(frames):
        p, o, m = pred[:, frames], occ[:, frames], ~static[:, None]
        tp, fp, fn = (p & o & m).sum(), (p & ~o & m).sum(), (~p & o & m).sum()
        return 2 * tp / (2 * tp + fp + fn)

    assert last == [5, 11]
    assert out["val_f1_dynamic"] == pytest.approx(f1(np.flatnonzero(hidden)))
    assert out["val_f1_dynamic_last"] == pytest.approx(f1(last))
    assert out["val_f1_dynamic"] != pytest.approx(out["val_f1"])  # the wall counts in one and not the other
    # the all-cell scores do not depend on the extra one
    plain = evaluate(net, seq, starts, cfg, 4, 2, torch.device("cpu"))
    assert "val_f1_dynamic" not in plain and {k: plain[k] for k in plain} == {k: out[k] for k in plain}


def test_dynamic_weight_multiplies_the_loss_of_moving_cells_only(static_seq):
    from deeptracking.batches import dynamic_cells

    seq = Sequence(static_seq)
    plain = make_batch(seq, [0, 10], tiny(), 4, 2, "cpu")
    heavy = make_batch(seq, [0, 10], tiny(dynamic_weight=5.0), 4, 2, "cpu")
    dyn = dynamic_cells(plain.weight, plain.target)  # static sensor: the plain weight is the visibility
    assert dyn.any() and torch.equal(heavy.weight, plain.weight * torch.where(dyn, 5.0, 1.0))
    # validation is scored on the unweighted cells whatever the training weight
    torch.manual_seed(0)
    net = Unrolled(build_model("gru3dilconv_16", GEOM.shape), GEOM)
    a = evaluate(net, seq, [0, 12, 24], tiny(), 4, 2, torch.device("cpu"))
    b = evaluate(net, seq, [0, 12, 24], tiny(dynamic_weight=5.0), 4, 2, torch.device("cpu"))
    assert a == b
    with pytest.raises(ValueError, match="dynamic_weight must be a positive number"):
        tiny(dynamic_weight=0.0).validate()


def test_soft_f1_term_is_the_hand_computed_f1_of_the_blanked_frames(static_seq):
    from deeptracking.loss import soft_f1, training_loss

    # two frames, the second blanked; 2 x 2 cells, one of them unseen (weight 0)
    logits = torch.logit(torch.tensor([[[[0.9, 0.2], [0.5, 0.7]], [[0.8, 0.1], [0.6, 0.4]]]]))
    target = torch.tensor([[[[1.0, 0.0], [1.0, 0.0]], [[1.0, 1.0], [0.0, 1.0]]]])
    weight = torch.tensor([[[[1.0, 1.0], [1.0, 1.0]], [[1.0, 1.0], [1.0, 0.0]]]])
    hidden = np.array([False, True])
    # blanked frame, seen cells: p = 0.8, 0.1, 0.6 against y = 1, 1, 0: tp 0.9, sum p 1.5, sum y 2
    assert float(soft_f1(logits, target, weight, hidden)[0]) == pytest.approx(2 * 0.9 / 3.5, abs=1e-5)
    assert float(soft_f1(torch.full_like(logits, -30.0), torch.zeros_like(target), weight, hidden)[0]) == pytest.approx(1.0)
    # per frame: each blanked frame's own F1, then their mean; with two blanked frames it differs from the pooled F1
    # frame 0 seen cells: p = 0.9, 0.2, 0.5, 0.7 against y = 1, 0, 1, 0: tp 1.4, sum p 2.3, sum y 2
    both = np.array([True, True])
    assert float(soft_f1(logits, target, weight, hidden, per_frame=True)[0]) == pytest.approx(2 * 0.9 / 3.5, abs=1e-5)
    assert float(soft_f1(logits, target, weight, both, per_frame=True)[0]) == pytest.approx((2 * 1.4 / 4.3 + 2 * 0.9 / 3.5) / 2, abs=1e-5)
    assert float(soft_f1(logits, target, weight, both)[0]) == pytest.approx(2 * 2.3 / 7.8, abs=1e-5)
    # in the training loss: the BCE plus f1_weight x (1 - soft F1), and it moves the weights
    seq = Sequence(static_seq)
    b = make_batch(seq, [0, 10], tiny(), 4, 2, "cpu")
    torch.manual_seed(0)
    net = Unrolled(build_model("gru3dilconv_16", GEOM.shape), GEOM)
    plain = training_loss(net, b, tiny())
    with_f1 = training_loss(net, b, tiny(f1_weight=0.05))
    with torch.no_grad():
        logits = net(b.inputs, b.egomotion)
    expected = masked_bce(logits, b.target, b.weight).mean() + 0.05 * (1 - soft_f1(logits, b.target, b.weight, b.hidden_mask)).mean()
    assert float(with_f1) == pytest.approx(float(expected), rel=1e-5) and float(with_f1) > float(plain)
    with_f1.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters() if p.requires_grad)
    # on the dynamic cells: the window's static structure (the wall) is left out of the term
    from deeptracking.batches import static_structure

    dyn = training_loss(net, b, tiny(f1_weight=0.05, f1_cells="dynamic"))
    moving = b.weight * ~static_structure(b.visibility, b.target).unsqueeze(1)
    assert static_structure(b.visibility, b.target).any()
    expected = masked_bce(logits, b.target, b.weight).mean() + 0.05 * (1 - soft_f1(logits, b.target, moving, b.hidden_mask)).mean()
    assert float(dyn) == pytest.approx(float(expected), rel=1e-5) and float(dyn) != pytest.approx(float(with_f1), rel=1e-4)
    with pytest.raises(ValueError, match="f1_weight must be a number >= 0"):
        tiny(f1_weight=-1.0).validate()
    with pytest.raises(ValueError, match="f1_cells must be visible or dynamic"):
        tiny(f1_cells="walls").validate()
    # pooled per frame in the loss: the BCE plus f1_weight x (1 - the mean of the frames' soft F1)
    framed = training_loss(net, b, tiny(f1_weight=0.05, f1_pool="frame"))
    expected = masked_bce(logits, b.target, b.weight).mean() + 0.05 * (1 - soft_f1(logits, b.target, b.weight, b.hidden_mask, per_frame=True)).mean()
    assert float(framed) == pytest.approx(float(expected), rel=1e-5) and float(framed) != pytest.approx(float(with_f1), rel=1e-6)
    with pytest.raises(ValueError, match="f1_pool must be window or frame"):
        tiny(f1_pool="horizon").validate()


def test_dynamic_weight_is_refused_for_a_moving_sensor(moving_seq, tmp_path):
    with pytest.raises(ValueError, match="--dynamic-weight needs a static sensor"):
        train(moving_seq, tmp_path / "run", tiny(dynamic_weight=5.0))
    with pytest.raises(ValueError, match="--f1-cells dynamic needs a static sensor"):
        train(moving_seq, tmp_path / "run", tiny(f1_weight=0.01, f1_cells="dynamic"))
    assert not (tmp_path / "run" / "last.pt").exists()


def test_prior_init_starts_the_output_at_the_occupied_share_of_the_scored_cells():
    from deeptracking.batches import Batch
    from deeptracking.loss import init_output_prior

    model = build_model("gru3dilconv_16", (2, 3))
    target = torch.tensor([[[[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]]]])  # (B=1, T=1, 2, 3)
    weight = torch.tensor([[[[1.0, 2.0, 1.0], [1.0, 0.0, 0.0]]]])  # 4 scored cells (a weight of 2 is scored once), 1 occupied
    b = Batch(torch.zeros(1, 1, 2, 2, 3), target, weight, torch.zeros(1, 1, 3), np.array([False]))
    info = init_output_prior(model, b)
    assert info == {"occupied_share": 0.25, "decoder_bias": pytest.approx(np.log(1 / 3)), "cells": 4}
    assert model.decoder.bias.item() == pytest.approx(np.log(1 / 3), rel=1e-6)
    # nothing occupied: clipped to the smallest prior, not -inf
    info = init_output_prior(model, Batch(b.inputs, torch.zeros_like(target), weight, b.egomotion, b.hidden_mask))
    assert info["occupied_share"] == 0.0 and model.decoder.bias.item() == pytest.approx(np.log(1e-3 / (1 - 1e-3)), rel=1e-6)
    # nothing scored: nothing set
    assert init_output_prior(model, Batch(b.inputs, target, torch.zeros_like(weight), b.egomotion, b.hidden_mask)) is None
    assert model.decoder.bias.item() == pytest.approx(np.log(1e-3 / (1 - 1e-3)), rel=1e-6)
    rnn = build_model("rnn16", (2, 3))  # the original network's 7 x 7 decoder has its bias too
    init_output_prior(rnn, b)
    assert rnn.decoder.bias.item() == pytest.approx(np.log(1 / 3), rel=1e-6)


def test_prior_init_applies_to_fresh_runs_only_and_is_recorded(static_seq, tmp_path):
    cfg = tiny(steps=2, checkpoint_every=1)
    fresh = load_checkpoint(train(static_seq, tmp_path / "fresh", cfg, stop_after=1).checkpoint)
    prior = fresh["prior"]
    assert 0 < prior["occupied_share"] < 0.5 and prior["decoder_bias"] == pytest.approx(np.log(prior["occupied_share"] / (1 - prior["occupied_share"])))
    # one Adam step moves the bias by at most about the learning rate from where it was set
    assert abs(fresh["model"]["decoder.bias"].item() - prior["decoder_bias"]) < 1.5 * cfg.lr
    assert train(static_seq, tmp_path / "fresh", cfg, resume=True).step == 2  # a resumed run keeps its record
    assert load_checkpoint(tmp_path / "fresh" / "last.pt")["prior"] == prior
    plain = load_checkpoint(train(static_seq, tmp_path / "plain", tiny(steps=1, prior_init=False)).checkpoint)
    assert plain["prior"] is None and abs(plain["model"]["decoder.bias"].item() - prior["decoder_bias"]) > 0.5
    from deeptracking.checkpoint import checkpoint_summary

    assert "started at the occupancy prior" in checkpoint_summary(tmp_path / "fresh" / "last.pt")  # trackcmp info says so
    assert "occupancy prior" not in checkpoint_summary(tmp_path / "plain" / "last.pt")
    tuned = load_checkpoint(train(static_seq, tmp_path / "tuned", tiny(steps=1), init=tmp_path / "plain" / "last.pt").checkpoint)
    assert tuned["prior"] is None  # fine-tuning keeps the weights it starts from
    assert abs(tuned["model"]["decoder.bias"].item() - plain["model"]["decoder.bias"].item()) < 1.5 * cfg.lr
    # a configuration saved before the option existed reads as the plain initialisation it had
    old = {k: v for k, v in cfg.to_dict().items() if k != "prior_init"}
    assert TrainConfig.from_dict(old).prior_init is False and TrainConfig.from_dict(cfg.to_dict()).prior_init is True


def test_short_training_lowers_the_loss(static_seq, tmp_path):
    seq = Sequence(static_seq)
    cfg = tiny(steps=25, seq_len=12, shown=4, hidden=2, batch=2, lr=1e-2, checkpoint_every=25)
    split = split_by_time(seq.frames, cfg.seq_len, cfg.val_fraction)
    starts = validation_starts(split, cfg.seq_len, 4)
    torch.manual_seed(cfg.seed)
    before = evaluate(Unrolled(build_model(cfg.arch, GEOM.shape), GEOM), seq, starts, cfg, 4, 2, torch.device("cpu"))
    result = train(static_seq, tmp_path / "run", cfg)
    after = result.history[-1]
    assert after["val_loss"] < 0.7 * before["val_loss"]
    assert (tmp_path / "run" / "metrics.csv").read_text().startswith("step,train_loss")
    # a static sensor's validation scores the dynamic cells too (the CSV, and their own verdict beside the run's)
    assert "val_f1_dynamic" in after and 0 <= after["val_f1_dynamic"] <= 1
    import csv, json
    row = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))[-1]
    assert float(row["val_f1_dynamic"]) == pytest.approx(after["val_f1_dynamic"])
    verdict = json.loads((tmp_path / "run" / "convergence.json").read_text())
    assert verdict["dynamic_cells"]["validations"] == 1 and "too few" in verdict["dynamic_cells"]["reason"]
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["step"] == 25 and ck["architecture"] == "gru3dilconv_16" and ck["geometry"] == GEOM.to_dict()
    assert ck["data"]["train_frames"] == [0, 72] and ck["data"]["val_frames"] == [72, 90]
    assert ck["config"]["lr"] == 1e-2 and "git_commit" in ck["code"]


def test_interrupted_then_resumed_equals_uninterrupted(static_seq, tmp_path):
    cfg = tiny(steps=6, checkpoint_every=2)
    full = train(static_seq, tmp_path / "full", cfg)
    part = train(static_seq, tmp_path / "part", cfg, stop_after=3)
    assert part.step == 3
    resumed = train(static_seq, tmp_path / "part", cfg, resume=True)
    assert resumed.step == 6
    a = load_checkpoint(tmp_path / "full" / "last.pt")
    b = load_checkpoint(tmp_path / "part" / "last.pt")
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert all(torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"]) for i in sa)
    assert a["rng"]["sampler"] == b["rng"]["sampler"]
    # the interruption adds its own row (step 3); every row of the uninterrupted run is reproduced
    by_step = {h["step"]: h["train_loss"] for h in resumed.history}
    assert [h["step"] for h in full.history] == [2, 4, 6]
    assert all(by_step[h["step"]] == h["train_loss"] for h in full.history)


def test_existing_run_needs_resume_and_same_config(static_seq, tmp_path):
    train(static_seq, tmp_path / "r", tiny(steps=2))
    with pytest.raises(FileExistsError, match="--resume"):
        train(static_seq, tmp_path / "r", tiny(steps=2))
    with pytest.raises(ValueError, match="arch='gru3dilconv_16', now 'rnn16'"):
        train(static_seq, tmp_path / "r", tiny(steps=4, arch="rnn16"), resume=True)
    other = write_discs_sequence(tmp_path / "other.tcseq", GEOM, frames=90, seed=7)
    with pytest.raises(ValueError, match="another sequence"):
        train(other, tmp_path / "r", tiny(steps=4), resume=True)


def test_nan_loss_stops_cleanly_keeping_last_good_checkpoint(static_seq, tmp_path, monkeypatch):
    calls = {"n": 0}
    real = dloss.masked_bce

    def flaky(logits, target, weight):
        calls["n"] += 1
        out = real(logits, target, weight)
        return out * float("nan") if calls["n"] >= 4 else out

    monkeypatch.setattr(dloss, "masked_bce", flaky)
    with pytest.raises(TrainingDiverged, match=r"step 4: the loss .* NaN.*step 3\) is kept"):
        train(static_seq, tmp_path / "nan", tiny(steps=6, checkpoint_every=3))
    ck = load_checkpoint(tmp_path / "nan" / "last.pt")
    assert ck["step"] == 3
    assert all(torch.isfinite(v).all() for v in ck["model"].values())


def test_bad_configs_are_clear_errors(static_seq, tmp_path):
    with pytest.raises(ValueError, match="unknown architecture"):
        tiny(arch="lstm").validate()
    with pytest.raises(ValueError, match="optimizer"):
        tiny(optimizer="sgd").validate()
    with pytest.raises(ValueError, match="too short"):
        train(static_seq, tmp_path / "x", tiny(seq_len=60))
    assert not (tmp_path / "x").exists()  # a run that fails before writing leaves no directory (nor its lock file)


HOLD = """import sys, time
from deeptracking.runcontrol import run_lock
with run_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(120)
"""


def test_a_second_run_into_a_busy_directory_is_refused_and_changes_nothing(static_seq, tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app

    out = tmp_path / "r"
    train(static_seq, out, tiny(steps=2))
    assert (out / LOCK_NAME).is_file()
    files = lambda: {p.name: p.read_bytes() for p in out.iterdir() if p.name != LOCK_NAME}  # noqa: E731
    before = files()
    # Another process trains into the same directory (a second terminal, a second lane of train.sh).
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        busy = rf"{re.escape(str(out))} is in use by another training run \(pid {holder.pid}\)"
        with pytest.raises(RunInUse, match=busy):
            train(static_seq, out, tiny(steps=4), resume=True)
        r = CliRunner().invoke(app, ["train", str(static_seq), "--arch", "gru3dilconv_16", "--out", str(out), "--steps", "4",
                                     "--batch", "2", "--seq-len", "12", "--shown", "4", "--hidden", "2", "--no-progress", "--resume"])
        assert r.exit_code == 2 and re.search(busy, r.output) and "Traceback" not in r.output, r.output
        assert files() == before
        r = CliRunner().invoke(app, ["info", str(out)])
        assert r.exit_code == 0 and f"{out}: a training run, training now (pid {holder.pid})" in r.output, r.output
    finally:
        holder.kill()
        holder.wait()
    # Killed, not stopped: the operating system released its lock, so nothing stale blocks the resume.
    assert train(static_seq, out, tiny(steps=4), resume=True).step == 4
    r = CliRunner().invoke(app, ["info", str(out)])
    assert r.exit_code == 0 and "a training run, not training now" in r.output, r.output
    best_step = load_checkpoint(out / "best.pt")["step"]
    assert "step 4 of a run of 4 steps" in r.output and f"best.pt: the model of step {best_step} (" in r.output, r.output
    fresh = tmp_path / "fresh"
    with run_lock(fresh):  # started, no checkpoint yet
        r = CliRunner().invoke(app, ["info", str(fresh)])
    assert r.exit_code == 0 and f"training now (pid {os.getpid()})" in r.output and "no checkpoint yet" in r.output, r.output


def test_the_run_lock_is_exclusive_within_a_process_too_and_released_on_exit(tmp_path):
    with run_lock(tmp_path / "d"):
        assert (tmp_path / "d" / LOCK_NAME).read_text() == f"{os.getpid()}\n"
        with pytest.raises(RunInUse, match=f"pid {os.getpid()}"):
            with run_lock(tmp_path / "d"):
                pass
        (tmp_path / "d" / "last.pt").write_bytes(b"x")  # the run wrote something: its directory stays
    with run_lock(tmp_path / "d"):
        pass
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == sorted([LOCK_NAME, "last.pt"])
    with run_lock(tmp_path / "e", enabled=False):  # another DDP rank: no lock, no directory
        pass
    assert not (tmp_path / "e").exists()


@pytest.fixture(scope="module")
def trained(static_seq, moving_seq, tmp_path_factory):
    d = tmp_path_factory.mktemp("ck")
    train(static_seq, d / "plain", tiny(steps=2))
    train(moving_seq, d / "stm", tiny(steps=2, stm=True))
    return d / "plain" / "last.pt", d / "stm" / "last.pt"


def test_only_a_static_sensor_run_scores_dynamic_cells_in_validation(trained):
    # a moving sensor's walls move in the grid, so the window's own static structure means nothing there
    plain, stm = (load_checkpoint(p)["history"][-1] for p in trained)
    assert "val_f1" in plain and "val_f1_dynamic" in plain
    assert "val_f1" in stm and "val_f1_dynamic" not in stm


def test_filter_batched_equals_streaming_and_meets_protocol(trained, moving_seq):
    from trackcmp.tracker import Tracker

    f = load_tracker(trained[1])
    assert isinstance(f, Tracker) and f.stm
    seq = Sequence(moving_seq)
    wins = [seq.window(s, 10) for s in (0, 20)]
    f.reset(GEOM)
    streamed = []
    for w in wins:
        f.reset(GEOM)
        streamed.append([f.step(w.grids[t] if t < 6 else None, w.egomotion[t]) for t in range(10)])
    streamed = np.array(streamed)
    assert streamed.dtype == np.float32 and streamed.shape == (2, 10, 11, 11)
    assert np.all((streamed >= 0) & (streamed <= 1))
    batched = f.predict_windows(np.stack([w.grids for w in wins]), 6, np.stack([w.egomotion for w in wins]))
    np.testing.assert_allclose(batched, streamed, atol=1e-5)


def test_bf16_path_close_to_float32(trained, static_seq, monkeypatch):
    monkeypatch.setenv("TRACKCMP_FORCE_BF16", "1")  # the bf16 numerics, also on a CPU without native bf16
    seq = Sequence(static_seq)
    w = seq.window(0, 10)
    a = load_tracker(trained[0]).predict_windows(w.grids[None], 6)
    b = load_tracker(trained[0], bf16=True).predict_windows(w.grids[None], 6)
    assert np.abs(a - b).max() < 0.05


def test_filter_bad_inputs(trained):
    plain, stm = load_tracker(trained[0]), load_tracker(trained[1])
    with pytest.raises(ValueError, match="trained on a grid of 11 x 11.*cannot run on 13 x 13"):
        plain.reset(GridGeometry.centred(4.8, 0.4))
    stm.reset(GEOM)
    stm.step(np.zeros((2, 11, 11), np.uint8), None)  # the first step has nothing to warp
    with pytest.raises(ValueError, match="spatial transformer.*egomotion"):
        stm.step(None, None)
    with pytest.raises(ValueError, match="spatial transformer"):
        stm.predict_windows(np.zeros((1, 3, 2, 11, 11)), 2)
    bad = np.zeros((2, 11, 11), np.float32)
    bad[0, 3, 3] = np.nan
    plain.reset(GEOM)
    with pytest.raises(ValueError, match="NaN"):
        plain.step(bad, None)
    with pytest.raises(ValueError, match=r"\(2, 11, 11\)"):
        plain.step(np.zeros((11, 11)), None)


def test_corrupt_and_foreign_checkpoints(trained, tmp_path):
    good = trained[0].read_bytes()
    (tmp_path / "trunc.pt").write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_tracker(tmp_path / "trunc.pt")
    for seed in range(20):  # random bytes break torch.load in many different ways
        (tmp_path / "noise.pt").write_bytes(np.random.default_rng(seed).bytes(1000))
        with pytest.raises(CheckpointError, match="not a readable checkpoint"):
            load_checkpoint(tmp_path / "noise.pt")
    (tmp_path / "noise.pt").write_bytes(b"\x80\x02" + os.urandom(200))  # a pickle header, then noise
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "noise.pt")
    torch.save({"state_dict": {"w": torch.zeros(3)}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a DeepTracking checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    ck = load_checkpoint(trained[0])
    ck["architecture"] = "gru3dilconv_48"  # weights of another architecture
    ck.pop("path")
    save_checkpoint(tmp_path / "mismatch.pt", {k: v for k, v in ck.items() if k not in ("format", "version")})
    with pytest.raises(CheckpointError, match="do not fit architecture 'gru3dilconv_48'"):
        load_tracker(tmp_path / "mismatch.pt")
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_ddp_two_gloo_processes_match_one_process(static_seq, tmp_path):
    args = ["train", str(static_seq), "--arch", "gru3dilconv_16", "--steps", "3", "--batch", "4", "--seq-len", "12",
            "--shown", "4", "--hidden", "2", "--lr", "0.003", "--val-every", "100", "--device", "cpu",
            "--threads", "1", "--no-progress", "--bf16", "off"]  # the float32 run below (the CLI's auto is bf16 where native)
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")}
    # --standalone lets torchrun pick and hold its own free port (a port probed here could be taken
    # by another process before torchrun binds it).
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "trackcmp.cli", *args, "--out", str(tmp_path / "ddp")]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    cfg = TrainConfig(arch="gru3dilconv_16", steps=3, batch=4, seq_len=12, shown=4, hidden=2, lr=0.003, val_every=100,
                      device="cpu", progress=False)
    train(static_seq, tmp_path / "one", cfg)
    a = load_checkpoint(tmp_path / "ddp" / "last.pt")["model"]
    b = load_checkpoint(tmp_path / "one" / "last.pt")["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=2e-6)
    # and it did learn something, so that the comparison means something
    init = build_model("gru3dilconv_16", GEOM.shape).state_dict()
    assert any(not torch.allclose(init[k], a[k]) for k in a)


def test_export_drops_resume_state_and_still_loads(trained, tmp_path):
    from deeptracking.checkpoint import export_checkpoint

    out = export_checkpoint(trained[1], tmp_path / "small.pt")
    ck = load_checkpoint(out)
    assert "optimizer" not in ck and "rng" not in ck and ck["stm"] is True
    assert out.stat().st_size < trained[1].stat().st_size
    f = load_tracker(out)
    assert f.stm and f.geometry == GEOM


def test_cli_train_errors_are_clean(static_seq, tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app

    r = CliRunner().invoke(app, ["train", str(static_seq), "--arch", "gru9", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "unknown architecture 'gru9'" in r.output
    r = CliRunner().invoke(app, ["train", str(tmp_path / "none.tcseq"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no such sequence" in r.output
    r = CliRunner().invoke(app, ["train", str(static_seq), "--arch", "rnn16", "--out", str(tmp_path / "ok"), "--steps", "2",
                                 "--batch", "2", "--seq-len", "12", "--shown", "4", "--hidden", "2", "--no-progress",
                                 "--loss-on-blanked-only", "--dynamic-weight", "4"])
    assert r.exit_code == 0, r.output
    assert "trained rnn16 for 2 steps" in r.output and (tmp_path / "ok" / "curves.png").is_file()
    cfg = load_checkpoint(tmp_path / "ok" / "last.pt")["config"]
    assert cfg["loss_on_shown"] is False and cfg["dynamic_weight"] == 4.0


def test_bf16_autocast_and_adagrad_training_run(static_seq, tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKCMP_FORCE_BF16", "1")
    r = train(static_seq, tmp_path / "bf", tiny(steps=2, bf16=True, optimizer="adagrad", lr=None))
    assert r.step == 2 and np.isfinite(r.history[-1]["train_loss"])
    assert load_checkpoint(tmp_path / "bf" / "last.pt")["config"]["optimizer"] == "adagrad"
    assert load_checkpoint(tmp_path / "bf" / "last.pt")["config"]["bf16"] is True


def test_bf16_training_on_a_cpu_without_native_bf16_runs_float32_and_records_it(static_seq, tmp_path, monkeypatch):
    from deeptracking import accel

    monkeypatch.delenv("TRACKCMP_FORCE_BF16", raising=False)
    monkeypatch.setattr(accel, "native_bf16", lambda device="cpu": False)
    with pytest.warns(RuntimeWarning, match="bf16 would be emulated.*training runs in float32"):
        r = train(static_seq, tmp_path / "nb", tiny(steps=2, bf16=True))
    assert r.step == 2
    assert load_checkpoint(tmp_path / "nb" / "last.pt")["config"]["bf16"] is False  # what the run did
    with pytest.warns(RuntimeWarning, match="the filter runs in float32"):
        f = load_tracker(tmp_path / "nb" / "last.pt", bf16=True)
    assert f.bf16 is False
