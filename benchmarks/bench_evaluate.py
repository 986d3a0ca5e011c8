"""Benchmark the shared evaluator: its own overhead, per-tracker cost, and `trackcmp compare`.

    python benchmarks/bench_evaluate.py [--frames 4800] [--repeats 3] [--skip-learned] [--compare]

1. Writes a 4,800-frame (10 minutes at 8 Hz) 101 x 101 sequence with ground truth and objects
   (moving rectangles behind an occluder; synthetic, so the figures are about cost, not accuracy).
2. Evaluator overhead: the wall time of evaluating a trivial tracker (returns a preallocated grid),
   self-supervised only and with the truth targets (median of --repeats runs).
3. Per-tracker times on the same sequence: every baseline that exists, and a DeepTracking filter
   (gru3dilconvbias_48; untrained weights when no checkpoint is shipped: the cost is the same)
   stepped one frame at a time and through its batched predict_windows.
4. With --compare: the wall time of `trackcmp compare` with its defaults (simulation included
   unless cached: the cache is cleared first).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from trackcmp.evaluation import EvaluationConfig, evaluate
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_DTYPE, Sequence, SequenceWriter


def make_sequence(path: Path, frames: int, seed: int = 0, surface: bool = True) -> Sequence:
    """Rectangles crossing a 101 x 101 grid at 0.5-2 m/s, a pillar casting a shadow; static sensor.

    surface: also store the visible-surface truth (each rectangle ray-traced alone) and an empty static
    map (format version 2), as the simulator does; without it the evaluator falls back to footprints."""
    from trackcmp.simulate.sensor import BeamCircle, PlanarScanner
    from trackcmp.simulate.surface import visible_surface
    from trackcmp.simulate.world import Shapes

    g = GridGeometry.static_default()
    rng = np.random.default_rng(seed)
    n_obj = 8
    pos = rng.uniform(-9, 9, (n_obj, 2))
    vel = rng.uniform(-2, 2, (n_obj, 2))
    size = rng.uniform(0.4, 2.0, (n_obj, 2))
    xs, ys = g.cell_centres()
    shadow = (xs > 2) & (np.abs(ys) < 0.3 * xs)  # a wedge behind a pillar ahead of the sensor
    scanner = PlanarScanner(BeamCircle(-np.pi, 2 * np.pi / 1440, 1440), 15.0)
    empty = np.zeros(g.shape, np.uint8)
    with SequenceWriter(path, g, frame_rate_hz=8.0, has_truth=True, has_objects=True, overwrite=True,
                        has_surface=surface, has_static=surface,
                        provenance={"made_by": "benchmarks/bench_evaluate.py", "seed": seed}) as w:
        for t in range(frames):
            pos += vel / 8.0
            out = np.abs(pos) > 9.5
            vel[out] *= -1
            truth = np.zeros(g.shape, np.uint8)
            objs = np.zeros(n_obj, OBJECT_DTYPE)
            for k in range(n_obj):
                inside = (np.abs(xs - pos[k, 0]) <= size[k, 0] / 2) & (np.abs(ys - pos[k, 1]) <= size[k, 1] / 2)
                truth[inside] = 1
            objs["id"] = np.arange(n_obj)
            objs["x"], objs["y"] = pos[:, 0], pos[:, 1]
            objs["length"], objs["width"] = size[:, 0], size[:, 1]
            vis = (~shadow).astype(np.uint8)
            extra = {}
            if surface:
                boxes = Shapes.boxes(pos[:, 0], pos[:, 1], np.zeros(n_obj), size[:, 0], size[:, 1], np.ones(n_obj))
                extra = {"surface": visible_surface(g, scanner, boxes, np.ones(n_obj, bool)), "static": empty}
            w.append(np.stack([vis, truth & vis]), t / 8.0, pose=(0.0, 0.0, 0.0), truth=truth, objects=objs, **extra)
    return Sequence(path)


class Trivial:
    """Returns a preallocated grid: measures the evaluator alone."""

    name = "trivial"

    def reset(self, geometry):
        self.out = np.zeros(geometry.shape, np.float32)

    def step(self, frame, egomotion=None):
        return self.out


class TruthBlind(Sequence):
    """The same sequence seen without its ground truth (self-supervised scoring only)."""

    @property
    def has_truth(self):
        return False

    @property
    def has_objects(self):
        return False

    def __init__(self, path):
        super().__init__(path)
        self._arrays.pop("surface", None)  # a benchmark's shortcut: no visible-surface truth either


def timed(seq, trackers, cfg):
    """Wall seconds and the results; the process CPU seconds go into res["timing"]["cpu_seconds"]
    (less affected than wall time when other work shares the machine)."""
    t0, c0 = time.perf_counter(), time.process_time()
    res, _ = evaluate(seq, trackers, cfg, progress=False)
    res["timing"]["cpu_seconds"] = time.process_time() - c0
    return time.perf_counter() - t0, res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=4800)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-learned", action="store_true")
    ap.add_argument("--skip-baselines", action="store_true")
    ap.add_argument("--learned-windows", type=int, default=None,
                    help="time the learned tracker on this many windows only (spread evenly) and scale to the full sequence")
    ap.add_argument("--torch-threads", type=int, default=None)
    ap.add_argument("--compare", action="store_true", help="also time `trackcmp compare` with defaults")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--footprint-only", action="store_true",
                    help="write the sequence without visible-surface truth and static map (the format-1 kind of sequence)")
    args = ap.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-eval-"))
    path = work / "bench.tcseq"
    t0 = time.perf_counter()
    if not (path / "meta.json").is_file():
        make_sequence(path, args.frames, surface=not args.footprint_only)
    print(f"sequence: {args.frames} frames of 101 x 101 at 8 Hz with truth and objects"
          f"{'' if args.footprint_only else ', visible-surface truth and static map'} ({time.perf_counter() - t0:.1f} s to write)")
    seq = Sequence(path)
    blind = TruthBlind(path)
    cfg = EvaluationConfig(bootstrap=1000)

    for label, s in (("self-supervised only", blind), ("with truth, occluded, per-class", seq)):
        times, cpus = [], []
        for _ in range(args.repeats):
            dt, res = timed(s, {"trivial": Trivial()}, cfg)
            times.append(dt)
            cpus.append(res["timing"]["cpu_seconds"])
        tm = res["timing"]
        print(f"evaluator overhead ({label}): median {statistics.median(times):.2f} s wall [{statistics.median(cpus):.2f} s CPU] over {args.repeats} runs "
              f"({res['protocol']['windows']} windows x {tm['frames_per_window']} frames; read {tm['read_seconds']:.2f} s, "
              f"targets {tm['prepare_seconds']:.2f} s, scoring {res['trackers']['trivial']['timing']['scoring_seconds']:.2f} s); "
              f"runs: {', '.join(f'{t:.2f}' for t in times)}")

    trackers = {}
    try:
        import baselines

        for name in baselines.TRACKER_NAMES:
            trackers[name] = baselines.make_tracker(name, None, frame_period_s=0.125)
    except ImportError:
        print("baselines: not installed")
    for name, tr in ({} if args.skip_baselines else trackers).items():
        dt, res = timed(seq, {name: tr}, cfg)
        t = res["trackers"][name]["timing"]
        f1 = res["trackers"][name]["metrics"]["visible"]["f1_mean"]
        dyn = res["trackers"][name]["metrics"].get("dynamic")
        print(f"{name}: {dt:.1f} s wall [{res['timing']['cpu_seconds']:.1f} s CPU] for {args.frames} frames ({t['ms_per_step']:.2f} ms per step in the tracker, "
              f"{t['scoring_seconds']:.2f} s scoring); F1 +1 {f1[10]:.3f}, +10 {f1[-1]:.3f}"
              + (f"; dynamic F1 +1 {dyn['f1_mean'][10]:.3f}" if dyn else ""))

    if not args.skip_learned:
        try:
            import torch

            from deeptracking.filter import DeepTrackingFilter
            from deeptracking.models import build_model
            from trackcmp.evaluation.registry import shipped_checkpoints

            torch.manual_seed(0)
            if args.torch_threads:
                torch.set_num_threads(args.torch_threads)
            ckpts = [p for p in shipped_checkpoints() if "worlds" in p.name]  # the static 101 x 101 model
            g = seq.geometry
            if ckpts:
                from deeptracking.filter import load_tracker

                make = lambda bf16=False: load_tracker(ckpts[0], bf16=bf16)  # noqa: E731
                what = f"checkpoint {ckpts[0].name}"
            else:
                make = lambda bf16=False: DeepTrackingFilter(build_model("gru3dilconvbias_48", g.shape), g, bf16=bf16)  # noqa: E731
                what = "gru3dilconvbias_48 with untrained weights (no checkpoint shipped; cost is the same)"
            print(f"torch threads: {torch.get_num_threads()}")
            for mode, batched, bf16 in (("step by step", "off", False), ("batched predict_windows", "on", False)):
                tr = make(bf16)
                c = EvaluationConfig(bootstrap=1000, batched=batched, max_windows=args.learned_windows)
                dt, res = timed(seq, {"learned": tr}, c)
                t = res["trackers"]["learned"]["timing"]
                scale = (args.frames // 20) / res["protocol"]["windows"]
                print(f"learned ({what}), {mode}: {dt:.1f} s wall [{res['timing']['cpu_seconds']:.1f} s CPU] for {res['protocol']['windows']} windows "
                      f"({t['steps']} frames; {t['ms_per_step']:.2f} ms per frame in the tracker, {t['scoring_seconds']:.2f} s scoring)"
                      + (f" -> {dt * scale:.0f} s scaled to {args.frames} frames" if scale != 1 else ""))
        except ImportError as e:
            print(f"learned trackers: not available ({e})")

    if args.compare:
        cache = work / "cache"
        shutil.rmtree(cache, ignore_errors=True)
        out = work / "compare-report"
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "trackcmp.cli", "compare", "--out", str(out), "--cache", str(cache), "--no-progress", "--overwrite"],
                              capture_output=True, text=True)
        dt = time.perf_counter() - t0
        print(done.stdout[-3000:])
        if done.returncode != 0:
            print(done.stderr[-2000:])
        print(f"trackcmp compare (defaults, simulation included): {dt:.1f} s wall, exit status {done.returncode}")
    if args.workdir is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
