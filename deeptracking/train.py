"""Self-supervised training of DeepTracking models on a trackcmp sequence.

The network is shown x_1:t and must predict the following frames, whose input is blanked; the loss
is the binary cross-entropy of its output against the observed occupancy, on the *visible* cells of
each target frame only (what was not observed cannot be scored).  For a moving sensor a second
mask keeps only the *predictable space* of a blanked frame: the cells that lay, after the
egomotion since, inside what the last shown frame observed (its visible cells by default, as the
shared evaluator scores; or its whole grid, ``predictable_space="grid"``).  By default the loss
also covers the shown frames (as the original DeepTracking did), which keeps the filter's output
on observed frames calibrated.

Per sequence of a batch the masked BCE is summed over cells and frames and divided by a constant
(rows x cols x scored frames), so that samples are independent and a batch split over
DistributedDataParallel ranks gives the same gradient as one process.

Data (:mod:`deeptracking.data`): one or several sequences (files or folders, mixed by weight), each
split by time into a training part (the first ``1 - val_fraction`` of the frames) and a validation
part (the rest), and/or a stream of varied simulated worlds with their own validation worlds;
windows never cross a boundary.  Training windows of ``seq_len`` frames start at random frames,
drawn as a pure function of (seed, step), so resuming replays exactly the same batches; a prefetch
thread builds the coming batches while the optimiser runs.  Validation windows are fixed, evenly
spaced and do not overlap.  Windows are read one at a time from disk (:meth:`Sequence.window`),
never the whole sequence.

Run control (:mod:`deeptracking.runcontrol`): ``time_budget_s`` stops cleanly at a checkpoint
before the budget runs out; ``train(..., init=CKPT)`` fine-tunes from a checkpoint of the same
architecture and grid; every checkpoint carries the run's convergence verdict.

Devices and scale: ``device="auto"`` is CUDA when present, else CPU.  Under ``torchrun``
(``WORLD_SIZE`` > 1) every rank draws the same global batch and trains on its share
(``starts[rank::world]``) inside DistributedDataParallel (NCCL on GPUs, gloo on CPUs); rank 0
validates, logs and saves.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch import distributed as dist
from torch.nn import functional as F

from trackcmp.atomic import atomic_path, save_figure, write_text
from trackcmp.geometry import GridGeometry
from trackcmp.metrics import batch_confusion, f1_from_counts
from trackcmp.sequence import OCCUPANCY, VISIBILITY, Sequence

from .accel import flush_denormals, resolve_bf16
from .checkpoint import code_version, load_checkpoint, save_checkpoint
from .crops import DEFAULT_MARGIN, check_croppable, crop_batch, draw_offsets, scored_fraction
from .data import Prefetcher, is_moving, open_training_data
from .models import build_model, get_spec
from .recurrence import Unrolled, last_shown, schedule
from .history import best_validation, better_validation, validation_score
from .runcontrol import convergence, load_init, run_lock
from .stm import chain_egomotion, predictable_mask

STATIC_SCHEDULE = (10, 10)  # shown, hidden: static sensor at 8 Hz
MOVING_SCHEDULE = (5, 5)  # moving sensor at 10 Hz


@dataclass
class TrainConfig:
    """Everything a training run depends on (saved in every checkpoint).

    shown / hidden: frames shown then blanked, repeated over each window (None: 10 / 10 for a
        static sensor, 5 / 5 for a moving one).
    lr: learning rate (None: 1e-3 for Adam, 1e-2 for Adagrad as in the original).
    grad_clip: maximum global gradient norm (0 for none).
    predictable_mask: "auto" (on with the STM), "on" or "off".
    predictable_space: "visible" (cells visible in the last shown frame) or "grid" (its whole grid).
    val_every / checkpoint_every: in optimiser steps.
    threads: torch CPU threads (None: torch's default).
    bf16: bf16 convolutions; the training forward also keeps inputs and state in bf16 (float32
        master weights, float32 loss); validation runs as the filter does.  On hardware without
        native bf16 (no AMX / AVX512-BF16) the run uses float32 and says so
        (:func:`deeptracking.accel.resolve_bf16`).
    fused: train ConvGRU models through :mod:`deeptracking.fused` (one autograd node per cell, the
        same numbers as autograd; on this CPU no faster yet, see benchmarks/RESULTS.md); False: the
        reference autograd path.
    compile: train through the model's step compiled by ``torch.compile``
        (:mod:`deeptracking.accel`: the elementwise work of forward and backward fused; ~20 s to
        compile; falls back to the eager step with a message where compilation fails).
    crop / crop_margin: train on random crop x crop windows (cells) of the grid, scoring only cells
        at least crop_margin inside an edge that is not the grid's (:mod:`deeptracking.crops`);
        None: the full grid.  Not for the bias-map architectures or the STM.
    dynamic_weight: loss weight of the occupied cells off the window's own static structure (cells
        occupied in at least STATIC_HIT_FRACTION of the window's frames that see them), relative to 1
        for every other cell: the moving objects the evaluator's headline scores, which walls and free
        space otherwise outnumber a hundredfold (:func:`dynamic_cells`; self-supervised, no labels).
        1: off, the plain masked BCE.  Validation F1 is scored unweighted either way.  Static sensors
        only (the structure is found in the grid's frame).
    f1_weight: weight of a soft-F1 term added to the BCE, ``f1_weight x (1 - soft F1)`` of each
        window's blanked frames on their scored cells (soft F1 = 2 sum(p y) / (sum(p) + sum(y)), the
        Dice loss of Milletari et al., V-Net, 2016): the BCE asks for calibrated probabilities, so a
        moving object whose place grows uncertain through the blanks is spread out under the
        evaluator's 0.5 threshold and lost, where the F1 term rewards committing to it.  0: off.
        The BCE's per-cell gradient is 1 / (frames x cells), the F1 term's about 1 / (occupied scored
        cells): 0.01-0.05 makes them comparable on 101 x 101 static worlds.
    f1_cells: the cells the F1 term scores: ``visible`` (every scored cell, the evaluator's all-visible
        score) or ``dynamic`` (those off the window's own static structure, :func:`static_structure`:
        what moves, the evaluator's headline; a static sensor's only).
    f1_pool: how the F1 term pools the blanked frames: ``window`` (one soft F1 over all of a window's
        blanked frames) or ``frame`` (the mean of each blanked frame's own soft F1, as the evaluator
        scores each horizon).  Per frame, a late frame's false positive costs in proportion to that
        frame's low F1, so the term presses harder to commit far ahead, where a window's pooled F1 is
        set by its confident early frames.
    prior_init: a fresh run (neither resumed nor ``--init``) starts its decoder's bias at the logit of
        the occupied share of the scored cells in its first batch, so that the output starts at the
        occupancy prior instead of 0.5 (:func:`init_output_prior`; self-supervised, from training
        data only).  Without it the decoder bias, moving by about the learning rate a step, is the slow
        way to the prior; the fast one is to saturate the last hidden layer into a constant, where the
        gradients vanish: on varied worlds (2-3 % of visible cells occupied) five of the seven
        architectures predicted that constant for 250+ steps (benchmarks/RESULTS.md).  The usual
        prior initialisation for rare positives (Lin et al., "Focal loss", ICCV 2017, section 4.1).
    """

    arch: str = "gru3dilconvbias_48"
    stm: bool = False
    seq_len: int = 40
    shown: int | None = None
    hidden: int | None = None
    batch: int = 4
    steps: int = 1000
    lr: float | None = None
    optimizer: str = "adam"
    grad_clip: float = 1.0
    val_fraction: float = 0.2
    val_every: int = 50
    val_windows: int = 16
    checkpoint_every: int = 50
    seed: int = 0
    device: str = "auto"
    bf16: bool = False
    loss_on_shown: bool = True
    predictable_mask: str = "auto"
    predictable_space: str = "visible"
    threads: int | None = None
    progress: bool = True
    fused: bool = False
    compile: bool = False
    crop: int | None = None
    crop_margin: int = DEFAULT_MARGIN
    time_budget_s: float | None = None  # stop cleanly (checkpointed) before this many seconds of this invocation
    prefetch: int = 2  # batches built ahead by the prefetch thread
    dynamic_weight: float = 1.0
    f1_weight: float = 0.0
    f1_cells: str = "visible"
    f1_pool: str = "window"
    prior_init: bool = True

    def validate(self) -> "TrainConfig":
        get_spec(self.arch)
        if self.optimizer not in ("adam", "adagrad"):
            raise ValueError(f"optimizer must be 'adam' or 'adagrad'; got {self.optimizer!r}")
        for name in ("seq_len", "batch", "steps", "val_every", "checkpoint_every", "val_windows"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1; got {getattr(self, name)}")
        if not (0.0 < self.val_fraction < 1.0):
            raise ValueError(f"val_fraction must lie strictly between 0 and 1; got {self.val_fraction}")
        if self.lr is not None and not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be a positive number; got {self.lr}")
        if self.grad_clip < 0:
            raise ValueError(f"grad_clip must be >= 0; got {self.grad_clip}")
        if self.predictable_mask not in ("auto", "on", "off"):
            raise ValueError(f"predictable_mask must be auto, on or off; got {self.predictable_mask!r}")
        if self.predictable_space not in ("visible", "grid"):
            raise ValueError(f"predictable_space must be visible or grid; got {self.predictable_space!r}")
        if self.device not in ("auto", "cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ValueError(f"device must be auto, cpu or cuda; got {self.device!r}")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"time_budget_s must be a positive number of seconds; got {self.time_budget_s}")
        if (self.shown is None) != (self.hidden is None):
            raise ValueError("give both shown and hidden, or neither (for the defaults)")
        if self.shown is not None and (self.shown < 1 or self.hidden < 1):
            raise ValueError(f"shown and hidden must be at least 1 frame; got {self.shown} / {self.hidden}")
        if self.crop is not None:
            check_croppable(get_spec(self.arch), None, int(self.crop), int(self.crop_margin), self.stm)
        if self.fused and self.compile:
            raise ValueError("choose --fused or --compile, not both")
        if not (self.dynamic_weight > 0 and math.isfinite(self.dynamic_weight)):
            raise ValueError(f"dynamic_weight must be a positive number; got {self.dynamic_weight}")
        if not (self.f1_weight >= 0 and math.isfinite(self.f1_weight)):
            raise ValueError(f"f1_weight must be a number >= 0; got {self.f1_weight}")
        if self.f1_cells not in ("visible", "dynamic"):
            raise ValueError(f"f1_cells must be visible or dynamic; got {self.f1_cells!r}")
        if self.f1_pool not in ("window", "frame"):
            raise ValueError(f"f1_pool must be window or frame; got {self.f1_pool!r}")
        return self

    @property
    def learning_rate(self) -> float:
        return self.lr if self.lr is not None else (1e-3 if self.optimizer == "adam" else 1e-2)

    @property
    def use_predictable_mask(self) -> bool:
        return self.predictable_mask == "on" or (self.predictable_mask == "auto" and self.stm)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        d = {"prior_init": False, **d}  # a run saved before prior_init existed started from the plain initialisation
        return cls(**{k: v for k, v in d.items() if k in known})


class TrainingDiverged(RuntimeError):
    """The loss (or gradient) became NaN or infinite; the last good checkpoint was kept."""


# ------------------------------------------------------------------------------------------------
# Data


def resolve_schedule(cfg: TrainConfig, seq) -> tuple[int, int]:
    """(shown, hidden) of the config, or the default for the sensor's motion of ``seq`` (a Sequence, or
    anything with a ``moving`` flag such as :class:`deeptracking.data.TrainingData`)."""
    if cfg.shown is not None:
        return int(cfg.shown), int(cfg.hidden)
    moving = seq.moving if hasattr(seq, "moving") else is_moving(seq)
    return MOVING_SCHEDULE if moving else STATIC_SCHEDULE


def _best_of(history: list[dict], best_path: Path) -> tuple[float, float]:
    """(F1, loss) of the run's best.pt on resume: its own validation row, found by its step (a run begun
    under the old rule, F1 alone, keeps the checkpoint it chose); without one, the best row of the history."""
    rows = [h for h in history if "val_f1" in h and not math.isnan(h["val_f1"])]
    if best_path.is_file():
        step = load_checkpoint(best_path, map_location="cpu").get("step")
        for h in rows:
            if h["step"] == step:
                return validation_score(h)
    best = best_validation(rows)
    return (-1.0, math.inf) if best is None else validation_score(best)


@dataclass
class Batch:
    inputs: torch.Tensor  # (B, T, 2, H, W) float, blanked frames zero
    target: torch.Tensor  # (B, T, H, W) float occupancy
    weight: torch.Tensor  # (B, T, H, W) float: loss mask (visible, scored frames, predictable space)
    egomotion: torch.Tensor  # (B, T, 3) float64
    hidden_mask: np.ndarray  # (T,) bool
    visibility: torch.Tensor | None = None  # (B, T, H, W) float: every frame's visible cells (the window's own view)


STATIC_HIT_FRACTION = 0.8  # a cell occupied in this share of the frames that see it is static structure (walls)
STATIC_MIN_SEEN = 3  # frames a cell must be seen in before it can be called static


def static_structure(visibility: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """The static structure of each window (walls, what stands still): (B, H, W) bool.

    visibility, occupancy: (B, T, H, W) of a window.  A cell is static when the window's frames see
    it at least STATIC_MIN_SEEN times and find it occupied in at least STATIC_HIT_FRACTION of them
    (the evaluator's kind of rule, :mod:`trackcmp.evaluation.background`, but within one window and
    stricter, since a window is short).  A static sensor's only: a moving sensor's walls move in the
    grid.
    """
    seen = visibility.sum(1)
    hit = occupancy.sum(1)
    return (seen >= STATIC_MIN_SEEN) & (hit >= STATIC_HIT_FRACTION * seen)


def dynamic_cells(visibility: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """Occupied cells off the static structure of their own window (:func:`static_structure`):
    (B, T, H, W) bool; something that moves, or stops for a while."""
    return (occupancy > 0) & ~static_structure(visibility, occupancy).unsqueeze(1)


def make_batch(seq: Sequence, starts, cfg: TrainConfig, shown: int, hidden: int, device) -> Batch:
    """Read the windows at ``starts`` and build inputs, targets and loss masks."""
    L = cfg.seq_len
    windows = [seq.window(int(s), L) for s in starts]
    grids = torch.from_numpy(np.stack([w.grids for w in windows])).to(device)  # uint8
    ego = torch.from_numpy(np.stack([w.egomotion for w in windows]))
    show = schedule(L, shown, hidden)
    show_t = torch.from_numpy(show).to(device)
    inputs = grids.float() * show_t.view(1, L, 1, 1, 1)
    vis = grids[:, :, VISIBILITY].float()
    target = grids[:, :, OCCUPANCY].float()
    scored = torch.ones(L, device=device) if cfg.loss_on_shown else (~show_t).float()
    weight = vis * scored.view(1, L, 1, 1)
    if cfg.use_predictable_mask:
        src_index = last_shown(show)
        ego_np = ego.numpy()
        for t in np.flatnonzero(~show):
            s = int(src_index[t])
            T_ts = chain_egomotion(ego_np, s, t)
            src = vis[:, s] if cfg.predictable_space == "visible" else None
            pm = predictable_mask(src, T_ts, seq.geometry, batch=len(windows), device=device)
            weight[:, t] = weight[:, t] * pm.float()
    if cfg.dynamic_weight != 1.0:
        weight = weight * (1.0 + (cfg.dynamic_weight - 1.0) * dynamic_cells(vis, target).float())
    return Batch(inputs, target, weight, ego, ~show, vis)


def training_loss(net, b: Batch, cfg: TrainConfig) -> torch.Tensor:
    """The mean masked BCE of one training batch (the forward of a training step).  Under bf16 the
    inputs, and so the state, are bf16: no float32 state converted before every convolution."""
    inputs = b.inputs.to(torch.bfloat16) if cfg.bf16 else b.inputs
    with torch.autocast(b.inputs.device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
        logits = net(inputs, b.egomotion)
    loss = masked_bce(logits, b.target, b.weight).mean()
    if cfg.f1_weight > 0:
        weight = b.weight
        if cfg.f1_cells == "dynamic":  # what moves: off the window's own static structure
            weight = weight * ~static_structure(b.visibility, b.target).unsqueeze(1)
        f1 = soft_f1(logits, b.target, weight, b.hidden_mask, per_frame=cfg.f1_pool == "frame")
        loss = loss + cfg.f1_weight * (1.0 - f1).mean()
    return loss


PRIOR_RANGE = (1e-3, 0.5)  # the occupied share the decoder bias is started at is clipped to this


def init_output_prior(model: torch.nn.Module, b: Batch, distributed: bool = False) -> dict | None:
    """Set ``model``'s decoder bias to the logit of the occupied share of batch ``b``'s scored cells
    (the cells of positive loss weight; over all ranks' shares when distributed) and return what was
    set, or None (and change nothing) when the batch scores no cell.  See TrainConfig.prior_init."""
    scored = b.weight > 0
    sums = torch.stack([(b.target * scored).sum(), scored.sum()]).double()
    if distributed:
        dist.all_reduce(sums)
    occupied, cells = (float(v) for v in sums)
    if cells <= 0:
        return None
    share = occupied / cells
    p = min(max(share, PRIOR_RANGE[0]), PRIOR_RANGE[1])
    bias = math.log(p / (1.0 - p))
    with torch.no_grad():
        model.decoder.bias.fill_(bias)
    return {"occupied_share": share, "decoder_bias": bias, "cells": int(cells)}


def masked_bce(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Per-sequence loss (B,): sum of weight x BCE over frames and cells / (frames x cells)."""
    bce = F.binary_cross_entropy_with_logits(logits.float(), target, reduction="none")
    return (bce * weight).flatten(1).sum(1) / float(logits[0].numel())


def soft_f1(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, hidden_mask,
            per_frame: bool = False) -> torch.Tensor:
    """Per-sequence soft F1 (B,) of the blanked frames (``hidden_mask``, (T,) bool) on the cells of
    positive ``weight``: 2 sum(p y) / (sum(p) + sum(y)), with p the predicted probabilities; 1 where a
    window has nothing occupied and predicts nothing (the F1 the evaluator gives an empty frame).
    ``per_frame``: the mean over the blanked frames of each frame's own soft F1 instead."""
    hidden = torch.as_tensor(np.asarray(hidden_mask), device=logits.device)
    m = ((weight > 0) & hidden.view(1, -1, 1, 1)).float()
    p = torch.sigmoid(logits.float()) * m
    y = target * m
    eps = 1e-6  # an empty window (or frame) scores (0 + eps) / (0 + eps) = 1
    tp = (p * y).flatten(2).sum(2)  # (B, T), zero on the shown frames (m)
    total = p.flatten(2).sum(2) + y.flatten(2).sum(2)
    if per_frame:
        return ((2.0 * tp + eps) / (total + eps))[:, hidden].mean(1)
    return (2.0 * tp.sum(1) + eps) / (total.sum(1) + eps)


# ------------------------------------------------------------------------------------------------
# Devices and ranks


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda was asked for but no CUDA device is available")
        return torch.device(name if ":" in name else f"cuda:{local_rank}")
    return torch.device("cpu")


def _dist_env() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", str(rank)))
    return world, rank, local


# ------------------------------------------------------------------------------------------------
# Validation


@torch.no_grad()
def evaluate(net: Unrolled, seq: Sequence, starts, cfg: TrainConfig, shown: int, hidden: int, device,
             static_sensor: bool = False) -> dict:
    """Validation loss and F1 (threshold 0.5) on the blanked frames, pooled and per horizon.

    static_sensor: also score the *dynamic* cells, the evaluator's headline within a window: the
    visible cells off the window's static structure (:func:`static_structure`), free ones included.
    Walls and open space outnumber what moves a hundredfold, so the pooled F1 can stand still while
    the model still learns to carry moving objects; this shows it (``val_f1_dynamic`` pooled over the
    blanked frames, ``val_f1_dynamic_last`` at the last; left out where no cell is dynamic)."""
    net.eval()
    loss_sum, n = 0.0, 0
    counts = np.zeros((hidden, 4), np.int64)
    counts_dyn = np.zeros((hidden, 4), np.int64)
    # F1 is scored on blanked frames only, on their visible (and predictable) cells.
    eval_cfg = TrainConfig.from_dict({**cfg.to_dict(), "loss_on_shown": False, "dynamic_weight": 1.0})
    for i in range(0, len(starts), cfg.batch):
        b = make_batch(seq, starts[i : i + cfg.batch], eval_cfg, shown, hidden, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            logits = net(b.inputs, b.egomotion)
        loss_sum += float(masked_bce(logits, b.target, b.weight).sum())
        n += logits.shape[0]
        prob = torch.sigmoid(logits.float()).cpu().numpy()
        target = b.target.cpu().numpy()
        mask = b.weight.cpu().numpy()
        off_static = (~static_structure(b.visibility, b.target)).cpu().numpy()[:, None] if static_sensor else None
        run = np.arange(len(b.hidden_mask)) - last_shown(~b.hidden_mask)  # 1, 2, ... within a blanked run
        for t in np.flatnonzero(b.hidden_mask):
            c = batch_confusion(prob[:, t], target[:, t], mask[:, t]).sum(0)
            counts[run[t] - 1] += c
            if off_static is not None:
                counts_dyn[run[t] - 1] += batch_confusion(prob[:, t], target[:, t], mask[:, t] * off_static[:, 0]).sum(0)
    net.train()
    f1_h = f1_from_counts(counts)
    out = {
        "val_loss": loss_sum / max(n, 1),
        "val_f1": float(f1_from_counts(counts.sum(0))),
        "val_f1_last": float(f1_h[-1]),
        "val_f1_horizon": [float(v) for v in f1_h],
    }
    if static_sensor:
        pooled, last = float(f1_from_counts(counts_dyn.sum(0))), float(f1_from_counts(counts_dyn[-1]))
        out.update({k: v for k, v in (("val_f1_dynamic", pooled), ("val_f1_dynamic_last", last)) if not math.isnan(v)})
    return out


# ------------------------------------------------------------------------------------------------
# The training loop

CSV_FIELDS = ["step", "train_loss", "val_loss", "val_f1", "val_f1_last", "val_f1_dynamic", "val_f1_dynamic_last", "lr",
              "frames_per_s", "elapsed_s"]


def _write_csv(path: Path, history: list[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for row in history:
            w.writerow({k: row.get(k, "") for k in CSV_FIELDS})


def _make_optimizer(cfg: TrainConfig, params):
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.learning_rate)
    return torch.optim.Adagrad(params, lr=cfg.learning_rate)


@dataclass
class TrainResult:
    step: int
    history: list[dict] = field(default_factory=list)
    checkpoint: Path | None = None
    best_checkpoint: Path | None = None
    stopped: str = "steps"  # "steps" (all done), "stop_after", "time budget" or "signal" (SIGTERM / Ctrl-C)
    convergence: dict = field(default_factory=dict)
    frames_seen: int = 0
    data_stats: dict = field(default_factory=dict)


def train(sequence_path, out_dir, cfg: TrainConfig, resume: bool = False, stop_after: int | None = None,
          init=None) -> TrainResult:
    """Train (or resume) a model; checkpoints ``last.pt`` / ``best.pt`` and ``metrics.csv`` in ``out_dir``.

    sequence_path: the training data: a sequence, a folder of sequences, a list of them (or of
        (path, weight) pairs), a :class:`deeptracking.data.WorldStreamConfig`, or a mixture
        (:func:`deeptracking.data.open_training_data`).
    stop_after: stop (saving a checkpoint) after this many optimiser steps in total, as an
        interruption would; the run can be resumed to ``cfg.steps`` later.
    init: a checkpoint to start from (fine-tuning; same architecture and grid), when not resuming.
    Raises :class:`TrainingDiverged` on a NaN/inf loss, keeping the last good checkpoint.
    Turns on flushing of subnormal floats for the process (:func:`deeptracking.accel.flush_denormals`).
    Raises :class:`deeptracking.runcontrol.RunInUse` while another run trains into ``out_dir``.
    """
    _, rank, _ = _dist_env()
    with run_lock(out_dir, enabled=rank == 0):  # before last.pt is read: two runs must not interleave
        return _train(sequence_path, out_dir, cfg, resume, stop_after, init)


def _train(sequence_path, out_dir, cfg: TrainConfig, resume: bool, stop_after: int | None, init) -> TrainResult:
    cfg.validate()
    flush_denormals()  # subnormal gradients made a training step 1.7-4.7x slower on x86 (accel.py)
    world, rank, local_rank = _dist_env()
    distributed = world > 1
    device = resolve_device(cfg.device, local_rank)
    if cfg.bf16 and not resolve_bf16(True, device):
        cfg = replace(cfg, bf16=False)  # what the run does is what its checkpoints record
    own_group = distributed and not dist.is_initialized()
    if own_group:
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    if cfg.batch % world != 0:
        raise ValueError(f"the global batch ({cfg.batch}) must be a multiple of the number of processes ({world})")

    data = open_training_data(sequence_path, cfg.seed)
    geometry: GridGeometry = data.geometry
    shown, hidden = resolve_schedule(cfg, data)
    if cfg.seq_len <= shown:
        raise ValueError(f"seq_len ({cfg.seq_len}) must exceed the shown frames ({shown}) so that some frames are predicted")
    static_sensor = not (cfg.stm or getattr(data, "moving", False))  # its static structure stands still in the grid
    if cfg.dynamic_weight != 1.0 and not static_sensor:
        raise ValueError("--dynamic-weight needs a static sensor: it finds the static structure in the grid's own frame, "
                         "where a moving sensor's walls move too")
    if cfg.f1_weight > 0 and cfg.f1_cells == "dynamic" and not static_sensor:
        raise ValueError("--f1-cells dynamic needs a static sensor: it finds the static structure in the grid's own frame, "
                         "where a moving sensor's walls move too")
    data.prepare(cfg.seq_len, cfg.val_fraction)
    out_dir = Path(out_dir)
    last_path, best_path, csv_path = out_dir / "last.pt", out_dir / "best.pt", out_dir / "metrics.csv"

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.arch, geometry.shape).to(device)
    net = Unrolled(model, geometry, stm=cfg.stm, fused=cfg.fused, compiled=cfg.compile)
    if cfg.crop is not None:
        check_croppable(get_spec(cfg.arch), geometry.shape, int(cfg.crop), int(cfg.crop_margin), cfg.stm)
    optimizer = _make_optimizer(cfg, model.parameters())
    step, history, recent = 0, [], []
    best = (-1.0, math.inf)  # (validation F1, validation loss) of best.pt: a higher F1 wins, a tie goes to the lower loss
    init_info = prior_info = None

    if resume and last_path.is_file():
        ck = load_checkpoint(last_path, map_location=device)
        saved = TrainConfig.from_dict(ck["config"])
        for key in ("arch", "stm", "seq_len", "batch", "seed", "optimizer", "crop", "crop_margin"):
            if getattr(saved, key) != getattr(cfg, key):
                raise ValueError(f"cannot resume {last_path}: it was trained with {key}={getattr(saved, key)!r}, now {getattr(cfg, key)!r}")
        if ck["geometry"] != geometry.to_dict():
            raise ValueError(f"cannot resume {last_path}: its grid {ck['geometry']} differs from the sequence's {geometry.to_dict()}")
        saved_data = ck.get("data", {})
        same = saved_data.get("fingerprint") == data.fingerprint() or data.matches(saved_data.get("sources"))
        if "fingerprint" not in saved_data and len(data.sources) == 1:  # a run begun before deeptracking.data
            same = saved_data.get("meta_sha256") == data.provenance().get("meta_sha256")
        if not same:
            was = ck.get("data", {}).get("sequence") or ck.get("data", {}).get("sources")
            raise ValueError(f"cannot resume {last_path}: it was trained on another sequence or data source ({was})")
        model.load_state_dict(ck["model"])
        optimizer.load_state_dict(ck["optimizer"])
        torch.set_rng_state(ck["rng"]["torch"].cpu())
        init_info, prior_info = ck.get("init"), ck.get("prior")
        step, history = int(ck["step"]), list(ck["history"])
        recent = list(ck.get("recent_losses", []))
        best = _best_of(history, best_path)
    elif resume:
        pass  # nothing to resume: start afresh
    elif last_path.exists():
        raise FileExistsError(f"{last_path} exists; pass --resume to continue that run or choose another --out")
    if init is not None and step == 0:
        init_info = load_init(model, init, cfg.arch, geometry)

    train_model = net
    if distributed:
        train_model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)

    provenance = {**data.provenance(), "schedule": {"shown": shown, "hidden": hidden}}
    val_starts = data.val_starts(cfg.seq_len, cfg.val_windows)
    target_steps = cfg.steps if stop_after is None else min(cfg.steps, stop_after)

    def payload() -> dict:
        return {
            "architecture": cfg.arch,
            "stm": cfg.stm,
            "geometry": geometry.to_dict(),
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": {"sampler": {"scheme": "per-step", "seed": cfg.seed, "next_step": step}, "torch": torch.get_rng_state()},
            "recent_losses": list(recent[-10:]),
            "step": step,
            "history": history,
            "config": cfg.to_dict(),
            "data": provenance,
            "code": code_version(),
            "schedule": {"shown": shown, "hidden": hidden, "seq_len": cfg.seq_len},
            "frames_seen": step * cfg.batch * cfg.seq_len,
            "convergence": convergence(history),
            "init": init_info,
            "prior": prior_info,
        }

    def checkpoint(is_best: bool = False) -> None:
        if rank == 0:
            p = payload()
            save_checkpoint(last_path, p)
            if is_best:
                save_checkpoint(best_path, p)
            _write_csv(csv_path, history)

    bar = None
    if cfg.progress and rank == 0 and step < target_steps:
        from tqdm import tqdm

        bar = tqdm(total=target_steps, initial=step, desc=f"train {cfg.arch}{'+stm' if cfg.stm else ''}", unit="step")
    t0 = time.perf_counter()
    frames_done, last_val, stopped, step_s = 0, {}, "steps", 0.0

    def batch_for(k: int) -> tuple[Batch, float]:
        """Step k's batch (this rank's share) and the share of its grid cells the loss scores."""
        keys = data.starts_for_step(k, cfg.batch, cfg.seq_len)[rank::world]
        b = make_batch(data.train_view, keys, cfg, shown, hidden, device)
        if cfg.crop is None:
            return b, 1.0
        # Crop offsets for the global batch from step k's own generator: a resume replays them, ranks agree.
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, int(k), 0xC209]))
        offsets = draw_offsets(rng, cfg.batch, geometry.shape, int(cfg.crop))[rank::world]
        b = crop_batch(b, offsets, int(cfg.crop), int(cfg.crop_margin))
        return b, scored_fraction(int(cfg.crop), geometry.shape, int(cfg.crop_margin), offsets)

    fresh = step == 0 and init is None  # neither resumed nor fine-tuned: the weights are the initial ones
    batches = Prefetcher(batch_for, step, target_steps, depth=cfg.prefetch)
    stop_request = StopRequest()
    try:
        while step < target_steps:
            t_step = time.perf_counter()
            b, cells = batches.get()
            if fresh and step == 0 and cfg.prior_init:
                prior_info = init_output_prior(model, b, distributed)
            loss = training_loss(train_model, b, cfg)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip if cfg.grad_clip > 0 else float("inf"))
            bad = torch.tensor([0.0 if (torch.isfinite(loss) and torch.isfinite(grad_norm)) else 1.0], device=device)
            if distributed:
                dist.all_reduce(bad)
            if bad.item() > 0:
                kept = f"the last good checkpoint ({last_path}, step {_saved_step(last_path)}) is kept" if last_path.exists() else "no checkpoint had been saved yet"
                raise TrainingDiverged(f"training stopped at step {step + 1}: the loss or its gradient is NaN or infinite; {kept}")
            optimizer.step()
            step += 1
            frames_done += cfg.batch * cfg.seq_len * cells  # with crops: scored cells / grid cells
            recent.append(float(loss.detach()))
            row = {"step": step, "train_loss": float(np.mean(recent[-10:])), "lr": cfg.learning_rate}
            is_best = False
            if step % cfg.val_every == 0 or step == target_steps:
                if rank == 0:
                    last_val = evaluate(net, data.val_view, val_starts, cfg, shown, hidden, device, static_sensor)
                    row.update(last_val)
                    score = validation_score(last_val)
                    if not math.isnan(score[0]) and better_validation(score, best):
                        best, is_best = score, True
                if distributed:
                    dist.barrier()
            elapsed = time.perf_counter() - t0
            row["frames_per_s"] = frames_done / elapsed if elapsed > 0 else float("nan")
            row["elapsed_s"] = elapsed
            dt = time.perf_counter() - t_step  # a validation step counts in full: the budget must hold the next one too
            step_s = dt if not step_s else max(dt, 0.9 * step_s + 0.1 * dt)
            out_of_time = _out_of_time(cfg, elapsed, step_s, distributed, device) or stop_request.asked(distributed, device)
            if "val_f1" in row or step % cfg.checkpoint_every == 0 or step == target_steps or out_of_time:
                history.append(row)
            if step % cfg.checkpoint_every == 0 or step == target_steps or is_best or out_of_time:
                checkpoint(is_best)
            if bar is not None:
                bar.update(1)
                post = {"loss": f"{row['train_loss']:.4f}"}
                if last_val:
                    post["val_f1"] = f"{last_val['val_f1']:.3f}"
                bar.set_postfix(post)
            if out_of_time and step < target_steps:
                stopped = "signal" if stop_request.signalled else "time budget"
                break
    finally:
        stop_request.restore()
        batches.close()
        stats = data.stats()
        data.close()
        if bar is not None:
            bar.close()
    if stopped == "steps" and step < cfg.steps:
        stopped = "stop_after"
    verdict = convergence(history)
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        # "steps": the steps the run took; the verdict itself reaches only to its last validation
        # ("validated_to"), which a run stopped by its budget between validations has passed.
        # The same rule on the dynamic cells, beside the verdict (which stays on all visible cells): a run
        # can be "converged" there while it still learns what moves.
        dynamic = convergence(history, "val_f1_dynamic_last") if any("val_f1_dynamic_last" in h for h in history) else None
        write_text(out_dir / "convergence.json", json.dumps({
            **verdict, **({"dynamic_cells": dynamic} if dynamic else {}), "steps": step, "validated_to": verdict["steps"], "stopped": stopped,
            "frames_seen": step * cfg.batch * cfg.seq_len, "data": data.describe(), "data_stats": stats}, indent=2) + "\n")
    if own_group:
        # Every rank waits for rank 0's last writes, then the group is torn down: a process that exits
        # with a live gloo group can abort ("terminate called without an active exception").
        dist.barrier()
        dist.destroy_process_group()
    return TrainResult(step, history, last_path if last_path.exists() else None, best_path if best_path.exists() else None,
                       stopped=stopped, convergence=verdict, frames_seen=step * cfg.batch * cfg.seq_len, data_stats=stats)


