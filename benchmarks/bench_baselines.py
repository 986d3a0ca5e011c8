"""Benchmark of the classical baseline: per-frame cost against the number of objects, and (when a
simulated sequence is available) MOTA / IDF1 and occupancy F1 per blanked frame.

    python benchmarks/bench_baselines.py                     # speed only
    python benchmarks/bench_baselines.py --sequence S.tcseq  # + accuracy on a sequence (test split)
    python benchmarks/bench_baselines.py --simulate           # + accuracy on fresh `trackcmp simulate` runs

Speed: a 101 x 101 grid at 0.2 m (the static default), N objects of 3 x 3 cells moving at constant
velocity (bouncing off the grid's edges) in front of a wall; every cell visible.  The figure is
the median wall time of ``step`` over 60 observed frames (after 10 warm-up frames) and over the
following 10 blanked frames.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from baselines import make_tracker  # noqa: E402
from trackcmp.geometry import GridGeometry  # noqa: E402


def synthetic_frames(n_objects: int, frames: int, geometry: GridGeometry, seed: int = 0) -> list[np.ndarray]:
    """Frames (2, rows, cols) of n 3x3-cell objects at constant velocity, bouncing in the grid, plus a wall."""
    rng = np.random.default_rng(seed)
    g = geometry
    pos = rng.uniform([2, 2], [g.rows - 10, g.cols - 3], size=(n_objects, 2))  # cells
    vel = rng.normal(0, 0.6, size=(n_objects, 2))  # cells per frame (0.6 cell = 1 m/s at 8 Hz)
    out = []
    for _ in range(frames):
        f = np.zeros((2,) + g.shape, np.uint8)
        f[0] = 1
        f[1, g.rows - 4, 5 : g.cols - 5] = 1  # a wall
        for k in range(n_objects):
            r, c = int(pos[k, 0]), int(pos[k, 1])
            f[1, r - 1 : r + 2, c - 1 : c + 2] = 1
        out.append(f)
        pos += vel
        for d, hi in ((0, g.rows - 10), (1, g.cols - 3)):
            low, high = pos[:, d] < 2, pos[:, d] > hi
            vel[low | high, d] *= -1
            pos[:, d] = np.clip(pos[:, d], 2, hi)
    return out


def time_steps(tracker_name: str, n_objects: int, geometry: GridGeometry, repeats: int = 3) -> tuple[float, float, int]:
    """(median observed-frame ms, median blanked-frame ms, tracks at the end of the shown frames)."""
    frames = synthetic_frames(n_objects, 70, geometry)
    observed, blanked, n_tracks = [], [], 0
    for rep in range(repeats):
        tr = make_tracker(tracker_name)
        tr.reset(geometry)
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            tr.step(f)
            dt = time.perf_counter() - t0
            if i >= 10:
                observed.append(dt)
        if hasattr(tr, "tracks"):
            n_tracks = len(tr.tracks())
        for _ in range(10):
            t0 = time.perf_counter()
            tr.step(None)
            blanked.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(observed)), 1e3 * float(np.median(blanked)), n_tracks


def speed(counts=(0, 10, 50, 100, 200), trackers=("kalman", "kalman-imm", "persistence", "static")) -> None:
    g = GridGeometry.static_default()
    print(f"speed: {g.describe()}; median ms per step (observed / blanked frames)")
    print(f"{'tracker':<12}" + "".join(f"{n:>16}" for n in counts))
    for name in trackers:
        cells = []
        for n in counts:
            if name == "kalman-imm" and n > 100:
                cells.append(f"{'-':>16}")
                continue
            o, b, k = time_steps(name, n, g, repeats=1 if name == "kalman-imm" else 3)
            cells.append(f"{o:>8.2f} /{b:>6.2f}")
        print(f"{name:<12}" + "".join(cells))


def accuracy(sequence_path: Path, config_path: Path | None = None) -> dict:
    from baselines.config import TrackerConfig
    from baselines.run import evaluate_sequence
    from trackcmp.sequence import Sequence

    seq = Sequence(sequence_path)
    config = TrackerConfig.from_json(config_path) if config_path else None
    report = evaluate_sequence(seq, config=config, split="test")
    print(json.dumps(report, indent=2))
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", type=Path, action="append", default=[], help="a .tcseq with truth/objects")
    ap.add_argument("--config", type=Path, help="tracker config JSON (e.g. from trackcmp track --tune)")
    ap.add_argument("--simulate", action="store_true", help="simulate intersection and driving sequences first")
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--no-speed", action="store_true")
    args = ap.parse_args()
    if not args.no_speed:
        speed()
    seqs = list(args.sequence)
    if args.simulate:
        tmp = Path(tempfile.mkdtemp(prefix="bench_baselines_"))
        for scene in ("intersection", "driving"):
            out = tmp / f"{scene}.tcseq"
            subprocess.run(
                ["trackcmp", "simulate", scene, "--frames", str(args.frames), "--seed", "1", "--out", str(out)], check=True
            )
            seqs.append(out)
    for s in seqs:
        print(f"\naccuracy on {s}:")
        accuracy(s, args.config)


if __name__ == "__main__":
    main()
