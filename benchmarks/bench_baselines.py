"""Benchmark of the classical baseline: per-frame cost against the number of objects, and (when a
simulated sequence is available) MOTA / IDF1 and occupancy F1 per blanked frame.

    python benchmarks/bench_baselines.py                     # speed only
    python benchmarks/bench_baselines.py --sequence S.tcseq  # + accuracy on a sequence (test split)
    python benchmarks/bench_baselines.py --simulate           # + accuracy on fresh `trackcmp simulate` runs
    python benchmarks/bench_baselines.py --no-speed --kitti ../shared/data/kitti-tracking-format   # 3D boxes, real KITTI
    python benchmarks/bench_baselines.py --no-speed --drive   # 3D boxes on a simulated drive: with / without ego-compensation
    python benchmarks/bench_baselines.py --no-speed --discs   # occupancy on 1 m cells (moving discs)
    python benchmarks/bench_baselines.py --no-speed --models  # CV / IMM(CV, CA) / IMM(CV, CTRV) on the intersection
    python benchmarks/bench_baselines.py --no-speed --box-speed   # 3D box tracker: ms per frame at 10..200 objects

Real KITTI (``--kitti``): the 3D box tracker is tuned on sequence 0006 (coordinate search over
:data:`BOX_SEARCH`, objective MOTA + IDF1 - MOTP/m of Car under the KITTI devkit's rules) and
reported on 0001, which is never used for tuning; the shared data hold no clouds or poses for
them, so this is without ego-compensation; the first row is the score-aware preset
``baselines/presets/kitti_pointrcnn_car.json``, whose calibration (``baselines.calibrate.fit_scores`` on
0006) is printed.  Simulated drive (``--drive``): two drives of the
``driving`` scenario (seed 11 to tune on, seed 12 to report on), exported with
``trackcmp.simulate.detections`` (noisy boxes, misses, false positives, all round); each way of
tracking (lidar frame / world frame) is tuned on the first drive and reported on the second with
true poses and with KISS-ICP's poses from the second drive's clouds; the existence rule is calibrated on
the first drive, and pedestrians get their own settings (``Box3DConfig.per_type``) searched on it too.

Speed: a 101 x 101 grid at 0.2 m (the static default), N objects of 3 x 3 cells moving at constant
velocity (bouncing off the grid's edges) in front of a wall, ray-traced from a 360 degree scanner
at the centre (objects hide what is behind them).  The figure is the median wall time of ``step``
over 60 observed frames (after 10 warm-up frames) and over the following 10 blanked frames, pooled
over 3 repetitions.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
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


def time_steps(tracker_name: str, n_objects: int, geometry: GridGeometry, repeats: int = 3, frames=None) -> dict:
    """Per-step cost in ms (wall clock and this thread's CPU time), observed and blanked frames: the medians, and the
    raw times (``times``) to pool over interleaved runs."""
    frames = synthetic_frames(n_objects, 70, geometry) if frames is None else frames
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
    out["times"] = (wall, cpu)
    return out


def speed(counts=(0, 10, 50, 100, 200), trackers=("kalman", "kalman-imm", "persistence", "static"), rounds: int = 3) -> None:
    """The trackers interleaved: each round runs every tracker once on every object count, so that a change of the
    machine's load hits all of them alike; the figure is the median over the pooled steps of all rounds."""
    g = GridGeometry.static_default()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"speed: {g.describe()}; ray-traced frames; load average {load:.1f} on {os.cpu_count()} cores; "
          f"{rounds} interleaved rounds")
    print("median ms per step, observed / blanked frames; wall clock [this thread's CPU time]")
    frames = {n: synthetic_frames(n, 70, g) for n in counts}
    pooled = {(name, n): ({"observed": [], "blanked": []}, {"observed": [], "blanked": []}, 0) for name in trackers for n in counts}
    for _ in range(rounds):
        for n in counts:
            for name in trackers:
                r = time_steps(name, n, g, repeats=1, frames=frames[n])
                wall, cpu, _ = pooled[(name, n)]
                for k in wall:
                    wall[k] += r["times"][0][k]
                    cpu[k] += r["times"][1][k]
                pooled[(name, n)] = (wall, cpu, r["tracks"])
    print(f"{'tracker':<12}" + "".join(f"{str(n) + ' objects':>28}" for n in counts))
    for name in trackers:
        cells, tracks = [], []
        for n in counts:
            wall, cpu, nt = pooled[(name, n)]
            med = {f"{a}_{k}": 1e3 * float(np.median(v[k])) for a, v in (("wall", wall), ("cpu", cpu)) for k in v}
            cells.append(f"{med['wall_observed']:6.2f} /{med['wall_blanked']:6.2f} [{med['cpu_observed']:5.2f} /{med['cpu_blanked']:5.2f}]")
            tracks.append(nt)
        print(f"{name:<12}" + "".join(f"{c:>28}" for c in cells) + (f"   tracks at the end: {tracks}" if name.startswith("kalman") else ""))
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


