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

This module is the training loop; its parts are modules of their own: :mod:`.config` (what a run
depends on, :class:`TrainConfig`), :mod:`.batches` (windows into inputs, targets and loss masks),
:mod:`.loss` (the masked BCE, the soft-F1 term, the output prior), :mod:`.validation` (loss and F1
on the validation windows), :mod:`.curves` (metrics.csv and curves.png), :mod:`.history` (which
validation is the best).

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

import json
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import distributed as dist

from trackcmp.atomic import write_text
from trackcmp.geometry import GridGeometry

from .accel import flush_denormals, resolve_precision, reuse_freed_memory
from .batches import Batch, make_batch
from .checkpoint import code_version, load_checkpoint, save_checkpoint, weights_mismatch
from .config import TrainConfig, resolve_schedule
from .crops import check_croppable, crop_batch, draw_offsets, scored_fraction
from .curves import write_csv
from .data import Prefetcher, open_training_data
from .history import best_validation, better_validation, validation_score
from .loss import init_output_prior, training_loss
from .models import build_model, get_spec
from .recurrence import Unrolled
from .runcontrol import convergence, load_init, run_lock
from .validation import evaluate


class TrainingDiverged(RuntimeError):
    """The loss (or gradient) became NaN or infinite; the last good checkpoint was kept."""


@dataclass
class TrainResult:
    step: int
    history: list[dict] = field(default_factory=list)
    checkpoint: Path | None = None
    best_checkpoint: Path | None = None
    stopped: str = "steps"  # "steps" (all done), "stop_after", "time budget" or "signal" (SIGTERM / Ctrl-C)
    signal: int | None = None  # the signal that stopped it (stopped == "signal"), so a command can exit 128 + it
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
    Turns on flushing of subnormal floats for the process (:func:`deeptracking.accel.flush_denormals`)
    and the reuse of freed heap memory (:func:`deeptracking.accel.reuse_freed_memory`).
    Raises :class:`deeptracking.runcontrol.RunInUse` while another run trains into ``out_dir``.
    """
    _, rank, _ = _dist_env()
    with run_lock(out_dir, enabled=rank == 0):  # before last.pt is read: two runs must not interleave
        return _train(sequence_path, out_dir, cfg, resume, stop_after, init)


def _train(sequence_path, out_dir, cfg: TrainConfig, resume: bool, stop_after: int | None, init) -> TrainResult:
    cfg.validate()
    flush_denormals()  # subnormal gradients made a training step 1.7-4.7x slower on x86 (accel.py)
    reuse_freed_memory()  # no fresh zero pages for every map of every step (accel.py)
    ranks, cfg = _Ranks.start(cfg)
    data, shown, hidden, static_sensor = _open_data(sequence_path, cfg)
    run = _Run(cfg, data, Path(out_dir), ranks, shown, hidden, static_sensor)
    run.resume_or_start(resume, init)
    run.target_steps = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    stopped, stats = run.optimise(fresh=run.step == 0 and init is None)  # fresh: neither resumed nor fine-tuned
    if stopped == "steps" and run.step < cfg.steps:
        stopped = "stop_after"
    verdict = convergence(run.history)
    if ranks.rank == 0:
        run.write_convergence(verdict, stopped, stats)
    ranks.finish()
    last_path, best_path = run.last_path, run.best_path
    return TrainResult(run.step, run.history, last_path if last_path.exists() else None, best_path if best_path.exists() else None,
                       stopped=stopped, signal=run.stop_signal if stopped == "signal" else None, convergence=verdict, frames_seen=run.step * cfg.batch * cfg.seq_len, data_stats=stats)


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


@dataclass
class _Ranks:
    """This process's place in the run: its rank among ``world`` processes and its device."""

    world: int
    rank: int
    device: torch.device
    own_group: bool  # the process group is this run's, to tear down at its end

    @property
    def distributed(self) -> bool:
        return self.world > 1

    @classmethod
    def start(cls, cfg: TrainConfig) -> tuple["_Ranks", TrainConfig]:
        """The ranks and device of a run (the process group started where it is the run's own), and
        ``cfg`` as the run will record it (bf16 off where the hardware has none; ``fused`` resolved)."""
        world, rank, local_rank = _dist_env()
        distributed = world > 1
        device = resolve_device(cfg.device, local_rank)
        bf16 = resolve_precision(cfg.bf16, device)  # "auto": bf16 where native; True: float32 (warned) where emulated
        if bf16 != cfg.bf16:
            cfg = replace(cfg, bf16=bf16)  # what the run does is what its checkpoints record
        cfg = replace(cfg, fused=cfg.use_fused)  # the default (None: fused where bf16) as this run resolves it
        own_group = distributed and not dist.is_initialized()
        if own_group:
            dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            torch.cuda.set_device(device)
        if cfg.threads:
            torch.set_num_threads(int(cfg.threads))
        if cfg.batch % world != 0:
            raise ValueError(f"the global batch ({cfg.batch}) must be a multiple of the number of processes ({world})")
        return cls(world, rank, device, own_group), cfg

    def finish(self) -> None:
        if self.own_group:
            # Every rank waits for rank 0's last writes, then the group is torn down: a process that exits
            # with a live gloo group can abort ("terminate called without an active exception").
            dist.barrier()
            dist.destroy_process_group()


