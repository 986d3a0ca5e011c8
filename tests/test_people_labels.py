"""Annotated people (leg_tracker/msg/Person) in a ROS bag, attached to its sequence as moving truth."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from trackcmp.cli import app
from trackcmp.people_labels import (PeopleError, annotation_velocities, attach_people, people_objects, people_topics,
                                    read_annotations)
from trackcmp.sequence import OBJECT_CLASSES, Sequence

PERSON_MSG = "geometry_msgs/Pose pose\nuint32 id\n"
#: The scans' header stamps run this far ahead of the bag's receive times (another machine's clock).
CLOCK_S = 30.0


def _write_bag(path, frames=12):
    """A static laser (181 beams over 180 deg, walls at 5 m) at 10 Hz and a person walking along x at
    1.0 m/s in the laser frame (x = 2 + 0.1 k, y = 0.5), annotated on every scan but the last."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(PERSON_MSG, "leg_tracker/msg/Person"))
    T = ts.types
    Header, Time, Scan = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"], T["sensor_msgs/msg/LaserScan"]
    Pose, Point, Quat, Person = (T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"],
                                 T["leg_tracker/msg/Person"])
    n = 181
    with Writer(path) as w:
        cs = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        cp = w.add_connection("/ground_truth_people_tracks", "leg_tracker/msg/Person", typestore=ts)
        for k in range(frames):
            recv = 100.0 + 0.1 * k
            st = recv + CLOCK_S
            header = Header(seq=k, stamp=Time(sec=int(st), nanosec=int(round((st % 1) * 1e9))), frame_id="laser")
            scan = Scan(header=header, angle_min=-np.pi / 2, angle_max=np.pi / 2, angle_increment=np.pi / (n - 1),
                        time_increment=0.0, scan_time=0.1, range_min=0.05, range_max=10.0,
                        ranges=np.full(n, 5.0, np.float32), intensities=np.zeros(0, np.float32))
            w.write(cs, int(recv * 1e9), ts.serialize_ros1(scan, "sensor_msgs/msg/LaserScan"))
            if k < frames - 1:
                p = Person(pose=Pose(position=Point(x=2.0 + 0.1 * k, y=0.5, z=0.0), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)), id=7)
                w.write(cp, int((recv + 0.01) * 1e9), ts.serialize_ros1(p, "leg_tracker/msg/Person"))
    return path


def test_velocity_of_annotations_hand_computed():
    t = np.array([0.0, 0.1, 0.2, 0.3, 5.0, 0.0, 0.4])
    world = np.array([[0.0, 0.0], [0.1, 0.0], [0.3, 0.0], [0.6, 0.0], [9.0, 9.0], [0.0, 0.0], [0.0, 1.0]])
    v = annotation_velocities(world, t, np.array([1, 1, 1, 1, 1, 2, 2]))
    # the first and last annotation within 0.25 s either side: (0.3 - 0) / 0.2, (0.6 - 0) / 0.3 twice,
    # (0.6 - 0.1) / 0.2; the last of id 1 is 4.7 s after the others: no velocity across the gap; id 2's two
    # annotations are 0.4 s apart, out of each other's reach
    np.testing.assert_allclose(v[:4, 0], [1.5, 2.0, 2.0, 2.5])
    np.testing.assert_allclose(v[:4, 1], 0.0)
    assert np.isnan(v[4:]).all()
    v = annotation_velocities(world, t, np.array([1, 1, 1, 1, 1, 2, 2]), baseline_s=1.0)
    np.testing.assert_allclose(v[5:], [[0.0, 2.5], [0.0, 2.5]])  # a longer baseline reaches them


def test_people_objects_placed_with_the_frame_pose_and_velocity():
    ann = np.zeros(2, dtype=[("t", float), ("id", int), ("x", float), ("y", float)])
    ann["t"], ann["id"], ann["x"], ann["y"] = [0.0, 0.1], [3, 3], [1.0, 1.1], [0.0, 0.0]
    poses = np.array([[10.0, 0.0, np.pi / 2], [10.0, 0.0, np.pi / 2], [10.0, 0.0, np.pi / 2]])
    objs = people_objects(ann, np.array([0.0, 0.1, 0.2]), poses, 10.0, radius_m=0.3)  # 0.1 s apart: within reach
    assert [len(o) for o in objs] == [1, 1, 0]
    o = objs[0][0]
    # the sensor at (10, 0) facing +y: laser x = 1 m is world (10, 1); walking along laser x is world +y at 1 m/s
    assert (o["x"], o["y"]) == pytest.approx((10.0, 1.0))
    assert (o["vx"], o["vy"]) == pytest.approx((0.0, 1.0))
    assert o["cls"] == OBJECT_CLASSES.index("pedestrian") and o["length"] == o["width"] == pytest.approx(0.6)
    with pytest.raises(PeopleError, match="radius"):
        people_objects(ann, np.array([0.0]), poses[:1], 10.0, radius_m=0.0)


def test_grids_finds_the_people_topic_and_attaches_moving_truth(tmp_path):
    bag = _write_bag(tmp_path / "people.bag")
    assert people_topics(bag) == ["/ground_truth_people_tracks"]
    ann = read_annotations(bag, "/ground_truth_people_tracks", receive_offset_s=CLOCK_S)
    assert len(ann) == 11 and ann["t"][0] == pytest.approx(130.01)
    out = tmp_path / "p.tcseq"
    r = CliRunner().invoke(app, ["grids", str(bag), "--out", str(out), "--egomotion", "none", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "people: 11 annotations of /ground_truth_people_tracks on 11 frames (11 moving" in r.output
    seq = Sequence(out)
    assert seq.surface is not None and seq.has_objects
    o = seq.objects(5)
    assert len(o) == 1 and o["id"][0] == 7
    assert (o["x"][0], o["y"][0]) == pytest.approx((2.5, 0.5), abs=1e-6)
    assert (o["vx"][0], o["vy"][0]) == pytest.approx((1.0, 0.0), abs=1e-3)
    assert len(seq.objects(11)) == 0  # the last scan is not annotated
    assert seq.provenance["labels"]["receive_to_stamp_s"] == pytest.approx(CLOCK_S, abs=1e-3)
    # the person's surface is on the grid where it stands: (2.5, 0.5) m from the sensor
    g = seq.geometry
    rows, cols = np.nonzero(np.asarray(seq.surface[5]) >= 2)
    xs, ys = (cols - g.sensor_col) * g.resolution_m, (rows - g.sensor_row) * g.resolution_m
    assert len(xs) and np.all(np.abs(xs - 2.5) <= 0.35) and np.all(np.abs(ys - 0.5) <= 0.35)


def test_a_missing_people_topic_is_a_clear_error(tmp_path):
    bag = _write_bag(tmp_path / "people.bag", frames=3)
    out = tmp_path / "p.tcseq"
    r = CliRunner().invoke(app, ["grids", str(bag), "--out", str(out), "--egomotion", "none", "--no-progress",
                                 "--people-topic", "/people"])
    assert r.exit_code != 0 and "no topic '/people'" in r.output and "the grids are kept, without people" in r.output
    with pytest.raises(PeopleError, match="not leg_tracker"):
        attach_people(out, bag, topic="/scan")