def _row(label: str, f1: list[float]) -> str:
    return f"  {label:<31}" + " ".join(f"{v:5.3f}" for v in f1) + f"   mean {np.mean(f1):5.3f}"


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


# ---------------------------------------------------------------------------------------------
# 3D boxes
BOX_SEARCH = {
    "min_score": [None, 0.0, 1.0, 2.0, 3.0, 4.0],
    "birth_min_score": [None, 0.5, 2.0, 3.0, 4.0],
    "report_min_mean_score": [None, 2.0, 3.0, 4.0, 5.0],
    "min_hits": [1, 2, 3],
    "max_age": [1, 2, 4, 6],
    "report_coast_frames": [0, 1, 2],
    "position_std": [0.15, 0.2, 0.3, 0.4],
    "accel_std": [2.0, 4.0, 8.0, 12.0],
    "world_accel_std": [1.5, 3.0, 6.0],
    "gate_probability": [0.99, 0.999, 0.99999],
}
# One object type's own settings (Box3DConfig.per_type), searched with that type's objective alone.
TYPE_SEARCH = {
    "initial_speed_std": [2.0, 5.0, 10.0, 20.0],
    "still_initial_speed_std": [0.5, 1.0, 1.5, 2.0],
    "world_accel_std": [1.5, 2.0, 3.0, 4.0, 6.0],
    "still_accel_std": [0.02, 0.05, 0.1, 0.2],
    "still_model": ["static", "slow", "both"],
    "switch_probability": [0.01, 0.05, 0.2],
    "accel_std": [4.0, 6.0, 8.0, 12.0],
    "position_std": [0.2, 0.3, 0.4],
    "gate_probability": [0.99, 0.999, 0.99999],
    "max_age": [2, 4, 8],
    "report_coast_frames": [0, 1, 2],
}


def _box_run(dets, calib, labels, cfg, poses=None, types=("Car",), rules=None):
    from baselines.kitti3d import track_detections
    from baselines.mot import kitti_mot

    t0 = time.perf_counter()
    res = track_detections(dets, calib, cfg, poses=poses)
    seconds = time.perf_counter() - t0
    frames = int(dets["frame"].max(initial=-1)) + 1
    out = {t: kitti_mot(res, labels, calib, t, rules) for t in types}
    out["ms_per_frame"] = 1e3 * seconds / max(frames, 1)
    return out


def _objective(m: dict, types) -> float:
    return float(np.mean([m[t]["mota"] + m[t]["idf1"] - m[t]["motp"] for t in types]))


def _coordinate_search(state, grid: dict, keys, read, change, score, passes: int, log, label: str):
    """Greedy coordinate search: each value of ``grid[key]`` (for ``keys``, default all) that differs from
    ``read(state, key)`` is tried as ``change(state, key, value)`` and kept when ``score`` rises; ``passes``
    sweeps at most, stopping early after a sweep that changed nothing.  Returns (best state, its score)."""
    best_v = score(state)
    for _ in range(passes):
        changed = False
        for key in keys or grid:
            for value in grid[key]:
                if read(state, key) == value:
                    continue
                trial = change(state, key, value)
                v = score(trial)
                if v > best_v + 1e-9:
                    state, best_v, changed = trial, v, True
        if log:
            log(f"  {label} pass: objective {best_v:.4f}")
        if not changed:
            break
    return state, best_v


