"""Simulator speed and scene statistics: ``python benchmarks/bench_simulate.py [--quick]``.

Speed (median of several runs, frames per second):
* intersection, 2D laser (1081 beams) -> 101 x 101 grid + truth + objects: the frame loop in memory,
  and ``simulate()`` end to end writing a default-length (2400-frame) sequence with raw scans
  (set-up and the 60 s warm-up included);
* driving, 32 x 1024-ray 3D cloud -> height band -> 91 x 91 grid + truth + objects: the same two,
  the written sequence storing the clouds.
Targets (issue 2): intersection >= 200 frames/s, driving >= 10 frames/s.

Scene statistics of the default scenarios: objects in the grid per frame by class, the ego's speed
and turns, and the noise-free truth invariant (observed occupied cells outside the truth: must be 0).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trackcmp.sequence import OBJECT_CLASSES  # noqa: E402
from trackcmp.simulate import DrivingConfig, IntersectionConfig, NoiseConfig, make_simulator, simulate  # noqa: E402
from trackcmp.simulate.scene import near_grid  # noqa: E402


def frame_loop_fps(config, runs: int) -> list[float]:
    out = []
    for r in range(runs):
        sim = make_simulator(config.model_copy(update={"seed": r}))
        frames = sim.frames()
        next(frames)  # set-up and warm-up happen before the first frame
        t = time.perf_counter()
        n = sum(1 for _ in frames)
        out.append(n / (time.perf_counter() - t))
    return out


def end_to_end_fps(config, runs: int, raw: bool) -> list[float]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(runs):
            t = time.perf_counter()
            simulate(config.model_copy(update={"seed": r}), Path(tmp) / f"s{r}.tcseq", raw=raw, progress=False,
                     overwrite=True)
            out.append(config.frames / (time.perf_counter() - t))
    return out


def scene_stats(config) -> dict:
    sim = make_simulator(config)
    per_class = {c: 0 for c in OBJECT_CLASSES}
    in_grid, bad, poses = [], 0, []
    for f in sim.frames():
        o = f.objects
        inside = near_grid(o["x"], o["y"], f.pose, sim.geometry, 0.0)
        in_grid.append(int(inside.sum()))
        for c in o["cls"][inside]:
            per_class[OBJECT_CLASSES[c]] += 1
        bad += int(np.sum((f.grid[1] == 1) & (f.truth == 0)))
        poses.append(f.pose)
    n = len(in_grid)
    stats = {
        "frames": n,
        "objects_in_grid_mean": float(np.mean(in_grid)),
        "objects_in_grid_max": int(np.max(in_grid)),
        "per_class_mean": {k: round(v / n, 2) for k, v in per_class.items() if v},
        "noise_free_violations": bad,
    }
    poses = np.asarray(poses)
    if np.ptp(poses[:, 0]) > 0:
        speed = np.hypot(*np.diff(poses[:, :2], axis=0).T) * config.frame_rate_hz
        yaw = np.unwrap(poses[:, 2])
        turns = int(np.sum(np.abs(np.round(np.diff(yaw[:: int(config.frame_rate_hz * 5)]) / (np.pi / 2)))))
        stats.update(speed_mean=float(speed.mean()), speed_sd=float(speed.std()),
                     speed_p5_p95=np.percentile(speed, [5, 95]).round(2).tolist(),
                     distance_m=float(speed.sum() / config.frame_rate_hz), turns_90deg=turns,
                     duration_s=n / config.frame_rate_hz)
    return stats


def main() -> None:
    quick = "--quick" in sys.argv
    runs = 3 if quick else 5
    icfg = IntersectionConfig(frames=300 if quick else 800)
    dcfg = DrivingConfig(frames=50 if quick else 150)
    print(f"intersection {icfg.beams}-beam 2D laser, {icfg.frames} frames/run, {runs} runs")
    fl = frame_loop_fps(icfg, runs)
    print(f"  frame loop (in memory)         median {np.median(fl):7.1f} frames/s  runs {np.round(fl, 1).tolist()}")
    long = icfg.model_copy(update={"frames": 600 if quick else 2400})
    ee = end_to_end_fps(long, 3, raw=True)
    print(f"  simulate() {long.frames} frames -> sequence + scans: median {np.median(ee):7.1f} frames/s  "
          f"runs {np.round(ee, 1).tolist()}")
    print(f"driving {dcfg.rings} x {dcfg.azimuths}-ray lidar, {dcfg.frames} frames/run, {runs} runs")
    fl = frame_loop_fps(dcfg, runs)
    print(f"  frame loop (in memory)         median {np.median(fl):7.1f} frames/s  runs {np.round(fl, 1).tolist()}")
    long = dcfg.model_copy(update={"frames": 100 if quick else 300})
    ee = end_to_end_fps(long, 3, raw=True)
    print(f"  simulate() {long.frames} frames -> sequence + clouds: median {np.median(ee):6.1f} frames/s  "
          f"runs {np.round(ee, 1).tolist()}")
    if not quick:
        print("scene statistics (seed 0, noise-free)")
        s = scene_stats(IntersectionConfig(frames=2400, noise=NoiseConfig.noise_free()))
        print(f"  intersection 2400 frames: {s}")
        s = scene_stats(DrivingConfig(frames=1800, noise=NoiseConfig.noise_free()))
        print(f"  driving 1800 frames: {s}")


if __name__ == "__main__":
    main()
