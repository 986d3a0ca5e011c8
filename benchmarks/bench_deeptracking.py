"""Speed of the learned trackers on this CPU: one filter step, its floor, bf16, training throughput.

    python benchmarks/bench_deeptracking.py [--threads 2] [--rounds 5] [--steps 200]

Prints, for gru3dilconvbias_48 at 101 x 101, batch 1:

* the step time (median over rounds of the per-round median; the variants step in turn) of: the plain eager model
  (NCHW), eager channels-last, the fast path of the filter (:mod:`deeptracking.fast`) in float32
  (with its fused C kernels, and its earlier forms: elementwise work in torch ops, and concatenating
  inputs and states), the fast path in bfloat16, and the filter's full ``step`` (numpy in, probabilities out);
* a large float32 matmul measured in the same run (GFLOP/s), the step's FLOPs, the floor
  FLOPs / matmul rate, and the ratio of the fast float32 step to that floor;
* F1 (threshold 0.5, visible cells of blanked frames) of float32 vs bfloat16 streaming on a toy
  disc sequence after a short training (or on ``--checkpoint`` / ``--sequence``);
* training throughput in frames/s (batch 4 x 20-frame windows, full BPTT) in float32 and bf16
  autocast.

The development machine's two cores are shared with other jobs; say so when recording figures.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def conv_flops(model, shape) -> float:
    """FLOPs (2 x multiply-adds) of one step's convolutions at grid ``shape``."""
    H, W = shape
    total = 0
    for m in model.modules():
        if isinstance(m, torch.nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1]
            total += 2 * m.in_channels * m.out_channels * k * H * W
    return float(total)


def matmul_gflops(n: int = 2048, reps: int = 15) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        ts.append(time.perf_counter() - t)
    return 2 * n**3 / min(ts) / 1e9  # best: the rate the cores reach when not disturbed