def tune_boxes(dets, calib, labels, base, poses=None, types=("Car",), keys=None, passes=2, log=None):
    """Coordinate search over :data:`BOX_SEARCH` (``keys``) from ``base``; returns (best config, objective)."""
    from baselines.kitti3d import Box3DConfig

    return _coordinate_search(
        base, BOX_SEARCH, keys, getattr, lambda cfg, key, value: Box3DConfig(**{**cfg.model_dump(), key: value}),
        lambda cfg: _objective(_box_run(dets, calib, labels, cfg, poses, types), types), passes, log, "tuning")


# Pedestrians in the world frame: an IMM of a walker at nearly constant velocity (0.02 m/s^2) and a manoeuvring CV
# model (4 m/s^2: stopping, turning, stepping aside), no model at rest, speeds within about 2 m/s a priori.  Found on
# seed 11 by coordinate searches over TYPE_SEARCH (pedestrian objective alone, starting from the walker models).
WALKER_WORLD = {"still_model": "slow", "still_accel_std": 0.02, "world_accel_std": 4.0, "switch_probability": 0.01,
                "initial_speed_std": 2.0, "still_initial_speed_std": 2.0, "position_std": 0.3, "gate_probability": 0.999,
                "max_age": 8, "report_coast_frames": 1}


def tune_type(dets, calib, labels, base, obj_type, poses=None, keys=None, passes=2, log=None):
    """Coordinate search over :data:`TYPE_SEARCH` (``keys``) of ``base.per_type[obj_type]``, that type's objective alone."""
    from baselines.kitti3d import Box3DConfig

    def with_(over):
        return Box3DConfig(**{**base.model_dump(), "per_type": {**base.per_type, obj_type: over}})

    over, best_v = _coordinate_search(
        dict(base.per_type.get(obj_type, {})), TYPE_SEARCH, keys, lambda o, key: getattr(with_(o).for_type(obj_type), key),
        lambda o, key, value: {**o, key: value},
        lambda o: _objective(_box_run(dets, calib, labels, with_(o), poses, (obj_type,)), (obj_type,)),
        passes, log, f"tuning {obj_type}")
    return with_(over), best_v


def _fmt_mot(m: dict) -> str:
    return (f"MOTA {m['mota']:.3f}  IDF1 {m['idf1']:.3f}  MOTP {m['motp_m']:.3f} m  IDsw {m['num_switches']}  "
            f"FP {m['num_false_positives']}  miss {m['num_misses']}  GT {m['num_objects']}")


