"""Cost of a freshly generated varied world against a training step, measured in the same run.

Prints the median seconds to generate one world (draw, warm-up, ray casting, truth) of ``--frames``
frames, the median seconds of one training step (gru3dilconv_48, 101 x 101, batch 4 x 40 frames, one
thread, bf16 autocast by default) and the ratio: the share of a step that one new world per step,
or one per window (4 a step), would cost if it were not overlapped.

    python benchmarks/bench_worlds.py [--frames 40 120] [--worlds 6] [--steps 2] [--float32]
"""

from __future__ import annotations

import argparse
import statistics
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[40, 120])
    ap.add_argument("--worlds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--float32", action="store_true")
    args = ap.parse_args()

    import torch

    from deeptracking.data import world_arrays
    from deeptracking.models import build_model
    from deeptracking.recurrence import Unrolled
    from deeptracking.loss import masked_bce
    from trackcmp.geometry import GridGeometry
    from trackcmp.simulate.worlds import training_world_seed

    torch.set_num_threads(1)
    load0 = open("/proc/loadavg").read().split()[0]
    gen = {}
    for frames in args.frames:
        ts = []
        for i in range(args.worlds):
            t = time.perf_counter()
            world_arrays(training_world_seed(99, i), frames)
            ts.append(time.perf_counter() - t)
        gen[frames] = statistics.median(ts)
    g = GridGeometry.static_default()
    torch.manual_seed(0)
    net = Unrolled(build_model("gru3dilconv_48", g.shape), g)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    x = (torch.rand(4, 40, 2, *g.shape) > 0.5).float()
    y = (torch.rand(4, 40, *g.shape) > 0.9).float()
    w = torch.ones(4, 40, *g.shape)
    ts = []
    for _ in range(args.steps):
        t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=not args.float32):
            out = net(x, torch.zeros(4, 40, 3, dtype=torch.float64))
        loss = masked_bce(out, y, w).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        ts.append(time.perf_counter() - t)
    step = statistics.median(ts)
    load1 = open("/proc/loadavg").read().split()[0]
    print(f"load average {load0} -> {load1}; training step ({'float32' if args.float32 else 'bf16'}, 4 x 40 frames): {step:.2f} s")
    for frames, s in gen.items():
        print(f"world of {frames} frames: {s:.2f} s = {s / step:.1%} of a step; one per window (4 a step): {4 * s / step:.0%}")


if __name__ == "__main__":
    main()
