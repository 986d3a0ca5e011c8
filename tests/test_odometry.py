"""Odometry: SE(3) -> SE(2) by hand, pose files, noise, KISS-ICP on a known trajectory, failure detection,
evaluation, gridding and the two commands."""

from __future__ import annotations

import json

from pathlib import Path

import numpy as np
import pytest

from trackcmp import se2
from trackcmp.odometry import (
    OdometryConfig,
    OdometryFailure,
    egomotion_from_se3,
    integrate_egomotion,
    perturb_egomotion,
    poses_to_se2,
    read_pose_file,
    run_odometry,
    write_kitti,
    write_tum,
)
from trackcmp.odometry.evaluation import evaluate, plot_trajectories, relative_error
from trackcmp.odometry.kiss import KissOdometry
from trackcmp.readers.base import Frame, pose_matrix_se2

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def _se3(x, y, z, yaw, roll=0.0):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw, 0.0, roll]).as_matrix()
    T[:3, 3] = [x, y, z]
    return T


# ---------------------------------------------------------------- SE(3) -> SE(2), by hand


def test_se3_to_se2_hand_cases():
    P = np.stack([_se3(1, 2, 0.5, np.pi / 2), _se3(-3, 0, 0, np.pi), _se3(0, 1, 7, -np.pi / 4, roll=0.05)])
    got = poses_to_se2(P)
    np.testing.assert_allclose(got[0], [1, 2, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(got[1, :2], [-3, 0], atol=1e-12)
    assert abs(se2.wrap_angle(got[1, 2] - np.pi)) < 1e-12
    # A small roll leaves the heading of the x axis in the plane unchanged; z is dropped.
    np.testing.assert_allclose(got[2], [0, 1, -np.pi / 4], atol=1e-12)


def test_egomotion_from_se3_hand_case():
    # Frame 1 is 1 m ahead and turned left by 90 degrees: frame 0's origin is then 1 m to
    # frame 1's right... in frame 1 coordinates the old origin lies at (0, +1)?  Work it out:
    # p_1 = R(-90)(p_w - (1, 0)) = R(-90)(-1, 0) = (0, 1).  And frame 0's x axis points along
    # frame 1's -y, a yaw of -90 degrees.
    ego = egomotion_from_se3(np.stack([np.eye(4), _se3(1, 0, 0, np.pi / 2)]))
    np.testing.assert_allclose(ego[0], [0, 0, 0])
    np.testing.assert_allclose(ego[1], [0, 1, -np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(se2.apply(ego[1], [[0.0, 0.0]])[0], [0, 1], atol=1e-12)


def test_integrate_egomotion_inverts_egomotion_from_poses():
    rng = np.random.default_rng(3)
    poses = np.cumsum(rng.normal(size=(20, 3)) * [1, 1, 0.2], axis=0)
    poses[:, 2] = se2.wrap_angle(poses[:, 2])
    poses -= poses[0]
    back = integrate_egomotion(se2.egomotion_from_poses(poses))
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(se2.wrap_angle(back[:, 2] - poses[:, 2]), 0, atol=1e-9)


# ---------------------------------------------------------------- pose files and noise


def test_kitti_and_tum_round_trip(tmp_path):
    P = np.stack([_se3(0, 0, 0, 0), _se3(1, 2, 0.1, 0.3), _se3(2, 1, 0.2, -2.9, roll=0.1)])
    t = np.array([0.0, 0.1, 0.2])
    write_kitti(tmp_path / "p_kitti.txt", P)
    write_tum(tmp_path / "p_tum.txt", P, t)
    got, times = read_pose_file(tmp_path / "p_kitti.txt")
    assert times is None
    np.testing.assert_allclose(got, P, atol=1e-8)
    got, times = read_pose_file(tmp_path / "p_tum.txt")
    np.testing.assert_allclose(times, t)
    np.testing.assert_allclose(got, P, atol=1e-8)
    assert not list(tmp_path.glob("*.tmp"))  # written atomically
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="12 numbers .* or 8"):
        read_pose_file(tmp_path / "bad.txt")


def test_perturbed_egomotion_is_seeded_and_leaves_frame_zero():
    ego = np.tile([1.0, 0.0, 0.01], (2001, 1))
    ego[0] = 0
    a = perturb_egomotion(ego, sigma_xy_m=0.05, sigma_yaw_rad=0.01, seed=7)
    b = perturb_egomotion(ego, sigma_xy_m=0.05, sigma_yaw_rad=0.01, seed=7)
    c = perturb_egomotion(ego, sigma_xy_m=0.05, sigma_yaw_rad=0.01, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(a[0], 0)
    assert np.std(a[1:, 0] - 1.0) == pytest.approx(0.05, rel=0.1)
    assert np.std(a[1:, 2] - 0.01) == pytest.approx(0.01, rel=0.1)
    with pytest.raises(ValueError, match="non-negative"):
        perturb_egomotion(ego, sigma_xy_m=-1)


# ---------------------------------------------------------------- a synthetic street and KISS-ICP


def _street(seed=0, n=60_000):
    """World points of a street: ground, two building fronts with recesses, poles and parked boxes."""
    rng = np.random.default_rng(seed)
    parts = []
    m = n // 6
    parts.append(np.column_stack([rng.uniform(-30, 90, m), rng.uniform(-8, 8, m), np.full(m, -1.73)]))
    for side in (-8.0, 8.0):
        x = rng.uniform(-30, 90, m)
        y = side + np.where((x // 7) % 2 == 0, 0.0, np.sign(side) * 1.5)  # recessed doorways every 7 m
        parts.append(np.column_stack([x, y, rng.uniform(-1.73, 6, m)]))
    k = 40
    cx, cy = rng.uniform(-25, 85, k), rng.choice([-6.0, 6.0], k) + rng.uniform(-0.5, 0.5, k)
    for i in range(k):
        q = m // k
        a = rng.uniform(0, 2 * np.pi, q)
        parts.append(np.column_stack([cx[i] + 0.3 * np.cos(a), cy[i] + 0.3 * np.sin(a), rng.uniform(-1.73, 2.5, q)]))
    return np.concatenate(parts)


def _frames_from(world, poses, *, dt=0.1, max_range=35.0, keep=0.5, seed=1):
    rng = np.random.default_rng(seed)
    for i, T in enumerate(poses):
        local = (world - T[:3, 3]) @ T[:3, :3]
        near = np.linalg.norm(local, axis=1) < max_range
        local = local[near & (rng.random(len(local)) < keep)]
        local = local + rng.normal(0, 0.01, local.shape)
        yield Frame(index=i, time_s=i * dt, points=np.column_stack([local, np.zeros(len(local))]).astype(np.float32), pose=T)


def _trajectory(n=25, speed=1.0, yaw_rate=0.02):
    poses, x, y, yaw = [], 0.0, 0.0, 0.0
    for _ in range(n):
        poses.append(_se3(x, y, 0.0, yaw))
        x += speed * np.cos(yaw)
        y += speed * np.sin(yaw)
        yaw += yaw_rate
    return np.stack(poses)


def test_kiss_icp_recovers_a_known_trajectory():
    truth = _trajectory()
    res = run_odometry(_frames_from(_street(), truth), OdometryConfig(max_range_m=35.0, voxel_size_m=0.5), kind="cloud")
    assert res.error is None and res.valid.all() and len(res) == len(truth)
    ev = evaluate(res.reference, res.poses, res.valid)
    assert ev["reference_path_m"] == pytest.approx(24.0, rel=0.01)
    assert ev["drift_pct"] < 1.0, ev
    est2, ref2 = res.poses_se2(), poses_to_se2(truth)
    assert np.max(np.abs(se2.wrap_angle(est2[:, 2] - ref2[:, 2]))) < np.radians(0.5)
    # The SE(2) egomotion the trackers get matches the truth's, frame by frame.
    ego, ego_ref = res.egomotion(), se2.egomotion_from_poses(ref2)
    assert np.max(np.abs(ego[:, :2] - ego_ref[:, :2])) < 0.1


def _planar_scan(pose2, walls, n=360, max_range=20.0):
    """Ray-cast a 2D scan of segment walls [(x0, y0, x1, y1)] from a planar pose."""
    x, y, yaw = pose2
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)
    d = np.stack([np.cos(ang + yaw), np.sin(ang + yaw)], 1)
    best = np.full(n, np.inf)
    for x0, y0, x1, y1 in walls:
        e = np.array([x1 - x0, y1 - y0])
        w = np.array([x0 - x, y0 - y])
        den = d[:, 0] * (-e[1]) - d[:, 1] * (-e[0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[0] * (-e[1]) - w[1] * (-e[0])) / den
            s = (d[:, 0] * w[1] - d[:, 1] * w[0]) / den
        hit = (np.abs(den) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
        best = np.where(hit & (t < best), t, best)
    best[best > max_range] = np.inf
    return ang, best


def test_kiss_icp_on_planar_scans():
    # An L-shaped room with a pillar: enough structure for 2D registration.
    walls = [(-5, -4, 15, -4), (15, -4, 15, 4), (15, 4, 4, 4), (4, 4, 4, 10), (4, 10, -5, 10), (-5, 10, -5, -4),
             (6, 0, 7, 0), (7, 0, 7, 1), (7, 1, 6, 1), (6, 1, 6, 0)]
    truth = [(0.2 * k, 0.05 * k, 0.03 * k) for k in range(20)]
    frames = []
    for k, p in enumerate(truth):
        a, r = _planar_scan(p, walls)
        frames.append(Frame(index=k, time_s=0.1 * k, angles_rad=a, ranges_m=r, max_range_m=20.0, pose=pose_matrix_se2(*p)))
    res = run_odometry(frames, OdometryConfig(), kind="scan")
    assert res.error is None and res.valid.all()
    est = res.poses_se2()
    np.testing.assert_allclose(est[-1, :2], truth[-1][:2], atol=0.05)
    assert abs(se2.wrap_angle(est[-1, 2] - truth[-1][2])) < np.radians(1.0)
    assert np.allclose(res.poses[:, 2, 3], 0, atol=1e-3)  # stays in the plane


def _cloud_frame(i, t, pts):
    return Frame(index=i, time_s=t, points=np.column_stack([pts, np.zeros(len(pts))]).astype(np.float32))


def test_too_sparse_frame_is_a_failure_and_earlier_frames_are_kept():
    world = _street(n=30_000)
    good = list(_frames_from(world, _trajectory(n=4), keep=0.3))
    sparse = _cloud_frame(4, 0.4, np.array([[5.0, 0, 0], [6.0, 1, 0], [7.0, 2, 0]]))
    res = run_odometry(good + [sparse] + good[:1], OdometryConfig(max_range_m=35.0, voxel_size_m=0.5), kind="cloud")
    assert len(res) == 4 and res.valid.all()
    assert "frame 4" in res.error and "only 3 points left after voxelisation" in res.error
    odo = KissOdometry(OdometryConfig(max_range_m=35.0, voxel_size_m=0.5), "cloud")
    for f in good:
        odo.register(f)
    with pytest.raises(OdometryFailure, match="points left after voxelisation"):
        odo.register(sparse)


def test_implausible_jump_is_detected_not_returned():
    world = _street(n=30_000)
    truth = _trajectory(n=6, speed=1.0)
    frames = list(_frames_from(world, truth, keep=0.3))
    # The same 1 m steps, but stamped 10 ms apart: 100 m/s > the 40 m/s limit.
    for k, f in enumerate(frames):
        f.time_s = 0.01 * k
    res = run_odometry(frames, OdometryConfig(max_range_m=35.0, voxel_size_m=0.5), kind="cloud")
    assert res.error is not None and "implausible jump" in res.error and len(res) >= 1
    # With on_failure="mark" the run goes on; failed frames are flagged, never given a registered jump.
    res = run_odometry(frames, OdometryConfig(max_range_m=35.0, voxel_size_m=0.5, on_failure="mark"), kind="cloud")
    assert len(res) == 6 and not res.valid[1:].any() and len(res.failures) == 5
    assert "implausible jump" in res.failures[0][1]


def test_registration_onto_nothing_is_caught():
    world = _street(n=30_000)
    frames = list(_frames_from(world, _trajectory(n=3), keep=0.3))
    # A frame from an unrelated place (a random blob): no overlap with the previous frame.
    rng = np.random.default_rng(5)
    alien = _cloud_frame(3, 0.3, rng.uniform(-30, 30, size=(5000, 3)))
    res = run_odometry(frames + [alien], OdometryConfig(max_range_m=35.0, voxel_size_m=0.5, on_failure="mark"), kind="cloud")
    assert res.valid[:3].all() and not res.valid[3]
    assert "did not converge" in res.failures[0][1] or "implausible" in res.failures[0][1]


def test_mark_mode_recovers_after_a_failed_frame():
    world = _street(n=30_000)
    truth = _trajectory(n=7)
    good = list(_frames_from(world, truth, keep=0.3))
    rng = np.random.default_rng(5)
    alien = _cloud_frame(3, 0.3, rng.uniform(-30, 30, size=(5000, 3)))
    later = good[4:]
    for f in later:
        f.time_s += 0.05  # keep time increasing around the inserted frame
    res = run_odometry(good[:3] + [alien] + later, OdometryConfig(max_range_m=35.0, voxel_size_m=0.5, on_failure="mark"), kind="cloud")
    # The unrelated frame fails; the first good frame after it fails against the map restarted from
    # the unrelated one; from then on the motion is measured again.
    assert res.valid.tolist() == [True, True, True, False, False, True, True], res.failures
    ego, ego_ref = res.egomotion(), se2.egomotion_from_poses(poses_to_se2(truth[[0, 1, 2, 3, 4, 5, 6]]))
    assert np.abs(ego[6, :2] - ego_ref[6, :2]).max() < 0.1


def test_grids_from_carmen_with_the_recordings_odometry(tmp_path):
    from trackcmp.gridding import GridConfig, grid_source
    from trackcmp.readers import open_source
    from trackcmp.sequence import Sequence

    line = "FLASER 5 1 2 3 2 1 {x} 0 {a} {ox} 0 {oa} {t} host {t}\n"
    log = "".join(line.format(x=0.5 * k, a=0.1 * k, ox=0.4 * k, oa=0.05 * k, t=1.0 + k) for k in range(4))
    (tmp_path / "c.log").write_text(log)
    # A raw log: the laser line's pose is the laser's odometry, and there is no reference ...
    with pytest.raises(ValueError, match="no reference poses"):
        grid_source(open_source(tmp_path / "c.log"), tmp_path / "x.tcseq", GridConfig(egomotion="recording", extent_m=10, resolution_m=0.5))
    from trackcmp.readers.carmen import CarmenReader

    # ... unless the user says the poses are a reference (a corrected log), which then has no wheel odometry.
    for method, step, turn, poses in (("recording", 0.5, 0.1, "reference"), ("odometry", 0.5, 0.1, "auto")):
        rep = grid_source(CarmenReader(tmp_path / "c.log", poses=poses), tmp_path / f"{method}.tcseq",
                          GridConfig(egomotion=method, extent_m=10, resolution_m=0.5))
        assert rep.error is None and rep.frames == 4
        seq = Sequence(tmp_path / f"{method}.tcseq")
        np.testing.assert_allclose(seq.poses[1], [step, 0, turn], atol=1e-9)
        np.testing.assert_allclose(seq.times, [1, 2, 3, 4])


def test_odometry_config_rejects_bad_values():
    with pytest.raises(ValueError, match="on_failure"):
        OdometryConfig(on_failure="ignore")
    with pytest.raises(ValueError, match="max_speed_mps"):
        OdometryConfig(max_speed_mps=0)
    with pytest.raises(ValueError, match="max_elevation_deg"):
        OdometryConfig(max_elevation_deg=90.0)


def test_max_elevation_drops_the_points_above_it():
    # 300 points 10 m ahead on a vertical line from -1 m to +2 m: elevations -5.7 to +11.3 deg.
    z = np.linspace(-1.0, 2.0, 300)
    pts = np.column_stack([np.full(300, 10.0), np.linspace(-5, 5, 300), z])
    frame = _cloud_frame(0, 0.0, pts)
    kept = KissOdometry(OdometryConfig(voxel_size_m=0.1, min_source_points=1, max_elevation_deg=0.0), "cloud").register(frame)
    every = KissOdometry(OdometryConfig(voxel_size_m=0.1, min_source_points=1), "cloud").register(frame)
    assert 0 < kept.source_points < every.source_points
    # Everything above the horizon: nothing is left, a clear failure rather than a pose.
    with pytest.raises(OdometryFailure, match="only 0 points left"):
        KissOdometry(OdometryConfig(max_elevation_deg=-10.0), "cloud").register(frame)


# ---------------------------------------------------------------- evaluation and plot


def test_relative_error_and_evaluate_on_a_scaled_trajectory(tmp_path):
    ref = _trajectory(n=60, yaw_rate=0.0)
    est = ref.copy()
    est[:, :3, 3] *= 1.02  # 2% too long
    rel = relative_error(ref, est, lengths_m=[5.0, 10.0, 20.0])  # whole steps: segments end exactly at L
    assert rel["segments"] == 55 + 50 + 40
    assert rel["translation_pct"] == pytest.approx(2.0, rel=1e-6) and rel["rotation_deg_per_m"] == pytest.approx(0, abs=1e-6)
    ev = evaluate(ref, est)
    assert ev["drift_pct"] == pytest.approx(2.0, rel=1e-6)
    assert ev["egomotion_xy_rmse_m"] == pytest.approx(0.02, rel=1e-6)  # 2% of each 1 m step
    assert np.isnan(ev["kitti_translation_pct"])  # KITTI's 100..800 m segments do not fit in 59 m
    same = evaluate(ref, ref)
    assert same["relative_translation_pct"] == pytest.approx(0, abs=1e-9) and same["ate_m"] == pytest.approx(0, abs=1e-6)
    png = plot_trajectories(tmp_path / "t.png", est, ref)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------- gridding and commands


def _bin_folder(tmp_path, n=6, poses=True):
    world = _street(n=40_000)
    truth = _trajectory(n=n)
    d = tmp_path / "drive"
    d.mkdir()
    for f in _frames_from(world, truth, keep=0.5):
        f.points.tofile(d / f"{f.index:06d}.bin")
    if poses:
        write_kitti(d / "poses.txt", truth)
    return d, truth


def test_grids_from_a_bin_folder_with_each_egomotion(tmp_path):
    from trackcmp.gridding import GridConfig, grid_source
    from trackcmp.readers import open_source
    from trackcmp.sequence import Sequence

    d, truth = _bin_folder(tmp_path)
    ref2 = poses_to_se2(truth)
    rep = grid_source(open_source(d), tmp_path / "rec.tcseq", GridConfig(egomotion="recording", extent_m=10, resolution_m=0.5))
    assert rep.error is None and rep.frames == 6
    seq = Sequence(tmp_path / "rec.tcseq")
    np.testing.assert_allclose(seq.poses, ref2, atol=1e-9)
    np.testing.assert_allclose(seq.egomotion, se2.egomotion_from_poses(ref2), atol=1e-9)
    assert seq.grids.shape == (6, 2, 21, 21) and seq.grids[:, 1].sum() > 0
    assert seq.provenance["egomotion"]["method"] == "recording" and seq.provenance["source"]["reader"] == "kitti-bin"

    rep = grid_source(open_source(d), tmp_path / "kiss.tcseq", GridConfig(extent_m=10, resolution_m=0.5),
                      odometry_config=OdometryConfig(max_range_m=35.0, voxel_size_m=0.5))
    seq = Sequence(tmp_path / "kiss.tcseq")
    assert rep.error is None and np.max(np.abs(seq.poses[:, :2] - ref2[:, :2])) < 0.15

    grid_source(open_source(d), tmp_path / "none.tcseq", GridConfig(egomotion="none", extent_m=10, resolution_m=0.5))
    np.testing.assert_array_equal(Sequence(tmp_path / "none.tcseq").poses, 0)

    write_tum(tmp_path / "file.txt", truth, np.arange(6) * 0.1)
    grid_source(open_source(d), tmp_path / "file.tcseq", GridConfig(egomotion=str(tmp_path / "file.txt"), extent_m=10, resolution_m=0.5,
                                                                    noise_xy_m=0.1, noise_seed=3))
    seq = Sequence(tmp_path / "file.tcseq")
    np.testing.assert_allclose(seq.poses, ref2, atol=1e-6)
    assert np.abs(seq.egomotion[1:, :2] - se2.egomotion_from_poses(ref2)[1:, :2]).max() > 0.01  # noise applied
    assert seq.provenance["egomotion"]["noise"]["xy_m"] == 0.1


def test_grids_keep_the_frames_before_a_fault(tmp_path):
    from trackcmp.gridding import GridConfig, grid_source
    from trackcmp.readers import open_source
    from trackcmp.sequence import Sequence

    d, _ = _bin_folder(tmp_path, n=4)
    raw = (d / "000002.bin").read_bytes()
    (d / "000002.bin").write_bytes(raw[:-3])
    cfg = GridConfig(egomotion="recording", extent_m=10, resolution_m=0.5)
    rep = grid_source(open_source(d), tmp_path / "s.tcseq", cfg)  # damage: nothing kept unless asked (issue 14)
    assert rep.frames == 2 and rep.path is None and rep.source_damaged and not (tmp_path / "s.tcseq").exists()
    rep = grid_source(open_source(d), tmp_path / "s.tcseq", cfg, keep_partial=True)
    assert rep.frames == 2 and "truncated KITTI scan" in rep.error
    seq = Sequence(tmp_path / "s.tcseq")
    assert len(seq) == 2 and "truncated" in seq.provenance["stopped_early"]["reason"]
    (tmp_path / "np").mkdir()
    bare, _ = _bin_folder(tmp_path / "np", n=2, poses=False)
    with pytest.raises(ValueError, match="no reference poses"):
        grid_source(open_source(bare), tmp_path / "x.tcseq", GridConfig(egomotion="recording"))


def test_odometry_and_grids_commands(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app

    d, truth = _bin_folder(tmp_path)
    runner = CliRunner()
    r = runner.invoke(app, ["odometry", str(d), "--out", str(tmp_path / "odo"), "--max-range", "35", "--voxel-size", "0.5", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "Hz" in r.output and "vs reference" in r.output
    for name in ("poses_kitti.txt", "poses_tum.txt", "egomotion.txt", "metrics.json", "trajectory.png"):
        assert (tmp_path / "odo" / name).is_file()
    P, _ = read_pose_file(tmp_path / "odo" / "poses_kitti.txt")
    assert np.max(np.abs(P[:, :3, 3] - truth[:, :3, 3])) < 0.15
    r = runner.invoke(app, ["grids", str(d), "--out", str(tmp_path / "g.tcseq"), "--egomotion", "recording", "--extent", "10",
                            "--resolution", "0.5", "--no-progress"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["grids", str(d), "--out", str(tmp_path / "g2.tcseq"), "--topic", "/x", "--no-progress"])
    assert r.exit_code == 2 and "--topic applies to ROS bags only" in r.output
    r = runner.invoke(app, ["odometry", str(tmp_path / "missing"), "--out", str(tmp_path / "o2"), "--no-progress"])
    assert r.exit_code == 2 and "no such file" in r.output
    r = runner.invoke(app, ["odometry", str(d), "--out", str(tmp_path / "odo3"), "--max-range", "35", "--voxel-size", "0.5",
                            "--max-elevation", "30", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "odo3" / "metrics.json").read_text())["config"]["max_elevation_deg"] == 30


def test_kiss_icp_on_real_kitti_frames_is_plausible():
    path = DATA / "kitti-raw-pcd-22"
    if not path.exists():
        pytest.skip(f"{path} not present (shared data is optional)")
    from trackcmp.readers import open_source

    res = run_odometry(open_source(path, max_frames=6), OdometryConfig())
    assert res.error is None and res.valid.all()
    step = np.linalg.norm(np.diff(res.poses[:, :3, 3], axis=0), axis=1)
    assert np.all((step > 0.3) & (step < 1.5))  # a car at city speed, 10 Hz


def test_kiss_icp_on_the_driving_simulator_recovers_its_true_poses(tmp_path):
    simulate = pytest.importorskip("trackcmp.simulate")
    if not hasattr(simulate, "DrivingConfig"):
        pytest.skip("the driving simulator is not available")
    from trackcmp.readers import open_source

    path = simulate.simulate(simulate.DrivingConfig(frames=100, seed=0), tmp_path / "drive.tcseq", raw=True, progress=False)
    reader = open_source(path)  # the same path as real data: stored clouds + true poses
    assert reader.name == "sequence" and reader.kind == "cloud" and reader.has_poses
    # The ego pulls away from a standstill; KISS-ICP under-reads such slow motion (see RESULTS.md),
    # so the check runs on 40 frames from the moment the true speed passes 4 m/s.
    speed = np.hypot(*np.diff(np.asarray(reader.seq.poses)[:, :2], axis=0).T) * reader.frame_rate_hz
    start = int(np.argmax(speed > 4.0))
    assert speed[start] > 4.0 and start + 40 <= len(reader), "the simulated ego never got moving"
    frames = [reader[i] for i in range(start, start + 40)]
    # The setting chosen for the simulator's 32-ring lidar (benchmarks/RESULTS.md): without the flat
    # ground, whose ring traces pull ICP toward zero motion, and the up rings, which bias its pitch.
    res = run_odometry(frames, OdometryConfig(min_z_m=-1.5, max_elevation_deg=1.0), kind="cloud")
    assert res.error is None and res.valid.all() and len(res) == 40
    # KISS-ICP's first frames (a one-frame map, no velocity prior) lag by 10-25 cm; the drift target
    # of 1% of the distance travelled is checked from frame 5 on (evaluate re-bases on the first pose).
    ev = evaluate(res.reference[5:], res.poses[5:], res.valid[5:])
    assert ev["reference_path_m"] > 10
    assert ev["planar_drift_pct"] < 1.0, ev
    assert ev["drift_pct"] < 1.0, ev  # in 3D too
    assert abs(ev["end_yaw_error_deg"]) < 0.5, ev


def test_simulated_reference_pose_is_the_tilted_lidar_frame_of_its_clouds(tmp_path):
    """The simulator's clouds are in the lidar frame tilted with the car body; the sequence reader's
    reference pose must be that frame (planar pose composed with roll and pitch), or a per-frame tilt
    would be scored as odometry error.  Noise-free ground points must land on one world plane."""
    from trackcmp.readers import open_source
    from trackcmp.simulate import DrivingConfig, NoiseConfig, iter_frames, simulate

    cfg = DrivingConfig(frames=3, seed=3, blocks=2, vehicles=0, pedestrians=0, body_tilt_sd_deg=2.0,
                        noise=NoiseConfig.noise_free())
    path = simulate(cfg, tmp_path / "d.tcseq", raw=True, progress=False)
    tilts = np.array([f.tilt for f in iter_frames(cfg)])
    assert np.max(np.abs(tilts)) > np.radians(0.5)  # the test means something only if the lidar is tilted
    reader = open_source(path)
    np.testing.assert_array_equal(reader.tilt, tilts)
    for i, frame in enumerate(reader):
        T = frame.pose
        # The planar part (what the trackers receive) is the recorded pose, untouched.
        np.testing.assert_allclose(se2.from_matrix(T), reader.seq.poses[i], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        pts = frame.points[:, :3].astype(np.float64)
        z_true = (pts @ T[:3, :3].T)[:, 2]
        z_level = pts[:, 2]  # what the planar pose alone would put them at
        h = cfg.sensor_height_m
        on_ground = np.abs(z_true + h) < 1e-3
        assert on_ground.mean() > 0.3, f"frame {i}: only {on_ground.mean():.0%} of the points on the ground plane"
        assert (np.abs(z_level + h) < 1e-3).mean() < 0.1 * on_ground.mean()


def test_se2_round_trips_broadcasts_and_keeps_only_xy():
    from trackcmp import se2

    rng = np.random.default_rng(3)
    T = np.column_stack([rng.normal(size=(5, 2)), rng.uniform(-np.pi, np.pi, 5)])
    ident = se2.compose(T, se2.inverse(T))  # a stack composes with a stack
    np.testing.assert_allclose(ident, np.zeros((5, 3)), atol=1e-12)
    one = se2.compose(T[0], T)  # one with a stack
    assert one.shape == (5, 3) and np.all(np.abs(one[:, 2]) <= np.pi)
    pts = np.array([[1.0, 0.0, 7.0], [0.0, 2.0, 8.0]])  # rows may carry more than x, y
    out = se2.apply([1.0, 2.0, np.pi / 2], pts)
    np.testing.assert_allclose(out, [[1.0, 3.0], [-1.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(se2.apply(se2.inverse([1.0, 2.0, np.pi / 2]), out), pts[:, :2], atol=1e-12)