# ------------------------------------------------------------------------------------------------
# The run


def _open_data(sequence_path, cfg: TrainConfig):
    """(the training data, prepared; shown and hidden frames of its schedule; whether its sensor stands still)."""
    data = open_training_data(sequence_path, cfg.seed)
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
    return data, shown, hidden, static_sensor


def _make_optimizer(cfg: TrainConfig, params):
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.learning_rate)
    return torch.optim.Adagrad(params, lr=cfg.learning_rate)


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


class _Run:
    """One training run: its model, optimiser, step and history (what a checkpoint holds), and the
    steps of the algorithm: start or resume, optimise step by step (validating and checkpointing on
    the way), and write the verdict."""

    def __init__(self, cfg: TrainConfig, data, out_dir: Path, ranks: _Ranks, shown: int, hidden: int, static_sensor: bool):
        self.cfg, self.data, self.out_dir, self.ranks = cfg, data, out_dir, ranks
        self.shown, self.hidden, self.static_sensor = shown, hidden, static_sensor
        self.geometry: GridGeometry = data.geometry
        self.last_path, self.best_path, self.csv_path = out_dir / "last.pt", out_dir / "best.pt", out_dir / "metrics.csv"
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg.arch, self.geometry.shape).to(ranks.device)
        self.net = Unrolled(self.model, self.geometry, stm=cfg.stm, fused=cfg.use_fused, compiled=cfg.compile)
        if cfg.crop is not None:
            check_croppable(get_spec(cfg.arch), self.geometry.shape, int(cfg.crop), int(cfg.crop_margin), cfg.stm)
        self.optimizer = _make_optimizer(cfg, self.model.parameters())
        self.step, self.history, self.recent = 0, [], []
        self.best = (-1.0, math.inf)  # (validation F1, validation loss) of best.pt: a higher F1 wins, a tie goes to the lower loss
        self.init_info = self.prior_info = None
        self.target_steps = cfg.steps
        self.stop_signal: int | None = None

    # -- starting ----------------------------------------------------------------------------
    def resume_or_start(self, resume: bool, init) -> None:
        """Continue from last.pt (``resume``, where there is one: the same configuration and data), or
        start afresh (refusing to replace an earlier run), from ``init``'s weights where given."""
        if resume and self.last_path.is_file():
            self._resume()
        elif resume:
            pass  # nothing to resume: start afresh
        elif self.last_path.exists():
            raise FileExistsError(f"{self.last_path} exists; pass --resume to continue that run or choose another --out")
        if init is not None and self.step == 0:
            self.init_info = load_init(self.model, init, self.cfg.arch, self.geometry)
        self.train_model = self.net
        if self.ranks.distributed:
            device = self.ranks.device
            self.train_model = torch.nn.parallel.DistributedDataParallel(self.net, device_ids=[device.index] if device.type == "cuda" else None)
        self.provenance = {**self.data.provenance(), "schedule": {"shown": self.shown, "hidden": self.hidden}}
        self.val_starts = self.data.val_starts(self.cfg.seq_len, self.cfg.val_windows)

    def _resume(self) -> None:
        cfg, data, last_path = self.cfg, self.data, self.last_path
        ck = load_checkpoint(last_path, map_location=self.ranks.device)
        saved = TrainConfig.from_dict(ck["config"])
        for key in ("arch", "stm", "seq_len", "batch", "seed", "optimizer", "crop", "crop_margin"):
            if getattr(saved, key) != getattr(cfg, key):
                raise ValueError(f"cannot resume {last_path}: it was trained with {key}={getattr(saved, key)!r}, now {getattr(cfg, key)!r}")
        if ck["geometry"] != self.geometry.to_dict():
            raise ValueError(f"cannot resume {last_path}: its grid {ck['geometry']} differs from the sequence's {self.geometry.to_dict()}")
        saved_data = ck.get("data", {})
        same = saved_data.get("fingerprint") == data.fingerprint() or data.matches(saved_data.get("sources"))
        if "fingerprint" not in saved_data and len(data.sources) == 1:  # a run begun before deeptracking.data
            same = saved_data.get("meta_sha256") == data.provenance().get("meta_sha256")
        if not same:
            was = ck.get("data", {}).get("sequence") or ck.get("data", {}).get("sources")
            raise ValueError(f"cannot resume {last_path}: it was trained on another sequence or data source ({was})")
        try:
            self.model.load_state_dict(ck["model"])
        except (RuntimeError, KeyError, ValueError) as e:
            raise ValueError(f"cannot resume {last_path}: its weights do not fit {cfg.arch}: {weights_mismatch(e)}") from None
        self.optimizer.load_state_dict(ck["optimizer"])
        torch.set_rng_state(ck["rng"]["torch"].cpu())
        self.init_info, self.prior_info = ck.get("init"), ck.get("prior")
        self.step, self.history = int(ck["step"]), list(ck["history"])
        self.recent = list(ck.get("recent_losses", []))
        self.best = _best_of(self.history, self.best_path)

    # -- checkpoints -------------------------------------------------------------------------
    def payload(self) -> dict:
        cfg, step = self.cfg, self.step
        return {
            "architecture": cfg.arch,
            "stm": cfg.stm,
            "geometry": self.geometry.to_dict(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": {"sampler": {"scheme": "per-step", "seed": cfg.seed, "next_step": step}, "torch": torch.get_rng_state()},
            "recent_losses": list(self.recent[-10:]),
            "step": step,
            "history": self.history,
            "config": cfg.to_dict(),
            "data": self.provenance,
            "code": code_version(),
            "schedule": {"shown": self.shown, "hidden": self.hidden, "seq_len": cfg.seq_len},
            "frames_seen": step * cfg.batch * cfg.seq_len,
            "convergence": convergence(self.history),
            "init": self.init_info,
            "prior": self.prior_info,
        }

    def checkpoint(self, is_best: bool = False) -> None:
        if self.ranks.rank == 0:
            p = self.payload()
            save_checkpoint(self.last_path, p)
            if is_best:
                save_checkpoint(self.best_path, p)
            write_csv(self.csv_path, self.history)

    # -- optimising --------------------------------------------------------------------------
    def batch_for(self, k: int) -> tuple[Batch, float]:
        """Step k's batch (this rank's share) and the share of its grid cells the loss scores."""
        cfg, rank, world = self.cfg, self.ranks.rank, self.ranks.world
        keys = self.data.starts_for_step(k, cfg.batch, cfg.seq_len)[rank::world]
        b = make_batch(self.data.train_view, keys, cfg, self.shown, self.hidden, self.ranks.device)
        if cfg.crop is None:
            return b, 1.0
        # Crop offsets for the global batch from step k's own generator: a resume replays them, ranks agree.
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, int(k), 0xC209]))
        offsets = draw_offsets(rng, cfg.batch, self.geometry.shape, int(cfg.crop))[rank::world]
        b = crop_batch(b, offsets, int(cfg.crop), int(cfg.crop_margin))
        return b, scored_fraction(int(cfg.crop), self.geometry.shape, int(cfg.crop_margin), offsets)

    def optimise(self, fresh: bool) -> tuple[str, dict]:
        """Step until ``target_steps``, the time budget or a signal; (why it stopped, the data's stats)."""
        cfg = self.cfg
        bar = None
        if cfg.progress and self.ranks.rank == 0 and self.step < self.target_steps:
            bar = TrainingBar(cfg, self.step, self.target_steps)
        self.t0 = time.perf_counter()
        self.frames_done, self.last_val, stopped, self.step_s = 0, {}, "steps", 0.0
        batches = Prefetcher(self.batch_for, self.step, self.target_steps, depth=cfg.prefetch)
        stop_request = StopRequest()
        try:
            while self.step < self.target_steps:
                t_step = time.perf_counter()
                b, cells = batches.get()
                if fresh and self.step == 0 and cfg.prior_init:
                    self.prior_info = init_output_prior(self.model, b, self.ranks.distributed)
                loss = self._descend(b)
                row, is_best = self._record(loss, cells)
                out_of_time = self._time_check(row, t_step, stop_request)
                self._keep(row, is_best, out_of_time)
                if bar is not None:
                    bar.advance(self.step, row, self.last_val)
                if out_of_time and self.step < self.target_steps:
                    stopped = "signal" if stop_request.signalled else "time budget"
                    self.stop_signal = stop_request.signum
                    break
        finally:
            stop_request.restore()
            batches.close()
            stats = self.data.stats()
            self.data.close()
            if bar is not None:
                bar.close()
        return stopped, stats

    def _descend(self, b: Batch) -> torch.Tensor:
        """One optimiser step on batch ``b`` (the gradient clipped); TrainingDiverged on a NaN or infinite loss or gradient."""
        cfg, model = self.cfg, self.model
        loss = training_loss(self.train_model, b, cfg)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip if cfg.grad_clip > 0 else float("inf"))
        bad = torch.tensor([0.0 if (torch.isfinite(loss) and torch.isfinite(grad_norm)) else 1.0], device=self.ranks.device)
        if self.ranks.distributed:
            dist.all_reduce(bad)
        if bad.item() > 0:
            last_path = self.last_path
            kept = f"the last good checkpoint ({last_path}, step {_saved_step(last_path)}) is kept" if last_path.exists() else "no checkpoint had been saved yet"
            raise TrainingDiverged(f"training stopped at step {self.step + 1}: the loss or its gradient is NaN or infinite; {kept}")
        self.optimizer.step()
        return loss

    def _record(self, loss: torch.Tensor, cells: float) -> tuple[dict, bool]:
        """Count the step and its loss; validate when due (rank 0); (the step's row, whether it is the best yet)."""
        cfg = self.cfg
        self.step += 1
        self.frames_done += cfg.batch * cfg.seq_len * cells  # with crops: scored cells / grid cells
        self.recent.append(float(loss.detach()))
        row = {"step": self.step, "train_loss": float(np.mean(self.recent[-10:])), "lr": cfg.learning_rate}
        is_best = False
        if self.step % cfg.val_every == 0 or self.step == self.target_steps:
            if self.ranks.rank == 0:
                self.last_val = evaluate(self.net, self.data.val_view, self.val_starts, cfg, self.shown, self.hidden,
                                         self.ranks.device, self.static_sensor)
                row.update(self.last_val)
                score = validation_score(self.last_val)
                if not math.isnan(score[0]) and better_validation(score, self.best):
                    self.best, is_best = score, True
            if self.ranks.distributed:
                dist.barrier()
        return row, is_best

    def _time_check(self, row: dict, t_step: float, stop_request: "StopRequest") -> bool:
        """Note the throughput in ``row``; whether the run must stop now (its time budget, or a signal)."""
        elapsed = time.perf_counter() - self.t0
        row["frames_per_s"] = self.frames_done / elapsed if elapsed > 0 else float("nan")
        row["elapsed_s"] = elapsed
        dt = time.perf_counter() - t_step  # a validation step counts in full: the budget must hold the next one too
        self.step_s = dt if not self.step_s else max(dt, 0.9 * self.step_s + 0.1 * dt)
        distributed, device = self.ranks.distributed, self.ranks.device
        return _out_of_time(self.cfg, elapsed, self.step_s, distributed, device) or stop_request.asked(distributed, device)

    def _keep(self, row: dict, is_best: bool, out_of_time: bool) -> None:
        """Keep the step's row in the history and save a checkpoint where due."""
        step, cfg = self.step, self.cfg
        if "val_f1" in row or step % cfg.checkpoint_every == 0 or step == self.target_steps or out_of_time:
            self.history.append(row)
        if step % cfg.checkpoint_every == 0 or step == self.target_steps or is_best or out_of_time:
            self.checkpoint(is_best)

    # -- the end -----------------------------------------------------------------------------
    def write_convergence(self, verdict: dict, stopped: str, stats: dict) -> None:
        """convergence.json: the verdict, on all visible cells and on the dynamic cells."""
        cfg, step, history = self.cfg, self.step, self.history
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # "steps": the steps the run took; the verdict itself reaches only to its last validation
        # ("validated_to"), which a run stopped by its budget between validations has passed.
        # The same rule on the dynamic cells, beside the verdict (which stays on all visible cells): a run
        # can be "converged" there while it still learns what moves.
        dynamic = convergence(history, "val_f1_dynamic_last") if any("val_f1_dynamic_last" in h for h in history) else None
        write_text(self.out_dir / "convergence.json", json.dumps({
            **verdict, **({"dynamic_cells": dynamic} if dynamic else {}), "steps": step, "validated_to": verdict["steps"], "stopped": stopped,
            "frames_seen": step * cfg.batch * cfg.seq_len, "data": self.data.describe(), "data_stats": stats}, indent=2) + "\n")