class StopRequest:
    """SIGTERM or Ctrl-C during training asks for a clean stop: the step in progress finishes, a
    checkpoint is saved and train() returns (``stopped="signal"``); a second signal stops at once."""

    def __init__(self):
        import signal
        import threading

        self.signalled = False
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        if self.signalled:  # asked twice: do not wait for the step
            self.restore()
            raise KeyboardInterrupt
        self.signalled = True

    def asked(self, distributed: bool, device) -> bool:
        if not distributed:
            return self.signalled
        flag = torch.tensor([1.0 if self.signalled else 0.0], device=device)
        dist.all_reduce(flag)
        return bool(flag.item() > 0)

    def restore(self) -> None:
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


def _out_of_time(cfg: TrainConfig, elapsed_s: float, step_s: float, distributed: bool, device) -> bool:
    """True when another step (at the recent step time, plus a validation's worth of margin) would
    overrun the time budget; all ranks agree."""
    if cfg.time_budget_s is None:
        return False
    out = elapsed_s + 2.0 * step_s > cfg.time_budget_s
    if distributed:
        flag = torch.tensor([1.0 if out else 0.0], device=device)
        dist.all_reduce(flag)
        out = bool(flag.item() > 0)
    return out


def _saved_step(path: Path):
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True)["step"])
    except Exception:  # only for a message
        return "?"