def kitti_real(root: Path) -> None:
    from baselines.kitti3d import Box3DConfig, track_detections, trajectory_score_filter
    from baselines.mot import KittiRules, kitti_mot
    from trackcmp.readers.kitti_tracking import read_calib, read_detections, read_labels

    def load(s):
        return (read_detections(root / "pointrcnn" / "Car" / f"{s}.txt"), read_calib(root / "calib" / f"{s}.txt"), read_labels(root / "label_02" / f"{s}.txt"))

    tune_set, report_set = load("0006"), load("0001")
    print(f"\nreal KITTI (PointRCNN Car), load average {os.getloadavg()[0]:.1f}: tuned on 0006, reported on 0001; "
          "KITTI devkit rules, BEV centre distance <= 2 m (3D IoU >= 0.25 alongside); lidar frame (no poses in the data)")
    keys = [k for k in BOX_SEARCH if k != "world_accel_std"]
    base = Box3DConfig(min_score=2.0)
    best, v = tune_boxes(*tune_set, base, keys=keys, log=print)
    print(f"  tuned on 0006: {json.dumps({k: getattr(best, k) for k in keys})}  (objective {v:.4f})")
    # Two-stage association, its thresholds chosen on 0006 by a small grid (min_score x birth_min_score x min_hits).
    two_stage = Box3DConfig(min_score=None, birth_min_score=3.0, min_hits=2)
    # A threshold on the mean detection score of a track, online (Box3DConfig.report_min_mean_score: the mean so
    # far) and in hindsight (trajectory_score_filter: whole tracks, AB3DMOT's post-processing), chosen on 0006 by a
    # grid, with and without --min-score 2.  AB3DMOT's own PointRCNN Car threshold 3.24 was chosen on its validation
    # split, which holds 0001 and 0006: those rows are not held out.
    dets6, calib6, labels6 = tune_set
    thresholds = [1.0, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 6.0]
    online, online_v = base, _objective(_box_run(*tune_set, base), ("Car",))
    hind, hind_v = (base, None), -np.inf
    for ms in (None, 2.0):
        plain = Box3DConfig(min_score=ms)
        res6 = track_detections(dets6, calib6, plain)
        for th in thresholds:
            cfg = Box3DConfig(min_score=ms, report_min_mean_score=th)
            v = _objective(_box_run(*tune_set, cfg), ("Car",))
            if v > online_v + 1e-9:
                online, online_v = cfg, v
            v = _objective({"Car": kitti_mot(trajectory_score_filter(res6, th), labels6, calib6, "Car")}, ("Car",))
            if v > hind_v + 1e-9:
                hind, hind_v = (plain, th), v
    print(f"  online score rule chosen on 0006: min_score {online.min_score}, report_min_mean_score {online.report_min_mean_score} "
          f"(objective {online_v:.4f}); hindsight: min_score {hind[0].min_score}, tracks of mean score >= {hind[1]} ({hind_v:.4f})")
    ab3dmot_car = 3.240738
    from baselines.calibrate import fit_scores

    fit = fit_scores(*tune_set, "Car", noise_ref=2.0)
    print(f"  PointRCNN Car scores on 0006: {json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in fit.items()})}")
    preset = Box3DConfig(**json.loads((Path(__file__).resolve().parents[1] / "baselines" / "presets" / "kitti_pointrcnn_car.json").read_text()))
    v = _objective(_box_run(*tune_set, preset), ("Car",))
    print(f"  score-aware preset (baselines/presets/kitti_pointrcnn_car.json) on 0006: objective {v:.4f}")
    rows = (("score-aware preset (from 0006)", preset), ("defaults, --min-score 2", base), ("online score rule, chosen on 0006", online), ("two-stage, chosen on 0006", two_stage),
            ("tuned on 0006", best), ("online mean score >= 3.24 (AB3DMOT's)", Box3DConfig(report_min_mean_score=ab3dmot_car)))
    for label, cfg in rows:
        for rules in (KittiRules(), KittiRules(match="iou")):
            runs = [_box_run(*report_set, cfg, rules=rules) for _ in range(3)]
            m = runs[0]["Car"]
            ms = float(np.median([r["ms_per_frame"] for r in runs]))
            print(f"  0001 {label:<38} match {rules.match:<4}: {_fmt_mot(m)}  {ms:.2f} ms/frame")
    m = _box_run(*report_set, base, rules=KittiRules.none())["Car"]
    print(f"  0001 {'defaults, --min-score 2, plain matching':<38} match dist: {_fmt_mot(m)}")
    dets, calib, labels = report_set
    for label, cfg, th in (("hindsight, chosen on 0006", hind[0], hind[1]), ("hindsight, AB3DMOT's 3.24", Box3DConfig(), ab3dmot_car)):
        res = trajectory_score_filter(track_detections(dets, calib, cfg), th)
        for rules in (KittiRules(), KittiRules(match="iou"), KittiRules.none()):
            name = "plain" if not rules.dontcare else rules.match
            print(f"  0001 {label + f' (>= {th:g})':<38} {name:<10}: {_fmt_mot(kitti_mot(res, labels, calib, 'Car', rules))}")


