"""What flushing subnormal floats to zero buys the learned trackers, on trained weights and real windows.

    python benchmarks/bench_denormals.py [--checkpoint MODEL.pt ...] [--rounds 5] [--threads 1]

For each checkpoint (default: the shipped ones in deeptracking/checkpoints/; a run's ``last.pt`` is
fine too), on one training batch of the data it was trained on (4 windows of 40 frames of the
varied static worlds, or of the drives for a moving-sensor model):

* the share (parts per million) of the hidden-state values, and of the gradients reaching the
  convolutions in backward, that are subnormal (below 1.18e-38, not zero) when nothing flushes them:
  what the CPU computes on through its slow microcode path (one subnormal lane slows a whole
  vector instruction, so a few ppm cost much);
* the training step (forward and backward of the masked BCE, no optimiser step, so every round does
  the same work) with flushing off and on, in turns, median of ``--rounds``; their ratio; and the loss
  and gradient norm both ways (flushing changes only values below 1e-38);
* the filter's step (:class:`deeptracking.filter.DeepTrackingFilter`, one frame at a time, the path
  ``trackcmp compare`` runs) over the batch's first window, off and on.

Random inputs and fresh weights (bench_deeptracking.py's training figures) hold no subnormals: a
trained network's saturated sigmoids do.  The development machine's two cores may be shared with
other jobs; say so when recording figures.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from deeptracking.accel import flush_denormals
from deeptracking.checkpoint import load_checkpoint, model_from_checkpoint
from deeptracking.data import WorldStreamConfig, open_training_data
from deeptracking.filter import DeepTrackingFilter
from deeptracking.recurrence import Unrolled
from deeptracking.batches import make_batch
from deeptracking.config import TrainConfig, resolve_schedule
from deeptracking.loss import training_loss

SMALLEST_NORMAL = torch.finfo(torch.float32).tiny  # 1.18e-38
SHIPPED = Path(__file__).resolve().parents[1] / "deeptracking" / "checkpoints"


def subnormal_share(model, inputs: torch.Tensor) -> float:
    """Share of hidden-state values (all layers, all frames) that are subnormal, flushing off
    (without the STM's warp: the states of a static sensor's run)."""
    from deeptracking.models import init_state

    flush_denormals(False)
    B, T = inputs.shape[:2]
    state = init_state(model, B, shape=tuple(inputs.shape[-2:]))
    sub = total = 0
    with torch.no_grad():
        for t in range(T):
            _, state = model.step(inputs[:, t], state)
            for h in state:
                a = h.abs()
                sub += int(((a > 0) & (a < SMALLEST_NORMAL)).sum())
                total += a.numel()
    return sub / total


def gradient_subnormal_share(net: Unrolled, model, batch, cfg: TrainConfig) -> float:
    """Share of the gradients reaching the convolutions' outputs in backward that are subnormal, flushing off."""
    flush_denormals(False)
    counts = [0, 0]

    def count(_module, _grad_in, grad_out):
        g = grad_out[0].abs()
        counts[0] += int(((g > 0) & (g < SMALLEST_NORMAL)).sum())
        counts[1] += g.numel()

    hooks = [m.register_full_backward_hook(count) for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    try:
        model.zero_grad(set_to_none=True)
        with warnings.catch_warnings():  # the first layer's inputs need no gradient: the hook sees its output's
            warnings.simplefilter("ignore", UserWarning)
            training_loss(net, batch, cfg).backward()
    finally:
        for h in hooks:
            h.remove()
    return counts[0] / max(counts[1], 1)


def train_step(net: Unrolled, model, batch, cfg: TrainConfig) -> tuple[float, float, float]:
    """(seconds, loss, gradient norm) of one forward and backward."""
    model.zero_grad(set_to_none=True)
    t = time.perf_counter()
    loss = training_loss(net, batch, cfg)
    loss.backward()
    seconds = time.perf_counter() - t
    norm = torch.sqrt(sum((p.grad.double() ** 2).sum() for p in model.parameters() if p.grad is not None))
    return seconds, float(loss.detach()), float(norm)


def filter_window(f: DeepTrackingFilter, frames: np.ndarray, shown: np.ndarray, egomotion: np.ndarray, flush: bool) -> float:
    """Seconds per filter step over one window (frames (T, 2, H, W); None, a blank, where not shown)."""
    flush_denormals(flush)
    f.reset()
    t = time.perf_counter()
    for k in range(len(frames)):
        f.step(frames[k] if shown[k] else None, egomotion[k] if f.stm else None)
    return (time.perf_counter() - t) / len(frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, action="append", help="a learned tracker or a run's last.pt (repeatable)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    paths = args.checkpoint or sorted(SHIPPED.glob("*.pt"))
    print(f"torch {torch.__version__}, {args.threads} thread(s), {args.rounds} rounds")
    print(f"{'checkpoint':44s} {'arch':20s} {'subnormal: states':>17s} {'gradients':>9s} {'train off':>9s} {'train on':>9s} {'ratio':>6s} "
          f"{'filter off':>10s} {'filter on':>9s} {'ratio':>6s}  loss off / on")
    for path in paths:
        ck = load_checkpoint(path, map_location="cpu")
        model, geometry, stm = model_from_checkpoint(ck)
        saved = ck.get("config", {})
        cfg = TrainConfig(arch=ck["architecture"], stm=stm, seq_len=40, batch=4, seed=int(saved.get("seed", 0)),
                          predictable_mask=saved.get("predictable_mask", "auto"))
        kind = "driving" if stm or "drive" in path.name else "static"
        data = open_training_data(WorldStreamConfig(world_frames=120, pool=4, uses_per_world=2, val_worlds=1, kind=kind), cfg.seed)
        if tuple(data.geometry.shape) != tuple(geometry.shape):
            print(f"{path.name}: its grid {geometry.shape} is not the {kind} worlds' {data.geometry.shape}; skipped")
            continue
        shown_n, hidden_n = resolve_schedule(cfg, data)
        data.prepare(cfg.seq_len, cfg.val_fraction)
        batch = make_batch(data.train_view, data.starts_for_step(int(ck.get("step", 0)), cfg.batch, cfg.seq_len),
                           cfg, shown_n, hidden_n, torch.device("cpu"))
        net = Unrolled(model, geometry, stm=stm)
        share = subnormal_share(model, batch.inputs)
        grad_share = gradient_subnormal_share(net, model, batch, cfg)
        times = {False: [], True: []}
        results = {}
        for _ in range(args.rounds):
            for flush in (False, True):
                flush_denormals(flush)
                s, loss, norm = train_step(net, model, batch, cfg)
                times[flush].append(s)
                results[flush] = (loss, norm)
        window = batch.inputs[0].numpy()  # (T, 2, H, W)
        shown, ego = ~batch.hidden_mask, batch.egomotion[0].numpy()
        filt = DeepTrackingFilter.from_checkpoint(path)
        ftimes = {False: [], True: []}
        for _ in range(max(1, args.rounds // 2)):
            for flush in (False, True):
                ftimes[flush].append(filter_window(filt, window, shown, ego, flush))
        flush_denormals(True)
        tr = {k: statistics.median(v) for k, v in times.items()}
        fl = {k: statistics.median(v) for k, v in ftimes.items()}
        print(f"{str(path)[-44:]:44s} {ck['architecture'] + ('+stm' if stm else ''):20s} {share * 1e6:13.1f} ppm {grad_share * 1e6:5.0f} ppm {tr[False]:8.2f}s "
              f"{tr[True]:8.2f}s {tr[False] / tr[True]:5.2f}x {fl[False] * 1e3:8.1f}ms {fl[True] * 1e3:7.1f}ms "
              f"{fl[False] / fl[True]:5.2f}x  {results[False][0]:.10f} / {results[True][0]:.10f} "
              f"(grad norm {results[False][1]:.6g} / {results[True][1]:.6g})")


if __name__ == "__main__":
    main()