class StopRequest:
    """SIGTERM or Ctrl-C during training asks for a clean stop: the step in progress finishes, a
    checkpoint is saved and train() returns (``stopped="signal"``); a second signal stops at once."""

    def __init__(self):
        import signal
        import threading

        self.signalled = False
        self.signum: int | None = None
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        if self.signalled:  # asked twice: do not wait for the step
            self.restore()
            raise KeyboardInterrupt
        self.signalled, self.signum = True, int(signum)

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


class TrainingBar:
    """The training's progress bar, counting what ends the run: with a time budget, the seconds of it
    (elapsed / budget) and the steps done beside them (the step limit, 100,000 by default, would give
    an ETA of days); without one, the steps."""

    def __init__(self, cfg: TrainConfig, step: int, target_steps: int, file=None):
        from tqdm import tqdm

        name = f"train {cfg.arch}{'+stm' if cfg.stm else ''}"
        self.budget = cfg.time_budget_s
        self.t0 = time.perf_counter()
        if self.budget:
            self.bar = tqdm(total=round(float(self.budget)), desc=f"{name}, time budget", unit="s", file=file,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s{postfix}")
        else:
            self.bar = tqdm(total=target_steps, initial=step, desc=f"{name}, steps", unit="step", file=file)
        self.step0 = step

    def advance(self, step: int, row: dict, last_val: dict) -> None:
        post = {"loss": f"{row['train_loss']:.4f}"}
        if last_val:
            post["val_f1"] = f"{last_val['val_f1']:.3f}"
        if self.budget:
            post = {"step": str(step), **post}
            self.bar.n = min(time.perf_counter() - self.t0, float(self.bar.total))
        else:
            self.bar.n = step
        self.bar.set_postfix(post)  # refreshes the bar

    def close(self) -> None:
        self.bar.close()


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