def time_steps_interleaved(variants: dict, steps: int, block: int = 20) -> dict:
    """Median seconds per step of each variant, run in turns of ``block`` steps (a turn of each,
    then the next), so that a burst of load from elsewhere on the machine hits every variant alike
    while each turn still runs with its own weights and buffers warm in the cache."""
    states = {name: mk() for name, (fn, mk, x) in variants.items()}
    ts = {name: [] for name in variants}
    with torch.inference_mode():
        for _ in range(max(1, steps // block)):
            for name, (fn, mk, x) in variants.items():
                for i in range(block):
                    t = time.perf_counter()
                    _, states[name] = fn(x, states[name])
                    if i >= 2:  # the first steps of a turn refill the cache
                        ts[name].append(time.perf_counter() - t)
    return {name: statistics.median(v) for name, v in ts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--train-steps", type=int, default=60, help="short training for the bf16 F1 check")
    ap.add_argument("--throughput-steps", type=int, default=3)
    ap.add_argument("--checkpoint", type=Path, default=None)
    ap.add_argument("--sequence", type=Path, default=None)
    ap.add_argument("--only-step", action="store_true", help="step times only (no F1 check, no training throughput)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from deeptracking.fast import FastGRUStep
    from deeptracking.filter import DeepTrackingFilter
    from deeptracking.models import build_model, init_state
    from trackcmp.geometry import GridGeometry

    geom = GridGeometry.static_default()
    torch.manual_seed(0)
    model = build_model("gru3dilconvbias_48", geom.shape).eval()
    with torch.no_grad():  # non-zero static memory so that its additions are not optimised away
        for n, p in model.named_parameters():
            if n.endswith("_map"):
                p.normal_(0, 0.1)
    cl = torch.channels_last
    rng = np.random.default_rng(0)
    frame = (rng.random((2, 101, 101)) < 0.3).astype(np.uint8)
    frame[1] &= frame[0]
    x_nchw = torch.from_numpy(frame[None].astype(np.float32))
    x_cl = x_nchw.contiguous(memory_format=cl)
    model_cl = build_model("gru3dilconvbias_48", geom.shape).eval()
    model_cl.load_state_dict(model.state_dict())
    model_cl = model_cl.to(memory_format=cl)
    fast32 = FastGRUStep(model_cl)  # with the fused C kernels where they build
    fast32_torch = FastGRUStep(model_cl, kernels=False)
    if fast32.kernels is None:
        from deeptracking import ckernels

        print(f"C kernels unavailable ({ckernels.unavailable_reason()}): 'fast float32' is the torch path")
    fast16 = FastGRUStep(model_cl, dtype=torch.bfloat16)
    filt = DeepTrackingFilter(model_cl, geom)

    def filter_step(x, st):
        return filt.step(frame), st

    variants = {
        "eager NCHW": (model.step, lambda: init_state(model, 1), x_nchw),
        "eager channels-last": (model_cl.step, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast float32, concat": (fast32._step_concat, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast float32, torch ew": (fast32_torch, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast float32": (fast32, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast bfloat16": (fast16, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "filter.step float32": (filter_step, lambda: (filt.reset(geom), None)[1], None),
    }
    per = {k: [] for k in variants}
    rates = []
    for _ in range(args.rounds):
        rates.append(matmul_gflops())
        for name, t in time_steps_interleaved(variants, args.steps).items():
            per[name].append(t)
    flops = conv_flops(model, geom.shape)
    rate = max(rates)
    floor_ms = flops / (rate * 1e9) * 1e3
    print(f"threads {args.threads}; rounds {args.rounds} x {args.steps} steps; gru3dilconvbias_48 at 101 x 101, batch 1")
    print(f"float32 matmul 2048^3: best {rate:.0f} GFLOP/s (rounds: {', '.join(f'{r:.0f}' for r in rates)})")
    print(f"step FLOPs {flops / 1e9:.3f} GFLOP -> floor {floor_ms:.2f} ms")
    for name, ts in per.items():
        med = statistics.median(ts) * 1e3
        print(f"  {name:<22} median {med:6.2f} ms  best round {min(ts) * 1e3:6.2f} ms  ratio to floor {med / floor_ms:4.2f}")

    if args.only_step:
        return

    # bf16 vs float32 F1, streaming the filter over blanked frames
    from deeptracking.synthetic import write_discs_sequence
    from deeptracking.train import TrainConfig, train
    from trackcmp.metrics import batch_confusion, f1_from_counts
    from trackcmp.sequence import Sequence

    tmp = Path(tempfile.mkdtemp(prefix="bench_dt_"))
    seq_path = args.sequence or write_discs_sequence(tmp / "discs.tcseq", geom, frames=240, discs=8, radius_m=1.0, speed_mps=3.0, seed=3)
    if args.checkpoint is None:
        cfg = TrainConfig(arch="gru3dilconvbias_48", seq_len=20, shown=10, hidden=10, batch=2, steps=args.train_steps,
                          lr=3e-3, val_every=10**6, checkpoint_every=10**6, progress=False)
        t = time.perf_counter()
        train(seq_path, tmp / "run", cfg)
        print(f"short training for the bf16 check: {args.train_steps} steps in {time.perf_counter() - t:.0f} s")
        ckpt = tmp / "run" / "last.pt"
    else:
        ckpt = args.checkpoint
    seq = Sequence(seq_path)
    f1 = {}
    for bf16 in (False, True):
        tr = DeepTrackingFilter.from_checkpoint(ckpt, bf16=bf16)
        counts = np.zeros(4, np.int64)
        for s in range(0, seq.frames - 20 + 1, 20):
            w = seq.window(s, 20)
            tr.reset(seq.geometry)
            for t in range(20):
                p = tr.step(w.grids[t] if t < 10 else None, w.egomotion[t])
                if t >= 10:
                    counts += batch_confusion(p, w.grids[t, 1], w.grids[t, 0])
        f1[bf16] = float(f1_from_counts(counts))
    print(f"F1 on blanked frames: float32 {f1[False]:.4f}  bfloat16 {f1[True]:.4f}  difference {abs(f1[True] - f1[False]):.4f}")

    # training throughput
    from deeptracking.recurrence import Unrolled
    from deeptracking.train import make_batch, masked_bce

    for bf16 in (False, True):
        torch.manual_seed(0)
        net = Unrolled(build_model("gru3dilconvbias_48", geom.shape), geom)
        opt = torch.optim.Adam(net.parameters(), 1e-3)
        cfg = TrainConfig(seq_len=20, shown=10, hidden=10, batch=4)
        b = make_batch(seq, [0, 20, 40, 60], cfg, 10, 10, torch.device("cpu"))
        ts = []
        for i in range(args.throughput_steps + 1):
            t = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                logits = net(b.inputs)
            loss = masked_bce(logits, b.target, b.weight).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            ts.append(time.perf_counter() - t)
        s = statistics.median(ts[1:])
        print(f"training {'bf16 autocast' if bf16 else 'float32'}: {s:.2f} s per batch of 4 x 20 frames = {80 / s:.0f} frames/s")


if __name__ == "__main__":
    main()
