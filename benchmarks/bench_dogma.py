"""Speed of the dynamic occupancy grid tracker (baselines.dogma): median milliseconds per step.

    python benchmarks/bench_dogma.py [--particles 200000] [--objects 8] [--repeats 5] [--extent 20 --resolution 0.2]

The scene is :func:`bench_baselines.synthetic_frames`'s: a 101 x 101 grid at 0.2 m (the static
default), N objects of 3 x 3 cells moving at constant velocity in front of a wall, ray-traced from a
360 degree scanner at the centre.  Each repetition resets the tracker and steps it through 10 warm-up
frames, 40 observed frames and 10 blanked frames (the evaluator's windows blank 10); the figures are
the medians over all repetitions of the wall time (and of the thread's CPU time) of ``step``, observed
and blanked, with the median over repetitions of each repetition's own median.  The CPU model and its
SIMD flags and the load average are printed, as the machine is shared.  The issue's target: at most
20 ms a step at 101 x 101 with 2 x 10^5 particles on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines.dogma import DogmaTracker  # noqa: E402
from trackcmp.geometry import GridGeometry  # noqa: E402


def cpu_description() -> str:
    model, flags = platform.processor() or "unknown CPU", ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                have = set(line.split(":", 1)[1].split())
                flags = " ".join(f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl") if f in have)
    except OSError:
        pass
    return f"{model} ({os.cpu_count()} cores; SIMD: {flags or 'unknown'})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", type=int, default=200_000)
    ap.add_argument("--objects", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--extent", type=float, default=20.0, help="grid side, metres")
    ap.add_argument("--resolution", type=float, default=0.2, help="cell size, metres")
    args = ap.parse_args()
    from bench_baselines import synthetic_frames

    g = GridGeometry.centred(args.extent, args.resolution)
    warm, observed, blanked = 10, 40, 10
    frames = synthetic_frames(args.objects, warm + observed, g)
    tracker = DogmaTracker(particles=args.particles)
    wall = {"observed": [], "blanked": []}
    cpu = {"observed": [], "blanked": []}
    per_repeat = []
    for r in range(args.repeats):
        tracker.reset(g)
        mine = []
        for t in range(warm + observed + blanked):
            frame = frames[t] if t < warm + observed else None
            w0, c0 = time.perf_counter(), time.thread_time()
            tracker.step(frame)
            dw, dc = time.perf_counter() - w0, time.thread_time() - c0
            if t >= warm:
                kind = "observed" if frame is not None else "blanked"
                wall[kind].append(dw)
                cpu[kind].append(dc)
                mine.append(dw)
        per_repeat.append(float(np.median(mine)))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"dogma speed: {g.describe()}; {args.particles:,} particles; {args.objects} objects; {args.repeats} repeats")
    print(f"cpu: {cpu_description()}; load average {load:.1f}; numpy {np.__version__}")
    for kind in ("observed", "blanked"):
        print(f"  {kind:9s} median {1e3 * np.median(wall[kind]):6.2f} ms/step wall ({1e3 * np.median(cpu[kind]):6.2f} ms CPU), "
              f"{len(wall[kind])} steps")
    allw = wall["observed"] + wall["blanked"]
    print(f"  all       median {1e3 * np.median(allw):6.2f} ms/step wall; per repeat {', '.join(f'{1e3 * x:.2f}' for x in per_repeat)} ms")


if __name__ == "__main__":
    main()