def drive_boxes(frames: int = 600) -> None:
    from baselines.calibrate import fit_scores
    from baselines.kitti3d import Box3DConfig
    from trackcmp.odometry import OdometryConfig, read_pose_file, run_odometry
    from trackcmp.readers import open_source
    from trackcmp.readers.kitti_tracking import read_calib, read_detections, read_labels
    from trackcmp.simulate import DrivingConfig, simulate
    from trackcmp.simulate.detections import DetectorNoise, export_detections

    tmp = Path(tempfile.mkdtemp(prefix="bench_drive_"))
    sets = {}
    for role, seed in (("tune", 11), ("report", 12)):
        seq = simulate(DrivingConfig(frames=frames, seed=seed), tmp / f"{role}.tcseq", raw=True, progress=False)
        out = tmp / role
        summary = export_detections(seq, out, DetectorNoise(view="all", seed=seed))
        poses, _ = read_pose_file(out / "poses" / "0000.txt")
        sets[role] = dict(dets=read_detections(out / "detections" / "0000.txt"), calib=read_calib(out / "calib" / "0000.txt"),
                          labels=read_labels(out / "label_02" / "0000.txt"), poses=poses, seq=seq, summary=summary)
    r = sets["report"]
    t0 = time.perf_counter()
    odo = run_odometry(open_source(r["seq"]), OdometryConfig(min_z_m=-1.5, max_elevation_deg=1.0))
    kiss_s = time.perf_counter() - t0
    kiss = np.asarray(odo.poses)
    # KISS-ICP's world is its first frame; carry the true first pose over it only to report the drift.
    T0 = r["poses"][0]
    drift = np.hypot(*((T0 @ kiss[-1])[:2, 3] - r["poses"][-1][:2, 3]))
    length = float(np.sum(np.hypot(*np.diff(r["poses"][:, :2, 3], axis=0).T)))
    types = ("Car", "Pedestrian")
    print(f"\nsimulated drive, {frames} frames at 10 Hz (seed 12; tuned on seed 11), load average {os.getloadavg()[0]:.1f}: "
          f"{r['summary']['labels']} labelled boxes of {r['summary']['labelled_objects']} objects, "
          f"{r['summary']['true_detections']} detections, {r['summary']['false_positives']} false, {r['summary']['missed']} missed; "
          f"drive {length:.0f} m, KISS-ICP end-point error {drift:.2f} m ({kiss_s:.0f} s)")
    noise = r["summary"]["noise"]
    print(f"  detector noise: {json.dumps(noise)}")
    t = sets["tune"]
    # The existence rule's settings from the tuning drive's detections (baselines.calibrate): a logistic fit of
    # real / false on the score and the detection probability (a frame without a detection: log(1 - P_D)).
    fit = fit_scores(t["dets"], t["calib"], t["labels"], "Car")
    exist = dict(score_scale=round(fit["score_scale"], 2), score_offset=round(fit["score_offset"], 3), confirm_log_odds=2.94,
                 miss_log_odds=round(float(np.log(1.0 - fit["detection_probability"])), 2))
    print(f"  scores on seed 11 (Car): {json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in fit.items()})}; "
          f"existence rule {json.dumps(exist)}")
    keys = ["min_hits", "max_age", "report_coast_frames", "birth_min_score", "position_std", "gate_probability"]
    base = Box3DConfig(**exist)
    sensor, _ = tune_boxes(t["dets"], t["calib"], t["labels"], base, None, types, keys + ["accel_std"])
    world, _ = tune_boxes(t["dets"], t["calib"], t["labels"], base, t["poses"], types, keys + ["world_accel_std"])
    print(f"  tuned lidar frame: {json.dumps({k: getattr(sensor, k) for k in keys + ['accel_std']})}")
    print(f"  tuned world frame: {json.dumps({k: getattr(world, k) for k in keys + ['world_accel_std']})}")
    # Pedestrians' own model set and noise, searched on seed 11 with the pedestrian objective alone, in each frame.
    world_keys = ["initial_speed_std", "still_initial_speed_std", "world_accel_std", "still_accel_std", "still_model",
                  "switch_probability", "position_std", "gate_probability", "max_age", "report_coast_frames"]
    lidar_keys = ["initial_speed_std", "accel_std", "position_std", "gate_probability", "max_age", "report_coast_frames"]
    sensor_p, _ = tune_type(t["dets"], t["calib"], t["labels"], sensor, "Pedestrian", None, lidar_keys)
    world_p, world_v = tune_type(t["dets"], t["calib"], t["labels"], world, "Pedestrian", t["poses"], world_keys)
    # The coordinate search is greedy and starts from the joint config; the walker model set (WALKER_WORLD, found by
    # the same search on seed 11 from another start) is kept instead where it scores higher on seed 11.
    walker = Box3DConfig(**{**world.model_dump(), "per_type": {"Pedestrian": WALKER_WORLD}})
    walker_v = _objective(_box_run(t["dets"], t["calib"], t["labels"], walker, t["poses"], ("Pedestrian",)), ("Pedestrian",))
    print(f"  pedestrians, world frame, seed 11 objective: search from the joint config {world_v:.4f}, walker set {walker_v:.4f}")
    if walker_v > world_v:
        world_p = walker
    print(f"  pedestrians, lidar frame: {json.dumps(sensor_p.per_type['Pedestrian'])}")
    print(f"  pedestrians, world frame: {json.dumps(world_p.per_type['Pedestrian'])}")
    rows = [("lidar frame (no poses), tuned", sensor, None), ("world frame, true poses", world, r["poses"]),
            ("world frame, KISS-ICP poses", world, kiss),
            ("lidar frame, the world-tuned config", world, None),
            ("lidar frame, per-class", sensor_p, None), ("world frame, per-class, true poses", world_p, r["poses"]),
            ("world frame, per-class, KISS-ICP poses", world_p, kiss)]
    for label, cfg, poses in rows:
        m = _box_run(r["dets"], r["calib"], r["labels"], cfg, poses, types)
        for ty in types:
            print(f"  {label:<38} {ty:<10}: {_fmt_mot(m[ty])}", flush=True)


