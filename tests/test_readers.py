"""Readers: fixtures written here (KITTI .bin, PCD ascii/binary, ROS1/ROS2 bags, CARMEN logs), bad inputs, real data."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from trackcmp.readers import SourceError, open_source
from trackcmp.readers.carmen import CarmenReader, flaser_angles
from trackcmp.readers.kitti import KittiBinReader, read_bin
from trackcmp.readers.pcd import PCDFolderReader, read_pcd, write_pcd

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def _cloud(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-10, 10, size=(n, 4)).astype(np.float32)


# ---------------------------------------------------------------- KITTI .bin


def _kitti_dir(tmp_path, n=3, poses=True):
    d = tmp_path / "seq"
    d.mkdir()
    for i in range(n):
        _cloud(40 + i, seed=i).tofile(d / f"{i:06d}.bin")
    if poses:
        rows = []
        for i in range(n):
            T = np.eye(4)[:3]
            T = T.copy()
            T[0, 3] = 2.0 * i  # camera frame: 2 m per frame along the camera's x
            rows.append(" ".join(map(str, T.reshape(-1))))
        (d / "poses.txt").write_text("\n".join(rows) + "\n")
        (d / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    return d


def test_kitti_bin_round_trip_with_poses_and_times(tmp_path):
    d = _kitti_dir(tmp_path)
    r = open_source(d)
    assert isinstance(r, KittiBinReader) and len(r) == 3 and r.has_poses
    frames = list(r)
    assert frames[1].points.shape == (41, 4) and frames[1].points.dtype == np.float32
    np.testing.assert_array_equal(frames[1].points, _cloud(41, seed=1))
    assert frames[2].time_s == pytest.approx(0.2)
    np.testing.assert_allclose(frames[2].pose[:3, 3], [4.0, 0.0, 0.0])


def test_folder_readers_index_like_a_list_within_max_frames(tmp_path):
    r = KittiBinReader(_kitti_dir(tmp_path, n=4), max_frames=3)
    assert len(r) == 3
    assert r[-1].index == 2 and r[-3].index == 0  # negative from the end of what max_frames keeps
    np.testing.assert_array_equal(r[-1].points, _cloud(42, seed=2))
    for bad in (3, -4):
        with pytest.raises(IndexError, match=r"frame -?\d+ outside 0\.\.2"):
            r[bad]


def test_kitti_poses_move_into_the_velodyne_frame_with_calibration(tmp_path):
    d = _kitti_dir(tmp_path)
    # Tr maps velodyne -> camera: camera x = -velodyne y, camera y = velodyne x.
    Tr = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0]], float)
    (d / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(map(str, Tr.reshape(-1))) + "\n")
    r = KittiBinReader(d)
    # 2 m along camera x is 2 m along velodyne -y: inv(Tr) @ T_cam @ Tr.
    np.testing.assert_allclose(r[1].pose[:3, 3], [0.0, -2.0, 0.0], atol=1e-12)


def test_kitti_velodyne_subfolder_is_found(tmp_path):
    (tmp_path / "velodyne").mkdir()
    _cloud(10).tofile(tmp_path / "velodyne" / "0000000000.bin")
    r = open_source(tmp_path)
    assert r.name == "kitti-bin" and len(r) == 1 and not r.has_poses


def test_truncated_bin_is_a_clear_error_and_earlier_frames_are_kept(tmp_path):
    d = _kitti_dir(tmp_path, poses=False)
    raw = (d / "000001.bin").read_bytes()
    (d / "000001.bin").write_bytes(raw[:-5])
    with pytest.raises(SourceError, match="truncated KITTI scan.*16-byte"):
        read_bin(d / "000001.bin")
    got = []
    with pytest.raises(SourceError, match="000001.bin"):
        for f in open_source(d):
            got.append(f.index)
    assert got == [0]


def test_nan_points_are_dropped_with_a_count_and_all_nan_is_an_error(tmp_path):
    d = tmp_path / "nan"
    d.mkdir()
    c = _cloud(10)
    c[[2, 5], 1] = np.nan
    c.tofile(d / "0.bin")
    np.full((4, 4), np.nan, np.float32).tofile(d / "1.bin")
    r = KittiBinReader(d)
    f0 = r[0]
    assert f0.dropped_points == 2 and len(f0.points) == 8 and np.isfinite(f0.points).all()
    with pytest.raises(SourceError, match="all 4 points are NaN"):
        r[1]


def test_bad_pose_file_is_reported(tmp_path):
    d = _kitti_dir(tmp_path)
    (d / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(SourceError, match="12 numbers"):
        KittiBinReader(d)


# ---------------------------------------------------------------- PCD


@pytest.mark.parametrize("binary", [True, False])
def test_pcd_round_trip(tmp_path, binary):
    c = _cloud(30)
    write_pcd(tmp_path / "a.pcd", c, binary=binary)
    pts, times = read_pcd(tmp_path / "a.pcd")
    assert times is None
    np.testing.assert_allclose(pts, c, rtol=1e-5, atol=1e-5)
    r = open_source(tmp_path)
    assert isinstance(r, PCDFolderReader) and len(r) == 1 and r[0].points.shape == (30, 4)


def test_pcd_with_extra_fields_time_and_padding(tmp_path):
    head = ("VERSION 0.7\nFIELDS x y z _ intensity t\nSIZE 4 4 4 1 2 8\nTYPE F F F U U F\nCOUNT 1 1 1 1 1 1\n"
            "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n")
    (tmp_path / "x.pcd").write_text(head + "1 2 3 0 7 0.5\n4 5 6 0 9 0.25\n")
    pts, times = read_pcd(tmp_path / "x.pcd")
    np.testing.assert_allclose(pts, [[1, 2, 3, 7], [4, 5, 6, 9]])
    np.testing.assert_allclose(times, [0.5, 0.25])


def test_truncated_binary_pcd(tmp_path):
    write_pcd(tmp_path / "a.pcd", _cloud(30))
    raw = (tmp_path / "a.pcd").read_bytes()
    (tmp_path / "a.pcd").write_bytes(raw[:-40])
    with pytest.raises(SourceError, match="truncated PCD file.*30 points"):
        read_pcd(tmp_path / "a.pcd")


def test_truncated_ascii_pcd(tmp_path):
    write_pcd(tmp_path / "a.pcd", _cloud(5), binary=False)
    text = (tmp_path / "a.pcd").read_text().splitlines()
    (tmp_path / "a.pcd").write_text("\n".join(text[:-2]) + "\n")
    with pytest.raises(SourceError, match="truncated PCD file"):
        read_pcd(tmp_path / "a.pcd")


@pytest.mark.parametrize(
    "header, message",
    [
        ("VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\nDATA ascii\n", "no 'z' field"),
        ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n", "3 FIELDS but 2 SIZE"),
        ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\n", "header ends before its DATA line"),
        ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nPOINTS 1\nDATA ascii\n", "unsupported TYPE Q"),
        ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA binary_compressed\n", "binary_compressed is not supported"),
        ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA weird\n", "DATA must be ascii or binary"),
    ],
)
def test_wrong_pcd_headers(tmp_path, header, message):
    (tmp_path / "bad.pcd").write_text(header + "1 2 3\n")
    with pytest.raises(SourceError, match=message):
        read_pcd(tmp_path / "bad.pcd")


# ---------------------------------------------------------------- ROS bags


def _laserscan(ts, stamp_s, ranges, rmax=10.0):
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Scan = ts.types["sensor_msgs/msg/LaserScan"]
    n = len(ranges)
    stamp = Time(sec=int(stamp_s), nanosec=int(round((stamp_s % 1) * 1e9)))
    header = Header(seq=0, stamp=stamp, frame_id="laser") if "seq" in Header.__dataclass_fields__ else Header(stamp=stamp, frame_id="laser")
    return Scan(
        header=header,
        angle_min=-np.pi / 2, angle_max=np.pi / 2, angle_increment=np.pi / (n - 1), time_increment=0.0, scan_time=0.1,
        range_min=0.05, range_max=rmax, ranges=np.asarray(ranges, np.float32), intensities=np.zeros(0, np.float32),
    )


def _pointcloud2(ts, stamp_s, pts):
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    PF = ts.types["sensor_msgs/msg/PointField"]
    PC2 = ts.types["sensor_msgs/msg/PointCloud2"]
    pts = np.asarray(pts, np.float32)
    fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity", "t"))]
    data = np.concatenate([pts, np.linspace(0, 0.1, len(pts), dtype=np.float32)[:, None]], axis=1)
    return PC2(header=Header(stamp=Time(sec=int(stamp_s), nanosec=0), frame_id="lidar"), height=1, width=len(pts),
               fields=fields, is_bigendian=False, point_step=20, row_step=20 * len(pts),
               data=np.frombuffer(data.tobytes(), np.uint8), is_dense=True)


def _write_ros1(path, scans, extra_topic=False):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as w:
        c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        c2 = w.add_connection("/scan2", "sensor_msgs/msg/LaserScan", typestore=ts) if extra_topic else None
        for k, ranges in enumerate(scans):
            msg = _laserscan(ts, 100.0 + 0.1 * k, ranges)
            w.write(c, int((100.0 + 0.1 * k) * 1e9), ts.serialize_ros1(msg, "sensor_msgs/msg/LaserScan"))
            if c2 is not None:
                w.write(c2, int((100.0 + 0.1 * k) * 1e9) + 1, ts.serialize_ros1(msg, "sensor_msgs/msg/LaserScan"))


def test_ros1_laserscan_bag(tmp_path):
    bag = tmp_path / "s.bag"
    _write_ros1(bag, [[1.0, 2.0, np.nan, 0.0, 20.0], [3.0, 3.0, 3.0, 3.0, 3.0]])
    r = open_source(bag)
    assert r.name == "rosbag" and r.topic == "/scan" and r.kind == "scan" and len(r) == 2
    f0, f1 = list(r)
    assert f0.time_s == pytest.approx(100.0) and f1.time_s == pytest.approx(100.1)
    # NaN, zero (below range_min) and beyond range_max are no return.
    assert np.isinf(f0.ranges_m[2:]).all() and f0.dropped_points == 1
    np.testing.assert_allclose(f0.angles_rad[[0, -1]], [-np.pi / 2, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(f0.returns()[1], [2.0 * np.cos(-np.pi / 4), 2.0 * np.sin(-np.pi / 4), 0.0], atol=1e-6)
    np.testing.assert_allclose(f0.returns()[0], [0.0, -1.0, 0.0], atol=1e-6)
    # a bag of scans alone says why it has no odometry (it once read its scans as TF messages and said they "cannot be read")
    assert not r.has_odometry and "no nav_msgs/Odometry topic" in r.odometry_note and r.sensor_frame


def test_bag_without_the_requested_topic_lists_its_topics(tmp_path):
    bag = tmp_path / "s.bag"
    _write_ros1(bag, [[1.0, 2.0, 3.0]], extra_topic=True)
    with pytest.raises(SourceError, match=r"no topic '/lidar'.*/scan \(sensor_msgs/msg/LaserScan, 1 messages\).*/scan2"):
        open_source(bag, topic="/lidar")
    with pytest.raises(SourceError, match="2 usable topics; choose one with --topic"):
        open_source(bag)
    assert open_source(bag, topic="/scan2").topic == "/scan2"


def test_scan_with_no_returns_is_an_error_after_the_good_frames(tmp_path):
    bag = tmp_path / "s.bag"
    _write_ros1(bag, [[1.0, 2.0, 3.0], [np.inf, np.nan, 0.0]])
    got = []
    with pytest.raises(SourceError, match="no returns"):
        for f in open_source(bag):
            got.append(f.index)
    assert got == [0]


def test_ros2_pointcloud2_bag(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bag2"
    pts = _cloud(12)
    pts[3, 0] = np.nan
    with Writer(path, version=8) as w:
        c = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for k in range(2):
            w.write(c, int((5 + k) * 1e9), ts.serialize_cdr(_pointcloud2(ts, 5 + k, pts), "sensor_msgs/msg/PointCloud2"))
    r = open_source(path)
    assert r.kind == "cloud" and r.topic == "/points" and len(r) == 2
    f = next(iter(r))
    assert f.time_s == pytest.approx(5.0) and f.dropped_points == 1 and f.points.shape == (11, 4)
    np.testing.assert_allclose(f.points, np.delete(pts, 3, axis=0), rtol=1e-6)
    assert f.point_times_s.shape == (11,) and f.point_times_s[-1] == pytest.approx(0.1)


# ---------------------------------------------------------------- CARMEN


def _flaser(ranges, pose, odom, t):
    return "FLASER %d %s %g %g %g %g %g %g %.6f host %.6f\n" % (len(ranges), " ".join(f"{r:g}" for r in ranges), *pose, *odom, t, t)


def test_carmen_flaser_plain_and_gzip(tmp_path):
    lines = ("# comment\nPARAM robot_front_laser_max 50 nohost 0\nODOM 0 0 0 0 0 0 0.5 host 0.5\n"
             + _flaser([1.0, 2.0, 50.0, 3.0, 4.0], (1, 2, 0.5), (1.1, 2.1, 0.4), 1.0)
             + _flaser([1.0, 1.0, 1.0, 1.0, 1.0], (2, 2, 0.5), (2.1, 2.1, 0.4), 1.0))
    plain = tmp_path / "a.log"
    plain.write_text(lines)
    gz = tmp_path / "a.log.gz"
    with gzip.open(gz, "wt") as fh:
        fh.write(lines)
    for path in (plain, gz):
        r = open_source(path)
        assert isinstance(r, CarmenReader) and len(r) == 2
        f0, f1 = list(r)
        np.testing.assert_allclose(f0.angles_rad, np.radians([-90, -45, 0, 45, 90]))
        assert np.isinf(f0.ranges_m[2]) and f0.ranges_m[3] == 3.0  # 50 m is the "no return" code
        # A raw log (pose and odometry fields differ, no "corrected" in the name): the laser pose is the
        # laser's odometry pose (the ODOM line's stamp is before the scans), and there is no reference.
        assert f0.pose is None and not r.has_poses and r.has_odometry
        np.testing.assert_allclose(f0.odometry[:2, 3], [1, 2])
        assert np.arctan2(f0.odometry[1, 0], f0.odometry[0, 0]) == pytest.approx(0.5)
        assert f1.time_s > f0.time_s  # a repeated stamp is moved one nominal period on


def test_flaser_angles_even_and_odd_beam_counts():
    np.testing.assert_allclose(np.degrees(flaser_angles(181))[[0, 1, -1]], [-90, -89, 90])
    np.testing.assert_allclose(np.degrees(flaser_angles(180))[[0, 1, -1]], [-90, -89, 89])
    np.testing.assert_allclose(np.degrees(flaser_angles(361))[[0, 1, -1]], [-90, -89.5, 90])


def test_carmen_robotlaser1(tmp_path):
    ranges = [2.0, 2.0, 2.0]
    line = ("ROBOTLASER1 0 -0.5 1.0 0.5 8.0 0.01 0 3 " + " ".join(map(str, ranges)) + " 0 "
            "1 2 0.3 1.5 2.5 0.2 0 0 0 0 0 12.5 host 12.5\n")
    (tmp_path / "r.log").write_text(line)
    f = next(iter(open_source(tmp_path / "r.log")))
    np.testing.assert_allclose(f.angles_rad, [-0.5, 0.0, 0.5])
    assert f.max_range_m == 8.0 and f.time_s == 12.5
    np.testing.assert_allclose(f.odometry[:2, 3], [1, 2])  # raw log: the laser pose is odometry


def test_malformed_carmen_line_names_the_line(tmp_path):
    (tmp_path / "bad.log").write_text(_flaser([1.0, 2.0, 3.0], (0, 0, 0), (0, 0, 0), 1.0) + "FLASER 5 1 2 3\n")
    got = []
    with pytest.raises(SourceError, match=r"line 2: malformed FLASER"):
        for f in open_source(tmp_path / "bad.log"):
            got.append(f.index)
    assert got == [0]


def test_unknown_paths_are_rejected(tmp_path):
    (tmp_path / "x.txt").write_text("hello\n")
    with pytest.raises(SourceError, match="not a recognised recording"):
        open_source(tmp_path / "x.txt")
    with pytest.raises(FileNotFoundError):
        open_source(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="a folder without"):
        open_source(tmp_path / "empty")


# ---------------------------------------------------------------- stored sequences


def test_sequence_with_clouds_reads_back_as_a_recording(tmp_path):
    from trackcmp.geometry import GridGeometry
    from trackcmp.sequence import SequenceWriter

    g = GridGeometry.centred(2.0, 0.5)
    with SequenceWriter(tmp_path / "s.tcseq", g, frame_rate_hz=10, store_clouds=True) as w:
        for k in range(3):
            w.append(np.zeros((2,) + g.shape, np.uint8), 0.1 * k, pose=(k, 0, 0.1 * k), cloud=_cloud(7, seed=k))
    r = open_source(tmp_path / "s.tcseq")
    assert r.name == "sequence" and r.kind == "cloud" and len(r) == 3
    f = r[2]
    np.testing.assert_allclose(f.points, _cloud(7, seed=2))
    np.testing.assert_allclose(f.pose[:2, 3], [2, 0])


# ---------------------------------------------------------------- real data (skipped when absent)


def _need(path: Path):
    if not path.exists():
        pytest.skip(f"{path} not present (shared data is optional)")
    return path


def test_real_kitti_pcd():
    r = open_source(_need(DATA / "kitti-raw-pcd-22"))
    assert r.name == "pcd-folder" and len(r) == 22
    f = r[0]
    assert 100_000 < len(f.points) < 130_000 and f.points.dtype == np.float32
    assert np.median(f.points[:, 2]) < 0  # most returns are below the roof-mounted sensor


def test_real_ros1_laser_bag():
    r = open_source(_need(DATA / "laser-static-people" / "positive_1.bag"))
    assert r.kind == "scan" and len(r) > 100
    f = next(iter(r))
    assert f.angles_rad.size == 768 and np.isfinite(f.ranges_m).any()
    assert 5 < r.frame_rate_hz < 10


def test_real_carmen_log():
    r = open_source(_need(DATA / "carmen-corrected" / "intel-corrected.log.gz"), max_frames=5)
    frames = list(r)
    assert len(frames) == 5 and frames[0].angles_rad.size == 180 and frames[0].pose is not None
