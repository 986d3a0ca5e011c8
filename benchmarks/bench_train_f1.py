"""F1 after a fixed number of training frames: the reference training path against the fused ones.

    python benchmarks/bench_train_f1.py SEQUENCE [--frames 2400] [--arch gru3dilconv_48] [--crop 64] [--seeds 0,1]

Trains the same architecture from the same seed on the same sequence's training part for the same
number of training frames (with crops: scored cells / grid cells) with: the reference autograd path
in float32 (today's default), the fused path in float32 and in bf16 (what ``train --bf16`` runs),
and the fused bf16 path on random crops, once per ``--seeds`` seed; then prints each run's wall time, frames/s and validation F1 (blanked frames, held-out
last 20 % of the sequence, threshold 0.5).  A modest-scale check that the faster paths learn as well.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sequence", type=Path)
    ap.add_argument("--arch", default="gru3dilconv_48")
    ap.add_argument("--frames", type=int, default=2400, help="training frames per run")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--seq-len", type=int, default=20)
    ap.add_argument("--crop", type=int, default=64)
    ap.add_argument("--crop-margin", type=int, default=8)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", default="", help="comma-separated run names to do, exactly as printed (default all)")
    ap.add_argument("--seeds", default="0", help="comma-separated training seeds (initial weights and window sampler): one run of each per seed")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from deeptracking.crops import scored_fraction
    from deeptracking.config import TrainConfig
    from deeptracking.train import train
    from trackcmp.sequence import Sequence

    geom = Sequence(args.sequence).geometry
    full_steps = max(1, args.frames // (args.batch * args.seq_len))
    # crops: the same computed cells per step (more, smaller windows), and steps for the same scored frames
    crop_batch = max(1, round(args.batch * geom.rows * geom.cols / args.crop**2))
    interior = scored_fraction(args.crop, geom.shape, args.crop_margin, [(1, 1)])
    runs = {
        "reference float32": dict(fused=False, bf16=False),
        "fused float32": dict(fused=True, bf16=False),
        "fused bf16": dict(fused=True, bf16=True),
        f"fused bf16 crop {args.crop}": dict(fused=True, bf16=True, crop=args.crop, crop_margin=args.crop_margin, batch=crop_batch),
    }
    only = [s for s in args.only.split(",") if s]
    tmp = Path(tempfile.mkdtemp(prefix="bench_f1_"))
    print(f"{args.arch} on {args.sequence.name} ({geom.rows} x {geom.cols}), {args.frames} training frames per run, "
          f"windows of {args.seq_len} (10 shown / 10 blanked), lr {args.lr}, {args.threads} threads")
    seeds = [int(v) for v in args.seeds.split(",") if v.strip()]
    for i, (seed, (name, kw)) in enumerate((s, r) for s in seeds for r in runs.items()):
        if only and name not in only:
            continue
        kw = dict(kw)
        batch = kw.pop("batch", args.batch)
        steps = full_steps
        if "crop" in kw:  # scored fraction varies with where a crop lies; a lower bound from an interior crop
            steps = math.ceil(args.frames / (batch * args.seq_len * interior))
        cfg = TrainConfig(arch=args.arch, seq_len=args.seq_len, shown=10, hidden=10, batch=batch, steps=steps, lr=args.lr,
                          val_every=steps, checkpoint_every=steps, val_windows=16, progress=False, threads=args.threads, seed=seed, **kw)
        t = time.perf_counter()
        r = train(args.sequence, tmp / f"run{i}", cfg)
        wall = time.perf_counter() - t
        last = r.history[-1]
        frames = last["frames_per_s"] * last["elapsed_s"]
        print(f"  {name:<24} seed {seed} {steps:4d} steps x {batch:2d}: {frames:6.0f} frames in {wall:6.0f} s ({last['frames_per_s']:5.1f} frames/s "
              f"incl. data and validation)  val F1 {last['val_f1']:.4f}  val loss {last['val_loss']:.4f}", flush=True)


if __name__ == "__main__":
    main()