def box_speed(counts=(10, 50, 100, 200), frames: int = 200) -> None:
    """ms per frame of the 3D box tracker on synthetic boxes at constant velocity (lidar and world frame)."""
    from baselines.kitti3d import Box3DConfig, Box3DTracker

    print(f"\n3D box tracker speed, load average {os.getloadavg()[0]:.1f}: median ms per frame over {frames} frames after 20")
    for world in (False, True):
        cells = []
        for n in counts:
            rng = np.random.default_rng(0)
            pos = rng.uniform([-40, -40], [40, 40], (n, 2))
            vel = rng.normal(0, 5, (n, 2))
            tr = Box3DTracker(Box3DConfig(), world=world)
            times = []
            for f in range(frames + 20):
                p = pos + vel * 0.1 * f + rng.normal(0, 0.2, (n, 2))
                boxes = np.column_stack([p, np.full(n, -0.8), np.full(n, 4.0), np.full(n, 1.8), np.full(n, 1.5), np.arctan2(vel[:, 1], vel[:, 0])])
                boxes = boxes[rng.random(n) < 0.95]
                t0 = time.perf_counter()
                tr.step(boxes)
                times.append(time.perf_counter() - t0)
            cells.append(f"{n} objects {1e3 * np.median(times[20:]):.2f} ms ({len(tr)} tracks)")
        print(f"  {'world (IMM)' if world else 'lidar (CV)':<12}: " + ";  ".join(cells))