def plot_curves(csv_path, out_png) -> Path:
    """Training loss and validation F1 against optimiser steps, from ``metrics.csv``, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        raise ValueError(f"{csv_path} holds no metrics yet")
    step = [int(r["step"]) for r in rows]
    loss = [float(r["train_loss"]) for r in rows]
    vr = [(int(r["step"]), float(r["val_loss"]), float(r["val_f1"])) for r in rows if r.get("val_f1")]
    dyn = [(int(r["step"]), float(r["val_f1_dynamic"])) for r in rows if r.get("val_f1_dynamic")]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(step, loss, label="train")
    if vr:
        ax[0].plot([v[0] for v in vr], [v[1] for v in vr], label="validation")
        ax[1].plot([v[0] for v in vr], [v[2] for v in vr], color="C2", label="all visible cells")
    if dyn:
        ax[1].plot([v[0] for v in dyn], [v[1] for v in dyn], color="C3", label="dynamic cells")
        ax[1].legend()
    ax[0].set(xlabel="step", ylabel="masked BCE", title="loss")
    ax[0].legend()
    ax[1].set(xlabel="step", ylabel="F1 (blanked frames)", title="validation F1", ylim=(0, 1))
    fig.tight_layout()
    return save_figure(fig, out_png, dpi=120)
