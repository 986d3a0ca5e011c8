"""Benchmark of the classical baseline: per-frame cost against the number of objects, and (when a
simulated sequence is available) MOTA / IDF1 and occupancy F1 per blanked frame.

    python benchmarks/bench_baselines.py                     # speed only
    python benchmarks/bench_baselines.py --sequence S.tcseq  # + accuracy on a sequence (test split)
    python benchmarks/bench_baselines.py --simulate           # + accuracy on fresh `trackcmp simulate` runs

Speed: a 101 x 101 grid at 0.2 m (the static default), N objects of 3 x 3 cells moving at constant
velocity (bouncing off the grid's edges) in front of a wall, ray-traced from a 360 degree scanner
at the centre (objects hide what is behind them).  The figure is the median wall time of ``step``
over 60 observed frames (after 10 warm-up frames) and over the following 10 blanked frames, pooled
over 3 repetitions.
"""

from __future__ import annotations

import argparse
import os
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
    """Ray-traced frames (2, rows, cols) of n 3x3-cell objects at constant velocity, bouncing in the grid, and a wall.

    A 360 degree scanner of 1440 beams at the grid centre sees the objects' near faces; what they
    hide is unobserved, as in real data.
    """
    from trackcmp.raytrace import ScanRaytracer, azimuth_bins

    rng = np.random.default_rng(seed)
    g = geometry
    tracer = ScanRaytracer(azimuth_bins(1440), g)
    pos = rng.uniform([2, 2], [g.rows - 10, g.cols - 3], size=(n_objects, 2))  # cells
    vel = rng.normal(0, 0.6, size=(n_objects, 2))  # cells per frame (0.6 cell = 1 m/s at 8 Hz)
    out = []
    for _ in range(frames):
        truth = np.zeros(g.shape, bool)
        truth[g.rows - 4, 5 : g.cols - 5] = True  # a wall
        for k in range(n_objects):
            r, c = int(pos[k, 0]), int(pos[k, 1])
            truth[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] = True
        truth[g.sensor_row, g.sensor_col] = False  # nothing sits on the sensor
        # Each beam returns from the first occupied cell it enters.
        hit = truth.ravel()[tracer.cell]
        ranges = np.full(tracer.angles.size, np.inf)
        np.minimum.at(ranges, tracer.beam[hit], tracer.t_entry[hit].astype(np.float64) + 0.02)
        out.append(tracer.trace(ranges, max_range_m=30.0))
        pos += vel
        for d, hi in ((0, g.rows - 10), (1, g.cols - 3)):
            low, high = pos[:, d] < 2, pos[:, d] > hi
            vel[low | high, d] *= -1
            pos[:, d] = np.clip(pos[:, d], 2, hi)
    return out


def time_steps(tracker_name: str, n_objects: int, geometry: GridGeometry, repeats: int = 3) -> dict:
    """Median per-step cost in ms (wall clock and this thread's CPU time), observed and blanked frames."""
    frames = synthetic_frames(n_objects, 70, geometry)
    wall = {"observed": [], "blanked": []}
    cpu = {"observed": [], "blanked": []}
    n_tracks = 0

    def timed(kind, fn):
        w0, c0 = time.perf_counter(), time.thread_time()
        fn()
        wall[kind].append(time.perf_counter() - w0)
        cpu[kind].append(time.thread_time() - c0)

    for _ in range(repeats):
        tr = make_tracker(tracker_name)
        tr.reset(geometry)
        for i, f in enumerate(frames):
            if i < 10:
                tr.step(f)
            else:
                timed("observed", lambda: tr.step(f))
        if hasattr(tr, "tracks"):
            n_tracks = len(tr.tracks())
        for _ in range(10):
            timed("blanked", lambda: tr.step(None))
    out = {f"{k}_wall_ms": 1e3 * float(np.median(v)) for k, v in wall.items()}
    out.update({f"{k}_cpu_ms": 1e3 * float(np.median(v)) for k, v in cpu.items()})
    out["tracks"] = n_tracks
    return out


def speed(counts=(0, 10, 50, 100, 200), trackers=("kalman", "kalman-imm", "persistence", "static")) -> None:
    g = GridGeometry.static_default()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"speed: {g.describe()}; ray-traced frames; load average {load:.1f} on {os.cpu_count()} cores")
    print("median ms per step, observed / blanked frames; wall clock [this thread's CPU time]")
    print(f"{'tracker':<12}" + "".join(f"{str(n) + ' objects':>28}" for n in counts))
    for name in trackers:
        cells, tracks = [], []
        for n in counts:
            if name == "kalman-imm" and n > 50:
                cells.append(f"{'-':>28}")
                continue
            r = time_steps(name, n, g, repeats=1 if name == "kalman-imm" else 3)
            cells.append(f"{r['observed_wall_ms']:6.2f} /{r['blanked_wall_ms']:6.2f} [{r['observed_cpu_ms']:5.2f} /{r['blanked_cpu_ms']:5.2f}]")
            tracks.append(r["tracks"])
        print(f"{name:<12}" + "".join(f"{c:>28}" for c in cells) + (f"   tracks at the end: {tracks}" if name.startswith("kalman") else ""))


def _row(label: str, f1: list[float]) -> str:
    return f"  {label:<22}" + " ".join(f"{v:5.3f}" for v in f1) + f"   mean {np.mean(f1):5.3f}"


def accuracy(sequence_path: Path, config_path: Path | None = None) -> dict:
    """Test-split figures: MOT of the Kalman tracker; F1 per blanked frame (10 shown / 10 blanked) of all trackers."""
    from baselines.config import TrackerConfig
    from baselines.run import evaluate_sequence
    from trackcmp.sequence import Sequence

    seq = Sequence(sequence_path)
    runs = {"default": evaluate_sequence(seq, split="test")}
    runs["imm"] = evaluate_sequence(seq, TrackerConfig(motion_model="imm"), split="test", references=())
    if config_path:
        runs["tuned"] = evaluate_sequence(seq, TrackerConfig.from_json(config_path), split="test", references=())
    start, stop = runs["default"]["frames"]
    print(f"test split frames {start}..{stop - 1}; MOT with all frames shown, centre distance <= 2 m:")
    for label, r in runs.items():
        if "mot" in r:
            m = r["mot"]
            print(
                f"  kalman ({label}): MOTA {m['mota']:.3f}  MOTP {m['motp']:.3f} m  IDF1 {m['idf1']:.3f}  "
                f"IDsw {m['num_switches']}  FP {m['num_false_positives']}  miss {m['num_misses']}  GT {m['num_objects']}"
            )
    for against in ("observed", "truth"):
        key = f"f1_vs_{against}"
        print(f"occupancy F1 per blanked frame 1..10 against the {'observed frame, visible cells' if against == 'observed' else 'unoccluded truth, all cells'}:")
        for label, r in runs.items():
            for name, e in r["occupancy"].items():
                if key in e:
                    print(_row(f"{name} ({label})" if name == "kalman" else name, e[key]))
    return runs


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