def discs(frames: int = 400, seed: int = 7) -> None:
    """The original DeepTracking setting on 1 m cells, scored by the shared evaluator (10 shown / 10 blanked windows)."""
    from baselines import make_tracker
    from baselines.config import TrackerConfig
    from trackcmp.evaluation import EvaluationConfig, evaluate
    from trackcmp.geometry import GridGeometry
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.discs import write_discs_sequence

    print(f"\nmoving discs on 1 m cells (51 x 51 m, 6 discs of 1.5 m radius at 2-5 m/s, 320 beams, 10 Hz, {frames} frames, "
          f"seed {seed}; load {os.getloadavg()[0]:.1f}); F1 per blanked frame 1..10 against the observation on visible "
          "cells, the evaluator's windows of 10 shown / 10 blanked:")
    tmp = Path(tempfile.mkdtemp(prefix="bench_discs_"))
    seq = Sequence(write_discs_sequence(tmp / "discs.tcseq", GridGeometry.centred(51.0, 1.0), frames, discs=6, radius_m=1.5,
                                        speed_mps=(2.0, 5.0), frame_rate_hz=10.0, beams=320, seed=seed))
    cfg = TrackerConfig(frame_period_s=0.1)
    metres = TrackerConfig(frame_period_s=0.1, cluster_distance_m=0.45, measurement_noise_m=0.15, report_min_travel_m=1.0, moving_min_travel_m=1.0)
    trackers = {"kalman (cells)": make_tracker("kalman", cfg), "kalman (metres of 0.2 m cells)": make_tracker("kalman", metres),
                "kalman-imm-ctrv (cells)": make_tracker("kalman", cfg, motion_model="imm-ctrv"),
                "persistence": make_tracker("persistence", cfg)}
    res, _ = evaluate(seq, trackers, EvaluationConfig(shown=10, hidden=10, bootstrap=0, examples=0), progress=False)
    for label, tr in res["trackers"].items():
        visible = tr["metrics"]["visible"]
        f1 = dict(zip(visible["horizon"], visible["pooled_f1"]))
        print(_row(label, [f1[h] for h in range(1, 11)]))
    shutil.rmtree(tmp)


def motion_models(frames: int = 400) -> None:
    from baselines.config import TrackerConfig
    from baselines.run import evaluate_sequence
    from trackcmp.sequence import Sequence

    tmp = Path(tempfile.mkdtemp(prefix="bench_models_"))
    out = tmp / "intersection.tcseq"
    subprocess.run(["trackcmp", "simulate", "intersection", "--frames", str(frames), "--seed", "1", "--out", str(out)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seq = Sequence(out)
    print(f"\nmotion models on the intersection (frames {frames // 2}..{frames - 1}, test half, seed 1; load {os.getloadavg()[0]:.1f}):")
    for model in ("cv", "imm-ca", "imm-ctrv", "imm"):
        t0 = time.perf_counter()
        r = evaluate_sequence(seq, TrackerConfig(motion_model=model), split="test", references=())
        m, f1 = r["mot"], r["occupancy"]["kalman"]["f1_vs_observed"]
        print(f"  {model:<9} MOTA {m['mota']:.3f}  MOTP {m['motp']:.3f} m  IDF1 {m['idf1']:.3f}  IDsw {m['num_switches']}  "
              f"F1 +1 {f1[0]:.3f}  +5 {f1[4]:.3f}  +10 {f1[9]:.3f}  mean {np.mean(f1):.3f}  ({time.perf_counter() - t0:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", type=Path, action="append", default=[], help="a .tcseq with truth/objects")
    ap.add_argument("--config", type=Path, help="tracker config JSON (e.g. from trackcmp track --tune)")
    ap.add_argument("--simulate", action="store_true", help="simulate intersection and driving sequences first")
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--kitti", type=Path, help="KITTI tracking folder with label_02/, calib/, pointrcnn/Car/ (0001, 0006)")
    ap.add_argument("--drive", action="store_true", help="3D boxes on a simulated drive, with and without ego-compensation")
    ap.add_argument("--drive-frames", type=int, default=600)
    ap.add_argument("--discs", action="store_true", help="occupancy tracking of moving discs on 1 m cells")
    ap.add_argument("--models", action="store_true", help="CV / IMM(CV, CA) / IMM(CV, CTRV) on the intersection")
    ap.add_argument("--box-speed", action="store_true", help="3D box tracker ms per frame")
    args = ap.parse_args()
    if not args.no_speed:
        speed()
    if args.box_speed:
        box_speed()
    if args.kitti:
        kitti_real(args.kitti)
    if args.drive:
        drive_boxes(args.drive_frames)
    if args.discs:
        discs()
    if args.models:
        motion_models(args.frames)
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
