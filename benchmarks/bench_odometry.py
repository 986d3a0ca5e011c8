"""Odometry and real data: KISS-ICP speed end to end, simulator drift, CARMEN 2D relative error.

    python benchmarks/bench_odometry.py                # everything (a few minutes on 2 cores)
    python benchmarks/bench_odometry.py --only kitti   # or sim, carmen, relations, simwheels
    python benchmarks/bench_odometry.py --only relations --logs aces,csail   # the 2D logs' relation errors
    python benchmarks/bench_odometry.py --quick        # fewer runs / frames
    python benchmarks/bench_odometry.py --only sim --seeds 10,11,12   # the seeds settings were chosen on
    python benchmarks/bench_odometry.py --only relations --set scan_map_scans=10   # an OdometryConfig field changed

Figures are medians over ``--runs`` repetitions where timing is concerned.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path


DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def bench_kitti(runs: int) -> None:
    from trackcmp.gridding import GridConfig, grid_source
    from trackcmp.odometry import OdometryConfig, run_odometry
    from trackcmp.readers import open_source

    path = DATA / "kitti-raw-pcd-22"
    if not path.exists():
        print(f"kitti: {path} absent, skipped")
        return
    rows = []
    for _ in range(runs):
        tmp = Path(tempfile.mkdtemp())
        try:
            t0 = time.perf_counter()
            rep = grid_source(open_source(path), tmp / "k.tcseq", GridConfig(egomotion="kiss-icp"), odometry_config=OdometryConfig())
            wall = time.perf_counter() - t0
            assert rep.error is None, rep.error
            odo = run_odometry(open_source(path), OdometryConfig())
            rows.append((rep.frames / wall, rep.read_s, rep.register_s, rep.grid_s, odo.rate_hz, odo.register_rate_hz))
        finally:
            shutil.rmtree(tmp)
    med = [statistics.median(c) for c in zip(*rows)]
    n = 22
    print(f"kitti-raw-pcd-22 ({n} frames, ~120k points each), median of {runs} runs:")
    print(f"  end to end (read + KISS-ICP + grid + write): {med[0]:.1f} Hz")
    print(f"  per frame: read {1e3 * med[1] / n:.1f} ms, register {1e3 * med[2] / n:.1f} ms, grid {1e3 * med[3] / n:.1f} ms")
    print(f"  gridding adds {100 * med[3] / med[2]:.1f} % to registration time")
    print(f"  odometry only (read + register): {med[4]:.1f} Hz; registration alone {med[5]:.1f} Hz")


def bench_sim(frames: int, seeds: list[int]) -> None:
    try:
        from trackcmp.simulate import DrivingConfig, simulate
    except ImportError:
        print("sim: trackcmp.simulate not available, skipped")
        return
    from trackcmp.odometry import OdometryConfig, run_odometry
    from trackcmp.odometry.evaluation import evaluate
    from trackcmp.readers import open_source

    # The reference is the lidar's true 6-DoF pose (planar pose and body roll/pitch, lidar_tilt.npy),
    # the frame its clouds are in.  "up rings cut" drops the points above 1 deg elevation (the 8
    # up-looking rings of the HDL-32E-like lidar); 1 deg was chosen on seeds 10-12.  "up rings and
    # ground cut" also drops the points more than 1.5 m below the sensor (the ground, whose ring
    # traces pull ICP toward zero motion); chosen on seeds 10-14 (300 and 1,200 frames).
    configs = (("KISS-ICP defaults", OdometryConfig()), ("up rings cut (<= 1 deg)", OdometryConfig(max_elevation_deg=1.0)),
               ("up rings and ground cut", OdometryConfig(max_elevation_deg=1.0, min_z_m=-1.5)))
    print(f"simulator driving, {frames} frames at 10 Hz, KISS-ICP through the sequence reader, vs the true 6-DoF lidar pose:")
    for seed in seeds:
        tmp = Path(tempfile.mkdtemp())
        try:
            path = simulate(DrivingConfig(frames=frames, seed=seed), tmp / "d.tcseq", raw=True, progress=False)
            for label, cfg in configs:
                res = run_odometry(open_source(path), cfg)
                ev = evaluate(res.reference, res.poses, res.valid)
                print(f"  seed {seed} {label:24s}: path {ev['reference_path_m']:.0f} m, planar drift {ev['planar_drift_pct']:.2f} %, "
                      f"3D drift {ev['drift_pct']:.2f} %, rel. translation planar {ev['planar_relative_translation_pct']:.2f} % / 3D {ev['relative_translation_pct']:.2f} %, "
                      f"rel. rotation {ev['relative_rotation_deg_per_m']:.4f} deg/m, end yaw {ev['end_yaw_error_deg']:+.2f} deg, "
                      f"end dz {res.poses[-1, 2, 3] - _rebased_z(res.reference):+.2f} m, "
                      f"ATE {ev['ate_m']:.2f} m, egomotion RMSE {100 * ev['egomotion_xy_rmse_m']:.1f} cm / {ev['egomotion_yaw_rmse_deg']:.3f} deg, "
                      f"{res.rate_hz:.1f} Hz, invalid {ev['invalid_frames']}"
                      + (f", stopped: {res.error}" if res.error else ""))
                # The ego pulls away from a standstill; KISS-ICP under-reads the first slow metres.
                late = evaluate(res.reference[30:], res.poses[30:], res.valid[30:])
                print(f"  {'':6s} {'':24s}  from frame 30 on: path {late['reference_path_m']:.0f} m, planar drift {late['planar_drift_pct']:.2f} %, "
                      f"3D drift {late['drift_pct']:.2f} %, rel. translation planar {late['planar_relative_translation_pct']:.2f} % / "
                      f"3D {late['relative_translation_pct']:.2f} %")
        finally:
            shutil.rmtree(tmp)


def _rebased_z(reference) -> float:
    """Height of the last reference pose in the frame of the first (where the estimate starts)."""
    import numpy as np

    return float((np.linalg.inv(reference[0]) @ reference[-1])[2, 3])


def bench_carmen(names: list[str], max_frames: int | None) -> None:
    from trackcmp.odometry import OdometryConfig, run_odometry
    from trackcmp.odometry.evaluation import evaluate
    from trackcmp.readers import open_source

    print("CARMEN corrected logs, KISS-ICP on 2D scans (planar clouds) vs the SLAM-corrected poses (on_failure=mark):")
    for name in names:
        path = DATA / "carmen-corrected" / f"{name}-corrected.log.gz"
        if not path.exists():
            print(f"  {name}: absent, skipped")
            continue
        res = run_odometry(open_source(path, max_frames=max_frames), OdometryConfig(on_failure="mark"))
        ev = evaluate(res.reference, res.poses, res.valid)
        print(f"  {name:18s}: {len(res)} scans, path {ev['reference_path_m']:.0f} m, rel. translation "
              f"{ev['relative_translation_pct']:.1f} %, rel. rotation {ev['relative_rotation_deg_per_m']:.3f} deg/m, "
              f"KITTI-style (100-800 m) {ev['kitti_translation_pct']:.1f} %, ATE {ev['ate_m']:.2f} m, per-frame egomotion RMSE "
              f"{100 * ev['egomotion_xy_rmse_m']:.1f} cm / {ev['egomotion_yaw_rmse_deg']:.2f} deg (median {100 * ev['egomotion_xy_median_m']:.1f} cm), "
              f"invalid {ev['invalid_frames']} ({100 * ev['invalid_frames'] / len(res):.0f} %), {res.rate_hz:.0f} Hz")


class _WithWheels(list):
    """Frames of a corrected log carrying simulated wheel odometry (the logs have none of their own)."""

    has_odometry, has_poses, kind = True, True, "scan"

    def __init__(self, frames, name):
        super().__init__(frames)
        self.path = name


def bench_relations(names: list[str], seeds: list[int], overrides: dict | None = None) -> None:
    """Short-relation errors on the corrected CARMEN logs: relations from the corrected poses (frame i to
    i + 1, 2, 3, 5, 10, 20, 50), wheels simulated with trackcmp.odometry.wheels.WheelNoise (defaults,
    sized to the raw ACES log's own wheels), scan registration with and without the wheel prior."""
    import numpy as np

    from trackcmp.odometry import OdometryConfig, run_odometry
    from trackcmp.odometry.relations import relation_errors, relations_from_poses
    from trackcmp.odometry.wheels import simulate_wheel_odometry
    from trackcmp.readers import open_source
    from trackcmp.readers.base import pose_matrix_se2

    print("CARMEN corrected logs, relation errors (<= 2 s: translation m / rotation deg, mean), target: registration <= wheels / 2:")
    for name in names:
        path = DATA / "carmen-corrected" / f"{name}-corrected.log.gz"
        if not path.exists():
            print(f"  {name}: absent, skipped")
            continue
        frames = list(open_source(path))
        ref = np.array([[f.pose[0, 3], f.pose[1, 3], np.arctan2(f.pose[1, 0], f.pose[0, 0])] for f in frames])
        t = np.array([f.time_s for f in frames])
        rel = relations_from_poses(t, ref)
        for seed in seeds:
            odo = simulate_wheel_odometry(ref, seed=seed)
            for f, o in zip(frames, odo):
                f.odometry = pose_matrix_se2(*o)
            w = relation_errors(t, odo, rel)["by_length"]["<= 2 s"]
            row = [f"  {name:18s} seed {seed}: {len(frames)} scans, {w['relations']} short relations; wheels "
                   f"{w['translation_m']['mean']:.3f} m / {w['rotation_deg']['mean']:.2f} deg"]
            for method in ("kiss-icp+odometry", "kiss-icp"):
                t0, c0 = time.perf_counter(), time.process_time()
                res = run_odometry(_WithWheels(frames, name), OdometryConfig(on_failure="mark", **(overrides or {})), egomotion=method)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                e = relation_errors(res.times_s, res.poses, rel)["by_length"]["<= 2 s"]
                ok = e["translation_m"]["mean"] <= w["translation_m"]["mean"] / 2 and e["rotation_deg"]["mean"] <= w["rotation_deg"]["mean"] / 2
                row.append(f"{method} {e['translation_m']['mean']:.3f} m / {e['rotation_deg']['mean']:.2f} deg "
                           f"({'meets' if ok else 'misses'} half), {len(res) / wall:.0f} scans/s ({len(res) / cpu:.0f} per CPU s), marked {len(res.failures)}, "
                           f"{'complete' if res.error is None and len(res) == len(frames) else 'STOPPED: ' + str(res.error)}")
            print("; ".join(row))


def bench_simwheels(frames: int, seeds: list[int], overrides: dict | None = None) -> None:
    """Simulator driving: the band scans of `trackcmp grids` (2D, 1440 bins) with simulated noisy wheels."""
    try:
        from trackcmp.simulate import DrivingConfig, simulate
    except ImportError:
        print("simwheels: trackcmp.simulate not available, skipped")
        return
    import numpy as np

    from trackcmp.odometry import OdometryConfig, run_odometry
    from trackcmp.odometry.relations import relation_errors, relations_from_poses
    from trackcmp.odometry.wheels import simulate_wheel_odometry
    from trackcmp.readers import open_source
    from trackcmp.readers.base import Frame, pose_matrix_se2
    from trackcmp.raytrace import cloud_to_scan

    print(f"simulator driving, {frames} frames, band scans (0.6-1.5 m above ground, 1440 bins, 50 m) + simulated wheels, relations from the true poses:")
    for seed in seeds:
        tmp = Path(tempfile.mkdtemp())
        try:
            path = simulate(DrivingConfig(frames=frames, seed=seed), tmp / "d.tcseq", raw=True, progress=False)
            scans = []
            for f in open_source(path):
                ang, rng = cloud_to_scan(f.points, 1.73, band_m=(0.6, 1.5), n_bins=1440, max_range_m=50.0)
                scans.append(Frame(index=f.index, time_s=f.time_s, angles_rad=ang, ranges_m=rng, max_range_m=50.0, pose=f.pose))
            ref = np.array([[f.pose[0, 3], f.pose[1, 3], np.arctan2(f.pose[1, 0], f.pose[0, 0])] for f in scans])
            t = np.array([f.time_s for f in scans])
            odo = simulate_wheel_odometry(ref, seed=seed)
            for f, o in zip(scans, odo):
                f.odometry = pose_matrix_se2(*o)
            rel = relations_from_poses(t, ref, steps=(1, 2, 5, 10, 20, 50))
            w = relation_errors(t, odo, rel)["by_length"]["<= 2 s"]
            row = [f"  seed {seed}: wheels {w['translation_m']['mean']:.3f} m / {w['rotation_deg']['mean']:.2f} deg"]
            for method in ("kiss-icp+odometry", "kiss-icp"):
                t0, c0 = time.perf_counter(), time.process_time()
                res = run_odometry(_WithWheels(scans, "sim"), OdometryConfig(on_failure="mark", **(overrides or {})), egomotion=method)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                e = relation_errors(res.times_s, res.poses, rel)["by_length"]["<= 2 s"]
                row.append(f"{method} {e['translation_m']['mean']:.3f} m / {e['rotation_deg']['mean']:.2f} deg, "
                           f"{len(res) / wall:.0f} scans/s ({len(res) / cpu:.0f} per CPU s), marked {len(res.failures)}")
            print("; ".join(row))
        finally:
            shutil.rmtree(tmp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["kitti", "sim", "carmen", "relations", "simwheels"])
    ap.add_argument("--logs", type=lambda v: v.split(","), default=None, help="corrected CARMEN logs for --only relations (default: all 13)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seeds", type=lambda v: [int(x) for x in v.split(",")], default=None,
                    help="simulator seeds, comma-separated (default 0,1,2; 10-14 were used to choose settings)")
    ap.add_argument("--frames", type=int, default=None, help="frames per simulated drive (default 300; 100 with --quick)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="--only relations/simwheels: set an OdometryConfig field (a Python literal), e.g. scan_motion_sigma=None; repeatable")
    a = ap.parse_args()
    import ast

    overrides = {}
    for item in a.set:
        key, sep, val = item.partition("=")
        if not sep:
            ap.error(f"--set takes FIELD=VALUE; got {item!r}")
        overrides[key.strip()] = ast.literal_eval(val.strip())
    runs = 3 if a.quick else a.runs
    if a.only in (None, "kitti"):
        bench_kitti(runs)
    if a.only in (None, "sim"):
        bench_sim(a.frames or (100 if a.quick else 300), a.seeds or ([0] if a.quick else [0, 1, 2]))
    if a.only in (None, "carmen"):
        bench_carmen(["freiburg-079", "intel", "aces", "fhw", "csail"], 1000 if a.quick else None)
    if a.only in (None, "relations"):
        logs = a.logs or sorted(p.name.removesuffix("-corrected.log.gz") for p in (DATA / "carmen-corrected").glob("*-corrected.log.gz"))
        bench_relations(logs, [0], overrides)
    if a.only in (None, "simwheels"):
        bench_simwheels(a.frames or (100 if a.quick else 300), a.seeds or [0], overrides)


if __name__ == "__main__":
    main()
