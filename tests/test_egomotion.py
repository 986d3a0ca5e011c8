"""Egomotion from what robots record: bag odometry + TF, CARMEN ODOM, pose files by time, 2D registration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trackcmp.odometry.egomotion import Egomotion, PoseTrack
from trackcmp.odometry import OdometryConfig, run_odometry
from trackcmp.odometry.relations import relation_errors, relations_from_poses
from trackcmp.odometry.scan2d import ScanRegistration2D, se2_matrix, se2_of
from trackcmp.readers.base import Frame


# -- a tiny 2D world: wall segments, ray-cast ------------------------------------------------
ROOM = np.array([[-4, -3, 6, -3], [6, -3, 6, 4], [6, 4, -4, 4], [-4, 4, -4, -3],  # walls
                 [1, 1, 2, 1], [2, 1, 2, 2.5], [-2, -1.5, -1, -2.2]], float)  # a box and a slanted board


def cast(pose, angles, segments=ROOM, max_range=20.0):
    """Ranges (inf = no return) of beams at ``angles`` from a planar sensor pose (x, y, yaw)."""
    x, y, th = pose
    d = np.stack([np.cos(angles + th), np.sin(angles + th)], 1)
    a, b = segments[:, :2], segments[:, 2:]
    e = b - a
    best = np.full(len(angles), np.inf)
    for k in range(len(segments)):
        den = d[:, 0] * e[k, 1] - d[:, 1] * e[k, 0]
        w = a[k] - [x, y]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[0] * e[k, 1] - w[1] * e[k, 0]) / den
            u = (w[0] * d[:, 1] - w[1] * d[:, 0]) / den
        hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        best = np.where(hit & (t < best), t, best)
    return np.where(best <= max_range, best, np.inf)


def scan_frame(i, t, pose, n=181, fov=np.radians(270), segments=ROOM, odometry=None, max_range=20.0):
    angles = -fov / 2 + fov * np.arange(n) / (n - 1)
    return Frame(index=i, time_s=t, angles_rad=angles, ranges_m=cast(pose, angles, segments, max_range), max_range_m=max_range,
                 odometry=None if odometry is None else se2_matrix(*odometry))


def test_registration_of_a_sparse_scan_of_40_returns_recovers_a_known_motion():
    reg = ScanRegistration2D(OdometryConfig(on_failure="stop"))
    true = np.array([0.25, -0.12, np.radians(6.0)])
    f0 = scan_frame(0, 0.0, (0.0, 0.0, 0.0), n=40)
    f1 = scan_frame(1, 0.1, true, n=40)
    assert np.isfinite(f1.ranges_m).sum() == 40
    reg.register(f0)
    r = reg.register(f1)  # no prior: the constant-velocity guess is no motion
    assert r.valid, r.reason
    est = se2_of(r.pose)
    # 40 beams over 270 deg are ~0.2-0.6 m apart on the walls: a few points pair with the wrong wall
    # near corners, so the noise-free fit is good to about 2 cm and 0.3 deg, not to the millimetre.
    assert np.hypot(*(est[:2] - true[:2])) < 0.025
    assert abs(np.degrees(est[2] - true[2])) < 0.5
    # A wheel prior off by 5 cm / 2 deg is pulled toward the truth by the scan (fused, not replaced:
    # 40 returns weigh about as much as the prior's few centimetres).
    reg = ScanRegistration2D(OdometryConfig(on_failure="stop"))
    reg.register(f0)
    r = reg.register(f1, prior=se2_matrix(true[0] + 0.05, true[1], true[2] + np.radians(2)))
    est = se2_of(r.pose)
    assert r.valid and np.hypot(*(est[:2] - true[:2])) < 0.045 and abs(np.degrees(est[2] - true[2])) < 1.0


def test_wheel_prior_fallback_in_a_corridor_is_marked_and_does_not_stop():
    # Two long parallel walls, nothing across: motion along the corridor is unobserved by the scan.
    corridor = np.array([[-50, -1.5, 50, -1.5], [-50, 1.5, 50, 1.5]], float)
    true_step = 0.4
    wheel_step = 0.42  # the wheels over-read by 5 %
    frames = [scan_frame(k, 0.1 * k, (true_step * k, 0.03 * np.sin(k), 0.0), segments=corridor, max_range=8.0,
                         odometry=(wheel_step * k, 0.0, 0.0)) for k in range(12)]

    class Frames(list):
        has_odometry, has_poses, kind = True, False, "scan"

    res = run_odometry(Frames(frames), OdometryConfig(on_failure="stop"), egomotion="auto")
    assert res.method == "kiss-icp+odometry" and res.error is None and len(res) == 12
    assert len(res.failures) >= 10 and all("degenerate" in why and "along x" in why for _, why in res.failures)
    # Along the corridor the wheels are kept; across it (y) and in yaw the scan is used.
    xy = res.poses[:, :2, 3]
    np.testing.assert_allclose(xy[:, 0], wheel_step * np.arange(12), atol=0.03)
    np.testing.assert_allclose(xy[:, 1], 0.03 * np.sin(np.arange(12)), atol=0.01)
    # Without the wheels the same corridor falls back to the constant-velocity prior, also marked.
    Frames.has_odometry = False
    res2 = run_odometry(Frames(frames), OdometryConfig(on_failure="stop"), egomotion="auto")
    assert res2.method == "kiss-icp" and res2.error is None and len(res2) == 12 and res2.failures


def test_without_wheels_the_constant_velocity_prior_carries_the_unobserved_axis_of_a_corridor():
    # A corridor (walls at y = +-1.5) with an end wall at x = 6 that leaves the 8 m range after frame 6:
    # the robot backs away along -x at 3 m/s (0.3 m per 0.1 s), so from then on x is unobserved.
    walls = np.array([[-50, -1.5, 50, -1.5], [-50, 1.5, 50, 1.5], [6, -1.5, 6, 1.5]], float)
    step, n = -0.3, 16
    frames = [scan_frame(k, 0.1 * k, (step * k, 0.0, 0.0), n=181, segments=walls, max_range=8.0) for k in range(n)]
    res = {}
    for label, sigma in (("prior", OdometryConfig().scan_motion_sigma), ("guess only", None)):
        reg = ScanRegistration2D(OdometryConfig(on_failure="mark", scan_motion_sigma=sigma))
        res[label] = [reg.register(f) for f in frames]
    prior = res["prior"]
    # While the end wall is in range the scan observes x: valid and exact (the prior does not bias it).
    assert all(r.valid for r in prior[1:6])
    assert max(abs(se2_of(r.pose)[0] - step * r.index) for r in prior[:6]) < 0.02
    # After it: marked degenerate along x, and x carried on at the learnt velocity, not stalled.
    late = prior[8:]
    assert all(not r.valid and "degenerate" in r.reason and "along x" in r.reason for r in late)
    assert abs(se2_of(prior[-1].pose)[0] - step * (n - 1)) < 0.1
    # As a guess only (no prior factor), a degenerate frame is not trusted and the next guess is no motion.
    assert abs(se2_of(res["guess only"][-1].pose)[0] - step * (n - 1)) > 1.0


def test_relation_errors_on_known_perturbation():
    t = np.arange(10.0)
    ref = np.column_stack([t, np.zeros(10), np.zeros(10)])
    rel = relations_from_poses(t, ref, steps=(1, 5))
    est = ref.copy()
    est[5:, 0] += 0.1  # one 10 cm jump between frames 4 and 5
    r = relation_errors(t, est, rel)
    assert r["relations"] == 9 + 5
    # Relations spanning the jump: 4->5 (1 s) and i->i+5 for i = 0..4 (5 s).
    short = r["by_length"]["<= 2 s"]
    assert short["relations"] == 9 and short["translation_m"]["mean"] == pytest.approx(0.1 / 9)
    assert r["by_length"]["2-10 s"]["translation_m"]["mean"] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="match a frame"):
        relation_errors(t + 100, est, rel)


# -- pose files matched by time ---------------------------------------------------------------
def _tum(path, times, xs, yaws):
    q = Rotation.from_rotvec(np.outer(yaws, [0, 0, 1])).as_quat()
    path.write_text("".join(f"{t} {x} 0 0 {a} {b} {c} {d}\n" for t, x, (a, b, c, d) in zip(times, xs, q)))
    return path


def test_pose_track_interpolates_offsets_marks_gaps_and_ends():
    times = np.array([10.0, 10.1, 10.2, 10.3, 11.3, 11.4])  # a 1 s gap after 10.3
    P = np.tile(np.eye(4), (6, 1, 1))
    P[:, 0, 3] = times - 10.0  # 1 m/s along x
    P[:, :3, :3] = Rotation.from_rotvec(np.outer(0.5 * (times - 10.0), [0, 0, 1])).as_matrix()
    track = PoseTrack(times, P)
    T, ok, _ = track.at(10.05)  # half-way between stamps (a 50 ms clock offset)
    assert ok and T[0, 3] == pytest.approx(0.05) and np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(0.025)
    T, ok, why = track.at(10.8)
    assert not ok and "gap" in why and T[0, 3] == pytest.approx(0.8)
    assert track.at(9.9)[1] is False and "before" in track.at(9.9)[2]
    assert track.at(11.5)[1] is False and "after" in track.at(11.5)[2]


def test_tum_pose_file_is_matched_by_timestamp_and_no_overlap_is_a_clear_error(tmp_path):
    f = _tum(tmp_path / "p.tum", np.arange(20) * 0.1 + 100.0, np.arange(20) * 0.1, np.zeros(20))
    frames = [Frame(index=k, time_s=100.05 + 0.1 * k, angles_rad=np.zeros(1), ranges_m=np.ones(1), max_range_m=5.0) for k in range(25)]
    ego = Egomotion(str(f), None)
    out = [ego.step(fr) for fr in frames]
    xs = np.array([o.pose[0, 3] for o in out])
    valid = np.array([o.valid for o in out])
    # Frames between stamps are interpolated (re-based on the first frame); those past the end are marked.
    np.testing.assert_allclose(xs[:19], 0.1 * np.arange(19), atol=1e-9)
    assert valid[:19].all() and not valid[19:].any()
    ego.finish()
    # A recording on another clock: an error that says so, at the first frame.
    late = Egomotion(str(f), None)
    with pytest.raises(ValueError, match="do not overlap"):
        late.step(Frame(index=0, time_s=500.0, angles_rad=np.zeros(1), ranges_m=np.ones(1), max_range_m=5.0))
    early = Egomotion(str(f), None)
    early.step(Frame(index=0, time_s=1.0, angles_rad=np.zeros(1), ranges_m=np.ones(1), max_range_m=5.0))
    with pytest.raises(ValueError, match="do not overlap"):
        early.finish()


# -- CARMEN ODOM lines --------------------------------------------------------------------------
def test_carmen_odom_lines_give_the_odometry_at_each_scan(tmp_path):
    from trackcmp.readers import open_source
    from trackcmp.readers.carmen import read_odom_lines

    flaser = "FLASER 3 1 2 3 {x} 0 {a} {x} 0 {a} {t} host {t}\n"
    log = ("PARAM robot_frontlaser_offset 0.25 nohost 0\n"
           "ODOM 0 0 0 0 0 0 1.0 host 1.0\n"
           "ODOM 1.0 0.5 0.2 0.3 0.1 0 2.0 host 2.0\n"
           + flaser.format(x=9, a=0, t=1.5)  # pose fields equal: the scan line says nothing about the wheels
           + "ODOM 2.0 1.0 0.4 0.3 0.1 0 3.0 host 3.0\n"
           + flaser.format(x=9, a=0, t=2.75))
    (tmp_path / "raw.log").write_text(log)
    times, poses = read_odom_lines(tmp_path / "raw.log")
    np.testing.assert_allclose(times, [1, 2, 3])
    np.testing.assert_allclose(poses[1], [1.0, 0.5, 0.2])
    r = open_source(tmp_path / "raw.log", reader="carmen")
    from trackcmp.readers.carmen import CarmenReader

    r = CarmenReader(tmp_path / "raw.log", poses="odometry")
    f0, f1 = list(r)
    assert r.has_odometry and not r.has_poses and f0.pose is None
    # 1.5 s: half-way between ODOM 1 and 2; then the laser 0.25 m ahead of the robot.
    x, y, th = 0.5, 0.25, 0.1
    np.testing.assert_allclose(f0.odometry[:2, 3], [x + 0.25 * np.cos(th), y + 0.25 * np.sin(th)], atol=1e-9)
    assert np.arctan2(f0.odometry[1, 0], f0.odometry[0, 0]) == pytest.approx(th)
    x, y, th = 1.75, 0.875, 0.35
    np.testing.assert_allclose(f1.odometry[:2, 3], [x + 0.25 * np.cos(th), y + 0.25 * np.sin(th)], atol=1e-9)
    assert r.describe()["odometry"]["from"] == "ODOM lines"


def test_corrected_carmen_log_is_a_reference_without_wheels(tmp_path):
    from trackcmp.readers.carmen import CarmenReader

    line = "FLASER 3 1 2 3 {x} 0 0 {x} 0 0 {t} host {t}\n"
    (tmp_path / "lab-corrected.log").write_text(line.format(x=0, t=1) + line.format(x=1, t=2))
    r = CarmenReader(tmp_path / "lab-corrected.log")
    assert r.has_poses and not r.has_odometry
    f = list(r)
    assert f[1].pose[0, 3] == 1.0 and f[1].odometry is None
    with pytest.raises(ValueError, match="needs the recording's odometry.*corrected"):
        Egomotion("odometry", r)
    assert Egomotion("auto", r).method == "kiss-icp"


# -- ROS bags with odometry and TF --------------------------------------------------------------
MOUNT = (0.3, 0.05, 0.2)  # turret -> laser (static): x, y, yaw


def _motion(t):
    """Robot in odom at time t (s from 0): linear in t, so interpolation is exact."""
    return np.array([0.5 * t, 0.1 * t, 0.2 * t])


def _turret(t):
    """base_link -> turret (moving): a slow pan and a fixed 0.1 m offset."""
    return np.array([0.1, 0.0, 0.05 * t])


def _compose(*ps):
    T = np.eye(4)
    for p in ps:
        T = T @ se2_matrix(*p)
    return T


def _write_bag(path, version, n_scans=40, with_odom_topic=True):
    from rosbags.typesys import Stores, get_typestore

    ros2 = version == 2
    ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    M = "geometry_msgs/msg/"
    Time, Header = ts.types["builtin_interfaces/msg/Time"], ts.types["std_msgs/msg/Header"]
    Vec, Quat, Point = ts.types[M + "Vector3"], ts.types[M + "Quaternion"], ts.types[M + "Point"]
    TS, Tr = ts.types[M + "TransformStamped"], ts.types[M + "Transform"]
    TF = ts.types["tf2_msgs/msg/TFMessage"]
    Odom, PWC, Pose = ts.types["nav_msgs/msg/Odometry"], ts.types[M + "PoseWithCovariance"], ts.types[M + "Pose"]
    TWC, Twist = ts.types[M + "TwistWithCovariance"], ts.types[M + "Twist"]
    Scan = ts.types["sensor_msgs/msg/LaserScan"]
    t0 = 1000.0

    def stamp(t):
        return Time(sec=int(t0 + t), nanosec=int(round(((t0 + t) % 1) * 1e9)))

    def hdr(t, frame):
        return Header(stamp=stamp(t), frame_id=frame) if ros2 else Header(seq=0, stamp=stamp(t), frame_id=frame)

    def quat(yaw):
        q = Rotation.from_rotvec([0, 0, yaw]).as_quat()
        return Quat(x=q[0], y=q[1], z=q[2], w=q[3])

    def tfs(t, parent, child, p):
        return TS(header=hdr(t, parent), child_frame_id=child, transform=Tr(translation=Vec(x=p[0], y=p[1], z=0.0), rotation=quat(p[2])))

    ser = (lambda m, typ: ts.serialize_cdr(m, typ)) if ros2 else (lambda m, typ: ts.serialize_ros1(m, typ))
    if ros2:
        from rosbags.rosbag2 import Writer

        w = Writer(path, version=8)
    else:
        from rosbags.rosbag1 import Writer

        w = Writer(path)
    n = 181
    angles = np.radians(-135) + np.radians(270) * np.arange(n) / (n - 1)
    with w:
        kw = {"typestore": ts}
        c_scan = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", **kw)
        c_odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", **kw) if with_odom_topic else None
        c_tf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", **kw)
        c_static = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", **kw)
        w.write(c_static, int(t0 * 1e9), ser(TF(transforms=[tfs(0.0, "turret", "laser", MOUNT)]), "tf2_msgs/msg/TFMessage"))
        # Odometry and the turret's TF at 20 Hz, offset from the 10 Hz scans (so scans are interpolated).
        for k in range(2 * n_scans + 4):
            t = 0.05 * k - 0.07
            if with_odom_topic:
                p = _motion(t)
                msg = Odom(header=hdr(t, "odom"), child_frame_id="base_link",
                           pose=PWC(pose=Pose(position=Point(x=p[0], y=p[1], z=0.0), orientation=quat(p[2])), covariance=np.zeros(36)),
                           twist=TWC(twist=Twist(linear=Vec(x=0.0, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.0)), covariance=np.zeros(36)))
                w.write(c_odom, int((t0 + t) * 1e9), ser(msg, "nav_msgs/msg/Odometry"))
            links = [tfs(t, "base_link", "turret", _turret(t))]
            if not with_odom_topic:
                links.append(tfs(t, "odom", "base_link", _motion(t)))
            w.write(c_tf, int((t0 + t) * 1e9), ser(TF(transforms=links), "tf2_msgs/msg/TFMessage"))
        for k in range(n_scans):
            t = 0.1 * k
            laser = se2_of(_compose(_motion(t), _turret(t), MOUNT))
            ranges = cast(laser, angles).astype(np.float32)
            ranges[~np.isfinite(ranges)] = 0.0
            msg = Scan(header=hdr(t, "laser"), angle_min=float(angles[0]), angle_max=float(angles[-1]),
                       angle_increment=float(angles[1] - angles[0]), time_increment=0.0, scan_time=0.1, range_min=0.05,
                       range_max=20.0, ranges=ranges, intensities=np.zeros(0, np.float32))
            w.write(c_scan, int((t0 + t) * 1e9), ser(msg, "sensor_msgs/msg/LaserScan"))


@pytest.mark.parametrize("version,with_odom_topic", [(1, True), (2, True), (2, False)])
def test_bag_laser_pose_at_each_stamp_is_the_composed_tf_chain(tmp_path, version, with_odom_topic):
    from trackcmp.readers import open_source

    path = tmp_path / ("b.bag" if version == 1 else "b2")
    _write_bag(path, version, n_scans=12, with_odom_topic=with_odom_topic)
    r = open_source(path)
    assert r.has_odometry and not r.has_poses and r.sensor_frame == "laser" and r.odometry_frame == "odom"
    frames = list(r)
    assert len(frames) == 12
    for f in frames:
        t = f.time_s - 1000.0
        expect = _compose(_motion(t), _turret(t), MOUNT)
        np.testing.assert_allclose(f.odometry, expect, atol=1e-6)
    # auto picks registration with the wheel prior; the recording has no reference.
    assert Egomotion("auto", r).method == "kiss-icp+odometry"
    with pytest.raises(ValueError, match="no reference poses.*odometry"):
        Egomotion("recording", r)


def test_bag_odometry_egomotion_and_registration_agree_with_the_truth(tmp_path):
    from trackcmp.readers import open_source

    path = tmp_path / "m.bag"
    _write_bag(path, 1, n_scans=30)
    truth = np.array([se2_of(np.linalg.inv(_compose(_motion(0), _turret(0), MOUNT)) @ _compose(_motion(t), _turret(t), MOUNT))
                      for t in 0.1 * np.arange(30)])
    for method in ("odometry", "kiss-icp+odometry", "kiss-icp"):
        res = run_odometry(open_source(path), OdometryConfig(on_failure="stop"), egomotion=method)
        assert res.error is None and len(res) == 30 and res.odometry is not None
        est = np.array([se2_of(T) for T in res.poses])
        assert np.abs(est[:, :2] - truth[:, :2]).max() < (1e-6 if method == "odometry" else 0.03), method


def test_compare_runs_end_to_end_on_a_moving_bag_with_odom_and_tf(tmp_path):
    import importlib.util
    import json

    from typer.testing import CliRunner

    from trackcmp.cli import app

    if importlib.util.find_spec("baselines") is None:
        pytest.skip("baselines package absent")
    _write_bag(tmp_path / "moving.bag", 1, n_scans=60)
    # Default egomotion (auto -> registration with the wheel prior) and --on-failure; two quick trackers.
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "moving.bag"), "--trackers", "persistence,kalman", "--out", str(tmp_path / "rep"),
                                 "--cache", str(tmp_path / "cache"), "--bootstrap", "0", "--no-gif", "--no-progress"])
    assert r.exit_code == 0, r.output
    seq = next((tmp_path / "cache" / "grids").glob("moving.bag*.tcseq"))
    meta = json.loads((seq / "meta.json").read_text())
    prov = json.dumps(meta)
    assert '"kiss-icp+odometry"' in prov and "stopped_early" not in prov
    assert "standing_still" not in prov and "did not move" not in r.output  # the check before gridding let it move
    assert (tmp_path / "rep" / "report.html").is_file()


def test_compare_on_a_static_laser_with_default_egomotion_converts_it_as_static(tmp_path, capfd):
    """A static laser with no motion: registration only jitters, so compare's default (auto) says so and uses
    the static grid and protocol, which --egomotion none gives, instead of the moving ones."""
    import importlib.util
    import json

    from typer.testing import CliRunner

    from trackcmp.cli import app
    from trackcmp.sequence import Sequence

    if importlib.util.find_spec("baselines") is None:
        pytest.skip("baselines package absent")
    rng = np.random.default_rng(0)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 181)
    lines = []
    for i in range(60):  # a 12 x 8 m room seen from (2, 4), and a walker crossing it
        x0, y0 = 2.0, 4.0
        with np.errstate(divide="ignore"):
            dx = np.where(np.cos(angles) > 0, (12 - x0) / np.cos(angles), np.inf)
            dy = np.where(np.sin(angles) > 0, (8 - y0) / np.sin(angles), np.where(np.sin(angles) < 0, -y0 / np.sin(angles), np.inf))
        r = np.minimum(dx, dy)
        wx, wy = 5.0, -2.0 + 0.1 * i  # the walker, relative to the laser
        hit = np.abs(np.arctan2(wy, wx) - angles) < 0.3 / np.hypot(wx, wy)
        r[hit] = np.minimum(r[hit], np.hypot(wx, wy))
        r += rng.normal(0, 0.01, r.size)
        t = 100.0 + 0.125 * i
        lines.append("FLASER 181 " + " ".join(f"{v:.3f}" for v in r) + f" {x0} {y0} 0 {x0} {y0} 0 {t:.3f} host {t:.3f}")
    log = tmp_path / "static.log"
    log.write_text("\n".join(lines) + "\n")
    r = CliRunner().invoke(app, ["compare", str(log), "--trackers", "persistence,kalman", "--out", str(tmp_path / "rep"),
                                 "--cache", str(tmp_path / "cache"), "--bootstrap", "0", "--no-gif", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "static.log: the sensor did not move" in r.output and "--egomotion kiss-icp" in r.output
    # decided before gridding: one conversion, on the static grid, and one note (compare's, not grids' too)
    assert r.output.count("converting: trackcmp grids") == 1, r.output
    assert (r.output + capfd.readouterr().out).count("did not move") == 1
    assert Sequence(json.loads((tmp_path / "rep" / "results.json").read_text())["sequence"]["path"]).provenance[
        "standing_still"]["requested"] == "auto"
    assert len(list((tmp_path / "cache" / "grids").glob("*.tcseq"))) == 1
    results = json.loads((tmp_path / "rep" / "results.json").read_text())
    seq = Sequence(results["sequence"]["path"])
    assert seq.geometry.shape == (101, 101) and not seq.sensor_moves  # the static grid, and no jitter left in it
    assert results["protocol"]["shown"] == 10 and not results["protocol"]["moving_sensor"]
    # the report's section and figures are named after the recording, not the cache entry
    md = (tmp_path / "rep" / "report.md").read_text()
    assert results["sequence_name"] == "static" and "\n## static\n" in md and "figures/static-f1-" in md
    assert "egomotion-none-" not in md.split("<details>")[0]
    r = CliRunner().invoke(app, ["grids", str(log), "--out", str(tmp_path / "auto.tcseq"), "--no-progress"])
    assert r.exit_code == 0 and "the sensor did not move" in r.output and "--egomotion none" in r.output, r.output
    # An explicit choice is kept as given: the moving grid, with the registered (jittering) poses.
    r = CliRunner().invoke(app, ["compare", str(log), "--egomotion", "kiss-icp", "--trackers", "persistence", "--out",
                                 str(tmp_path / "rep2"), "--cache", str(tmp_path / "cache"), "--bootstrap", "0", "--no-gif", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "did not move" not in r.output
    results = json.loads((tmp_path / "rep2" / "results.json").read_text())
    assert Sequence(results["sequence"]["path"]).geometry.shape == (91, 91)
    # a laser scan is registered by the 2D point-to-line matcher, and its provenance says so, not "KISS-ICP"
    assert Sequence(results["sequence"]["path"]).provenance["egomotion"]["matcher"] == "2D point-to-line scan matcher"


def test_odometry_command_scores_relations_and_says_what_it_compares_against(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app
    from trackcmp.odometry.relations import write_relations

    _write_bag(tmp_path / "m.bag", 1, n_scans=20)
    truth = np.array([se2_of(_compose(_motion(t), _turret(t), MOUNT)) for t in 0.1 * np.arange(20)])
    write_relations(tmp_path / "rel.txt", relations_from_poses(1000.0 + 0.1 * np.arange(20), truth, steps=(1, 5)))
    r = CliRunner().invoke(app, ["odometry", str(tmp_path / "m.bag"), "--out", str(tmp_path / "o"), "--relations", str(tmp_path / "rel.txt"),
                                 "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "kiss-icp+odometry" in r.output and "vs wheel odometry" in r.output and "vs reference" not in r.output
    assert "<= 2 s" in r.output and "wheel odometry:" in r.output
    bad = CliRunner().invoke(app, ["odometry", str(tmp_path / "m.bag"), "--out", str(tmp_path / "o2"), "--egomotion", "recording"])
    assert bad.exit_code != 0 and "no reference poses" in bad.output
