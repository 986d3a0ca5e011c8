"""KITTI tracking formats: labels, detections, calibration, camera <-> lidar boxes, 3D box tracking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fakes import TINY_CALIB

from baselines.kitti3d import Box3DConfig, Box3DTracker, track_detections, write_results
from baselines.mot import kitti_mot
from trackcmp.readers.kitti_tracking import (
    BOX_DTYPE,
    KittiFormatError,
    boxes_to_lidar,
    lidar_to_camera,
    observation_angle,
    read_boxes,
    read_calib,
    read_detections,
    read_labels,
)

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti-tracking-format"


@pytest.fixture
def calib_file(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text(TINY_CALIB)
    return p


def test_label_parsing_and_camera_to_lidar_by_hand(tmp_path, calib_file):
    labels = tmp_path / "labels.txt"
    labels.write_text(
        "0 3 Car 0 1 -1.671 500.0 150.0 700.0 300.0 1.5 1.6 4.0 1.0 1.5 10.0 -1.5707963\n"
        "0 -1 DontCare -1 -1 -10 10 20 30 40 -1000 -1000 -1000 -10 -1 -1 -1\n"
        "1 4 Pedestrian 0.5 2 0.2 1 2 3 4 1.8 0.6 0.8 -2.0 1.7 5.0 0.0\n"
    )
    b = read_labels(labels)
    assert b.dtype == BOX_DTYPE and len(b) == 3
    car = b[0]
    assert (car["frame"], car["track_id"], car["type"], car["occluded"]) == (0, 3, "Car", 1)
    np.testing.assert_allclose(car["bbox"], [500, 150, 700, 300])
    assert (car["h"], car["w"], car["l"], car["x"], car["y"], car["z"]) == (1.5, 1.6, 4.0, 1.0, 1.5, 10.0)
    assert np.isnan(car["score"]) and b[1]["type"] == "DontCare"
    calib = read_calib(calib_file)
    lidar = boxes_to_lidar(b[[0, 2]], calib)
    # Car: centre_rect = (1, 1.5 - 0.75, 10); minus t = (1, 0.83, 10.27); lidar = (z, -x, -y) = (10.27, -1, -0.83).
    # Heading: ry = -pi/2 points along camera +z, i.e. lidar +x: yaw 0.
    np.testing.assert_allclose(lidar[0], [10.27, -1.0, -0.83, 4.0, 1.6, 1.5, 0.0], atol=1e-6)
    # Pedestrian: centre_rect (-2, 0.8, 5) -> (5.27, 2.0, -0.88); ry = 0 points along camera +x = lidar -y.
    np.testing.assert_allclose(lidar[1], [5.27, 2.0, -0.88, 0.8, 0.6, 1.8, -np.pi / 2], atol=1e-6)
    # Back into the camera: bottom centre and ry again.
    cam = lidar_to_camera(lidar, calib)
    np.testing.assert_allclose(cam, [[1.0, 1.5, 10.0, -np.pi / 2], [-2.0, 1.7, 5.0, 0.0]], atol=1e-6)
    assert observation_angle(1.0, 10.0, -np.pi / 2) == pytest.approx(-np.pi / 2 - np.arctan2(1.0, 10.0))


def test_calibration_aliases_and_errors(tmp_path):
    p = tmp_path / "c.txt"
    # The original KITTI tracking spelling: no colon after R_rect / Tr_velo_cam.
    p.write_text(
        "P2: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\nR_rect 1 0 0 0 1 0 0 0 1\nTr_velo_cam 0 -1 0 0 0 0 -1 0 1 0 0 0\n"
    )
    c = read_calib(p)
    np.testing.assert_allclose(c.rect_points_to_velo([[0.0, 0.0, 5.0]]), [[5.0, 0.0, 0.0]])
    p.write_text("P2: 1 2 3\n")
    with pytest.raises(KittiFormatError, match=r"c.txt:1: P2 needs 12 numbers; got 3"):
        read_calib(p)
    p.write_text("P2: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(KittiFormatError, match="no Tr_velo_to_cam line"):
        read_calib(p)
    p.write_text(TINY_CALIB.replace("R0_rect: 1 0 0", "R0_rect: 1 zero 0"))
    with pytest.raises(KittiFormatError, match=r"c.txt:5: R0_rect: 'zero' is not a number"):
        read_calib(p)
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_calib(tmp_path / "missing.txt")


def test_malformed_label_and_detection_files_name_file_and_line(tmp_path):
    p = tmp_path / "l.txt"
    p.write_text("0 1 Car 0 0 0 1 2 3 4 1.5 1.6 4 1 1.5 10 0\n0 1 Car 0 0 0 1 2 3 4 1.5 1.6 4 1 1.5\n")
    with pytest.raises(KittiFormatError, match=r"l.txt:2: a KITTI tracking line has 17 fields.*got 15"):
        read_labels(p)
    p.write_text("0 1 Car 0 0 0 1 2 3 4 1.5 1.6 4 1 1.5 10 abc\n")
    with pytest.raises(KittiFormatError, match=r"l.txt:1: label: 'abc' is not a number"):
        read_labels(p)
    p.write_text("0.5 1 Car 0 0 0 1 2 3 4 1.5 1.6 4 1 1.5 10 0\n")
    with pytest.raises(KittiFormatError, match="not a non-negative integer"):
        read_labels(p)
    d = tmp_path / "d.txt"
    d.write_text("0,2,1,2,3,4,5.0,1.5,1.6,4,1,1.5,10,0,0\n0,7,1,2,3,4,5.0,1.5,1.6,4,1,1.5,10,0,0\n")
    with pytest.raises(KittiFormatError, match=r"d.txt:2: unknown detection type_id '7'"):
        read_detections(d)
    d.write_text("0,2,1,2,3\n")
    with pytest.raises(KittiFormatError, match=r"d.txt:1: a comma-separated detection has 15 fields"):
        read_detections(d)
    d.write_text("0 1 Car 0 0 0 1 2 3 4 1.5 1.6 4 1 1.5 10 0\n")  # a label, no score
    with pytest.raises(KittiFormatError, match="need a score"):
        read_detections(d)
    d.write_text("")
    assert len(read_detections(d)) == 0  # an empty file is no detections, not an error


def _moving_car_detections(n_frames=20, lanes=((0.0, 8.0), (3.5, -6.0))):
    """Detections (BOX_DTYPE) in the tiny calib's camera frame of cars moving along the lidar x axis."""
    rows = []
    for f in range(n_frames):
        for k, (y_lidar, v) in enumerate(lanes):
            x_lidar = 15.0 + v * 0.1 * f
            r = np.zeros((), BOX_DTYPE)
            r["frame"], r["track_id"], r["type"] = f, -1, "Car"
            r["bbox"], r["score"] = [1, 2, 3, 4], 9.0
            r["h"], r["w"], r["l"] = 1.5, 1.6, 4.0
            # lidar centre (x, y, z=-0.8) -> camera bottom centre: cam = (-y, 0.8 + 0.75 - 0.08, x - 0.27)
            r["x"], r["y"], r["z"], r["ry"] = -y_lidar, 0.8 + 0.75 - 0.08, x_lidar - 0.27, -np.pi / 2
            rows.append(r)
    return np.array(rows, BOX_DTYPE)


def test_3d_tracker_keeps_identities_and_writes_kitti_results(tmp_path, calib_file):
    calib = read_calib(calib_file)
    dets = _moving_car_detections()
    results = track_detections(dets, calib, Box3DConfig(min_hits=3))
    # Reported from the third hit on: frames 2..19, two tracks, each keeping its id.
    assert sorted(set(results["frame"].tolist())) == list(range(2, 20))
    assert len(set(results["track_id"].tolist())) == 2
    for tid in set(results["track_id"].tolist()):
        rows = results[results["track_id"] == tid]
        assert np.ptp(rows["x"]) < 0.3  # each track stays in its lane (camera x = -lidar y)
    out = write_results(tmp_path / "res" / "0000.txt", results)
    back = read_boxes(out)
    assert len(back) == len(results)
    np.testing.assert_allclose(back["z"], results["z"], atol=1e-5)
    assert set(back["type"].tolist()) == {"Car"} and not np.isnan(back["score"]).any()
    # Scored against labels made of the same boxes with ids: perfect.
    labels = dets.copy()
    labels["track_id"] = np.tile([1, 2], 20)
    labels["score"] = np.nan
    m = kitti_mot(results[results["frame"] >= 0], labels[labels["frame"] >= 2], calib, "Car")
    assert m["mota"] == pytest.approx(1.0) and m["num_switches"] == 0 and m["idf1"] == pytest.approx(1.0)


def test_3d_tracker_flips_a_reversed_heading_and_gates_a_jump():
    tr = Box3DTracker(Box3DConfig(min_hits=1))
    box = np.array([[10.0, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])
    tr.step(box)
    flipped = box.copy()
    flipped[0, 6] = np.pi  # same box, front and back swapped
    (tid, est, _), = tr.step(flipped)
    assert abs(est[6]) < 0.1  # the heading did not swing round
    far = box.copy()
    far[0, :2] = [40.0, 20.0]
    out = tr.step(far)
    assert [t for t, _, _ in out] == [2]  # a new track; track 1 was not dragged 35 m


@pytest.mark.skipif(not DATA.is_dir(), reason="shared KITTI tracking files not present")
def test_real_kitti_files_parse_and_round_trip():
    calib = read_calib(DATA / "calib" / "0001.txt")
    labels = read_labels(DATA / "label_02" / "0001.txt")
    assert len(labels) == 4271 and (labels["type"] == "Car").sum() == 2681
    dets = read_detections(DATA / "pointrcnn" / "Car" / "0001.txt")
    assert len(dets) == 4418 and set(dets["type"].tolist()) == {"Car"}
    # Detections' alpha agrees with their location and heading.
    d_alpha = observation_angle(dets["x"], dets["z"], dets["ry"]) - dets["alpha"]
    assert np.abs((d_alpha + np.pi) % (2 * np.pi) - np.pi).max() < 1e-3
    cars = labels[labels["type"] == "Car"]
    lidar = boxes_to_lidar(cars, calib)
    # Cars in front of the camera are in front of the lidar, ~0.27 m further, and below it (z < 0).
    assert np.all(lidar[:, 0] > cars["z"] - 1.0) and np.median(lidar[:, 2]) < 0
    back = lidar_to_camera(lidar, calib)
    np.testing.assert_allclose(back[:, :3], np.stack([cars["x"], cars["y"], cars["z"]], -1), atol=1e-6)
    # The planar heading drops the calibration's small pitch: a tenth of a milliradian.
    dry = (back[:, 3] - cars["ry"] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dry).max() < 1e-3


@pytest.mark.skipif(not DATA.is_dir(), reason="shared KITTI tracking files not present")
def test_cli_tracks_real_pointrcnn_detections(tmp_path):
    from trackcmp.cli import app

    out = tmp_path / "0006.txt"
    r = CliRunner().invoke(
        app,
        ["track", "--detections", str(DATA / "pointrcnn" / "Car"), "--calib", str(DATA / "calib" / "0006.txt"),
         "--labels", str(DATA / "label_02"), "--out", str(out), "--min-score", "2"],
    )
    assert r.exit_code == 0, r.output
    assert "Car: MOTA" in r.output
    mota = float(r.output.split("MOTA")[1].split()[0])
    assert mota > 0.6
    res = read_boxes(out)
    assert len(res) > 100 and res["frame"].max() <= 269


def test_cli_reports_bad_detection_files_cleanly(tmp_path, calib_file):
    from trackcmp.cli import app

    bad = tmp_path / "det.txt"
    bad.write_text("0,2,1,2,3,4,5.0,1.5,1.6,4,1,1.5,10,0,0\n0,2,1,2,3,4,five,1.5,1.6,4,1,1.5,10,0,0\n")
    r = CliRunner().invoke(app, ["track", "--detections", str(bad), "--calib", str(calib_file), "--out", str(tmp_path / "o.txt")])
    assert r.exit_code == 2
    assert "det.txt:2" in r.output and "'five' is not a number" in r.output
    empty_dir = tmp_path / "dets"
    empty_dir.mkdir()
    r = CliRunner().invoke(app, ["track", "--detections", str(empty_dir), "--calib", str(calib_file), "--out", str(tmp_path / "o.txt")])
    assert r.exit_code == 2 and "has neither calib.txt" in r.output
    assert not (tmp_path / "o.txt").exists()


# --- world-frame tracking, layouts, KITTI scoring rules ----------------------------------------
def _camera_rows(frame: int, boxes7: np.ndarray, calib, obj_type="Car", track_ids=None, score=9.0, bbox=(100, 100, 200, 200)):
    cam = lidar_to_camera(boxes7, calib)
    r = np.zeros(len(boxes7), BOX_DTYPE)
    r["frame"], r["type"], r["score"] = frame, obj_type, score
    r["track_id"] = -1 if track_ids is None else track_ids
    r["bbox"] = bbox
    r["l"], r["w"], r["h"] = boxes7[:, 3], boxes7[:, 4], boxes7[:, 5]
    r["x"], r["y"], r["z"], r["ry"] = cam.T
    return r


def _se3(x, y, yaw, z=0.0):
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = x, y, z
    return T


def test_box_at_constant_world_velocity_from_a_turning_sensor_is_tracked_given_poses(calib_file):
    """The sensor drives a 20 m circle at 8 m/s (turning 0.4 rad/s); a car crosses the world at (3, -2) m/s."""
    from baselines.kitti3d import transform_boxes

    calib = read_calib(calib_file)
    rng = np.random.default_rng(0)
    n, dt = 80, 0.1
    poses, rows, truth = [], [], []
    for f in range(n):
        a = 0.4 * f * dt
        T = _se3(20 * np.sin(a), 20 * (1 - np.cos(a)), a)
        car_world = np.array([[15.0 + 3.0 * f * dt, 8.0 - 2.0 * f * dt, -0.8, 4.0, 1.8, 1.5, np.arctan2(-2, 3)]])
        car_lidar = transform_boxes(car_world, np.linalg.inv(T))
        truth.append(car_lidar[0])
        noisy = car_lidar.copy()
        noisy[:, :2] += rng.normal(0, 0.02, 2)
        rows.append(_camera_rows(f, noisy, calib))
        poses.append(T)
    dets, poses, truth = np.concatenate(rows), np.array(poses), np.array(truth)
    cfg = Box3DConfig(min_hits=3, position_std=0.05)

    def errors(res):
        assert len(set(res["track_id"].tolist())) == 1  # one track all along: no switch, no fragment
        est = boxes_to_lidar(res, calib)
        return np.hypot(*(est[:, :2] - truth[res["frame"], :2]).T)

    world = track_detections(dets, calib, cfg, poses=poses)
    assert len(world) == n - 2  # reported from the third frame on, every frame
    err_world = errors(world)
    assert err_world[10:].mean() < 0.05 and err_world.max() < 0.1
    # Without poses the same filter lags the turning relative motion by far more.
    err_sensor = errors(track_detections(dets, calib, cfg.model_copy(update={"accel_std": 3.0})))
    assert err_sensor[10:].mean() > 3 * err_world[10:].mean()


def test_vectorised_box_filter_matches_filterpy():
    from filterpy.kalman import KalmanFilter

    from baselines.kitti3d import box3d_model

    cfg = Box3DConfig(min_hits=1, motion_model="cv")
    tr = Box3DTracker(cfg)
    F, Q, H, R = box3d_model(cfg)
    b0 = np.array([[10.0, 2.0, -0.8, 4.0, 1.6, 1.5, 0.3]])
    b1 = np.array([[10.5, 2.2, -0.7, 4.1, 1.7, 1.4, 0.35]])
    tr.step(b0)
    tr.step(b1)
    kf = KalmanFilter(dim_x=10, dim_z=7)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
    kf.x = np.zeros((10, 1))
    kf.x[:7, 0] = b0[0, [0, 1, 2, 6, 3, 4, 5]]
    kf.P = np.diag(list(np.diag(R)) + [cfg.initial_speed_std**2] * 3)
    kf.predict()
    kf.update(b1[0, [0, 1, 2, 6, 3, 4, 5]].reshape(7, 1))
    np.testing.assert_allclose(tr.x[0], kf.x[:, 0], atol=1e-12)
    np.testing.assert_allclose(tr.P[0], kf.P, atol=1e-12)


def test_pose_file_frames_and_bad_pose_counts(tmp_path, calib_file):
    from baselines.kitti3d import lidar_poses

    calib = read_calib(calib_file)
    T_cam = _se3(1.0, 2.0, 0.3)
    T_lidar = lidar_poses(T_cam[None], calib, "camera")[0]
    # A point in the lidar frame reaches the same world point by either route.
    p = np.array([5.0, -1.0, 0.5, 1.0])
    np.testing.assert_allclose(T_lidar @ p, T_cam @ calib.velo_to_rect @ p)
    dets = _moving_car_detections()
    with pytest.raises(ValueError, match="need one pose per frame"):
        track_detections(dets, calib, poses=np.tile(np.eye(4), (5, 1, 1)))


def test_per_class_layout_gives_ids_unique_over_classes_and_prints_ms_per_frame(tmp_path, calib_file):
    from trackcmp.cli import app

    calib = read_calib(calib_file)
    root = tmp_path / "dets"
    for k, cls in enumerate(("Car", "Cyclist", "Pedestrian")):
        (root / cls).mkdir(parents=True)
        rows = [_camera_rows(f, np.array([[12.0 + 0.5 * f, 3.0 * k - 3, -0.8, 2.0, 1.0, 1.6, 0.0]]), calib, cls) for f in range(8)]
        write_results(root / cls / "calib.txt", np.concatenate(rows))
    out = tmp_path / "res.txt"
    r = CliRunner().invoke(app, ["track", "--detections", str(root), "--calib", str(calib_file), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "Car, Cyclist, Pedestrian" in r.output and "ms per frame" in r.output
    res = read_boxes(out)
    ids_of = {t: set(res["track_id"][res["type"] == t].tolist()) for t in ("Car", "Cyclist", "Pedestrian")}
    assert all(len(v) == 1 for v in ids_of.values())
    assert len(set().union(*ids_of.values())) == 3  # one track per class, three distinct ids


def test_dontcare_and_neighbour_rules_on_a_hand_built_frame(calib_file):
    from baselines.mot import KittiRules

    calib = read_calib(calib_file)
    gt_car = _camera_rows(0, np.array([[10.0, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]]), calib, "Car", track_ids=[1])
    gt_van = _camera_rows(0, np.array([[10.0, 6.0, -0.8, 5.0, 2.0, 2.0, 0.0]]), calib, "Van", track_ids=[2])
    dc = np.zeros(1, BOX_DTYPE)
    dc["frame"], dc["type"], dc["track_id"], dc["bbox"] = 0, "DontCare", -1, [400, 100, 600, 300]
    labels = np.concatenate([gt_car, gt_van, dc])
    hyp = np.concatenate([
        _camera_rows(0, np.array([[10.3, 0.1, -0.8, 4.0, 1.6, 1.5, 0.0]]), calib, "Car", [11], bbox=(100, 100, 200, 200)),  # TP
        _camera_rows(0, np.array([[10.1, 6.1, -0.8, 5.0, 2.0, 2.0, 0.0]]), calib, "Car", [12], bbox=(700, 100, 800, 200)),  # on the Van
        _camera_rows(0, np.array([[30.0, -8.0, -0.8, 4.0, 1.6, 1.5, 0.0]]), calib, "Car", [13], bbox=(450, 150, 550, 250)),  # in DontCare
        _camera_rows(0, np.array([[30.0, 9.0, -0.8, 4.0, 1.6, 1.5, 0.0]]), calib, "Car", [14], bbox=(900, 100, 1000, 200)),  # a real FP
        _camera_rows(0, np.array([[40.0, 12.0, -0.8, 4.0, 1.6, 1.5, 0.0]]), calib, "Car", [15], bbox=(900, 100, 1000, 120)),  # 20 px: ignored
    ])
    m = kitti_mot(hyp, labels, calib, "Car")
    assert (m["num_objects"], m["num_false_positives"], m["num_misses"]) == (1, 1, 0)
    assert m["motp"] == pytest.approx(np.hypot(0.3, 0.1)) and m["mota"] == pytest.approx(0.0)
    plain = kitti_mot(hyp, labels, calib, "Car", KittiRules.none())
    assert (plain["num_objects"], plain["num_false_positives"]) == (1, 4)
    # 3D IoU matching: the TP overlaps its box by (3.7 * 1.5) / (2 * 4 * 1.6 - 3.7 * 1.5) in BEV, full height.
    iou = kitti_mot(hyp, labels, calib, "Car", KittiRules(match="iou"))
    inter = 3.7 * 1.5
    assert iou["num_false_positives"] == 1 and iou["motp"] == pytest.approx(1 - inter / (2 * 6.4 - inter), abs=1e-6)
    assert iou["motp_m"] == pytest.approx(np.hypot(0.3, 0.1))


def test_iou_3d_by_hand():
    from baselines.boxes import iou_3d

    a = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], [0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0], [0.0, 0.0, 0.0, 2.0, 2.0, 2.0, np.pi / 4], [9.0, 0, 0, 1, 1, 1, 0]])
    got = iou_3d(a, b)[0]
    # Half the base shared; half the height shared; a square and itself turned 45 degrees share 8 (sqrt2 - 1) of 4 + 4.
    oct_area = 8 * (np.sqrt(2) - 1)
    np.testing.assert_allclose(got, [4 / 12, 4 / 12, oct_area / (8 - oct_area), 0.0], atol=1e-9)


def test_a_confirmed_track_coasts_through_a_missed_detection_only_when_asked():
    box = lambda f: np.array([[10.0 + 0.5 * f, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])  # noqa: E731
    for coast, expected in ((0, []), (1, [1])):
        tr = Box3DTracker(Box3DConfig(min_hits=2, report_coast_frames=coast, motion_model="cv"))
        for f in range(4):
            tr.step(box(f))
        out = tr.step(np.zeros((0, 7)))  # frame 4: the detector misses it
        assert [t for t, _, _ in out] == expected
        if out:
            assert out[0][2] == -1 and abs(out[0][1][0] - box(4)[0, 0]) < 0.1  # the predicted box, no detection


def test_two_stage_association_lets_weak_detections_continue_but_not_start_tracks():
    cfg = Box3DConfig(min_hits=1, birth_min_score=3.0, motion_model="cv")
    tr = Box3DTracker(cfg)
    car = np.array([[10.0, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])
    ghost = np.array([[30.0, 5.0, -0.8, 4.0, 1.6, 1.5, 0.0]])
    assert [t for t, _, _ in tr.step(car, np.array([5.0]))] == [1]
    # Next frame the car scores only 1 (a weak detection) and a weak ghost appears: the car's track goes on, no ghost track.
    out = tr.step(np.concatenate([car, ghost]), np.array([1.0, 1.0]))
    assert [(t, j) for t, _, j in out] == [(1, 0)] and len(tr) == 1


def test_report_min_mean_score_shows_a_track_only_while_its_detections_score_high_on_average():
    box = np.array([[10.0, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])
    for threshold, expected in ((3.0, [[1], [1], [], [1]]), (3.5, [[1], [], [], []])):
        tr = Box3DTracker(Box3DConfig(min_hits=1, report_min_mean_score=threshold, motion_model="cv"))
        # Running means 5, (5 + 1) / 2 = 3, (6 + 1) / 3 = 2.33, (7 + 5) / 4 = 3.
        shown = [[t for t, _, _ in tr.step(box, np.array([s]))] for s in (5.0, 1.0, 1.0, 5.0)]
        assert shown == expected
    # Without scores the rule cannot drop anything.
    tr = Box3DTracker(Box3DConfig(min_hits=1, report_min_mean_score=3.0, motion_model="cv"))
    assert [t for t, _, _ in tr.step(box)] == [1]


def test_trajectory_score_filter_drops_whole_tracks_by_their_mean_score():
    from baselines.kitti3d import trajectory_score_filter

    r = np.zeros(5, BOX_DTYPE)
    r["track_id"] = [1, 1, 2, 2, 3]
    r["score"] = [5.0, 1.0, 2.0, 3.9, 4.0]  # means 3.0, 2.95, 4.0
    assert trajectory_score_filter(r, 3.0)["track_id"].tolist() == [1, 1, 3]
    assert len(trajectory_score_filter(r[:0], 3.0)) == 0


def _filterpy_box_tracker(cfg, frames):
    """The box tracker as it was before vectorising (one filterpy KalmanFilter per track): the reference
    that the lidar-frame default must reproduce exactly (KITTI 0001/0006 gave identical results)."""
    from filterpy.kalman import KalmanFilter

    from baselines.association import associate, gate_threshold, mahalanobis_sq
    from baselines.kitti3d import _wrap, box3d_model

    F, Q, H, R = box3d_model(cfg)
    gate = gate_threshold(cfg.gate_probability, 3)
    tracks, next_id, out = [], 1, []  # track: [kf, id, hits, since_update]
    for boxes in frames:
        z_all = boxes[:, [0, 1, 2, 6, 3, 4, 5]]
        for t in tracks:
            t[0].predict()
            t[0].x[3, 0] = _wrap(t[0].x[3, 0])
        matches, unmatched = np.zeros((0, 2), int), np.arange(len(boxes))
        if tracks and len(boxes):
            S = np.array([t[0].P[:3, :3] + R[:3, :3] for t in tracks])
            a = associate(mahalanobis_sq(np.array([t[0].x[:3, 0] for t in tracks]), S, boxes[:, :3]), gate, cfg.association)
            matches, unmatched = a.matches, a.unmatched_detections
        for i, j in matches:
            kf, z = tracks[i][0], z_all[j].copy()
            d = _wrap(z[3] - kf.x[3, 0])
            z[3] = kf.x[3, 0] + (_wrap(d + np.pi) if abs(d) > np.pi / 2 else d)
            kf.update(z.reshape(7, 1))
            kf.x[3, 0] = _wrap(kf.x[3, 0])
            tracks[i][2] += 1
        for i, t in enumerate(tracks):
            t[3] = 0 if i in set(matches[:, 0].tolist()) else t[3] + 1
        for j in unmatched:
            kf = KalmanFilter(dim_x=10, dim_z=7)
            kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
            kf.x = np.zeros((10, 1))
            kf.x[:7, 0] = z_all[j]
            kf.P = np.diag(list(np.diag(R)) + [cfg.initial_speed_std**2] * 3)
            tracks.append([kf, next_id, 1, 0])
            next_id += 1
        out.append({t[1]: t[0].x[[0, 1, 2, 4, 5, 6, 3], 0].copy() for t in tracks if t[3] == 0 and t[2] >= cfg.min_hits})
        tracks = [t for t in tracks if t[3] <= cfg.max_age]
    return out


def test_lidar_frame_default_tracker_reproduces_the_per_track_filterpy_tracker():
    rng = np.random.default_rng(3)
    frames = []
    for f in range(40):
        cars = [[5.0 + 1.2 * f, 3.0, -0.8, 4.0, 1.7, 1.5, 0.0], [40.0 - 0.8 * f, -4.0, -0.8, 4.2, 1.8, 1.5, np.pi],
                [20.0, 8.0 + 0.3 * f, -0.8, 4.5, 1.9, 1.6, np.pi / 2]]
        keep = [f % 7 != 3, f < 25, f >= 8]  # a missed frame now and then, a car leaving, a car arriving
        b = np.array([c for c, k in zip(cars, keep) if k])
        b[:, :3] += rng.normal(0, 0.15, (len(b), 3))
        b[:, 6] += rng.normal(0, 0.05, len(b)) + np.pi * (rng.random(len(b)) < 0.1)  # some headings flipped
        if f % 5 == 0:
            b = np.concatenate([b, [[rng.uniform(0, 50), rng.uniform(-15, 15), -0.8, 4.0, 1.7, 1.5, 0.0]]])  # a false box
        frames.append(b)
    cfg = Box3DConfig()
    assert cfg.motion_model == "auto"  # the default: CV in the lidar frame
    reference = _filterpy_box_tracker(cfg, frames)
    tr = Box3DTracker(cfg)
    for f, b in enumerate(frames):
        got = {t: box for t, box, _ in tr.step(b, np.full(len(b), 5.0))}
        assert sorted(got) == sorted(reference[f]), f
        for t in got:
            np.testing.assert_allclose(got[t], reference[f][t], atol=1e-9)
    assert sum(len(r) for r in reference) > 60  # the scene exercised reporting


def test_existence_log_odds_confirm_a_strong_detection_at_once_and_a_weak_track_never():
    """Existence: log-odds per detection 1.0 * (score - 1); confirmed at 2.94; a frame without a detection costs 2."""
    cfg = Box3DConfig(min_hits=1, max_age=5, motion_model="cv", score_offset=1.0, confirm_log_odds=2.94, miss_log_odds=-2.0)
    car = lambda f: np.array([[10.0 + 0.5 * f, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])  # noqa: E731
    tr = Box3DTracker(cfg)
    assert [t for t, _, _ in tr.step(car(0), np.array([9.0]))] == [1]  # log-odds 8: shown from its first frame
    tr = Box3DTracker(cfg)
    # Score 2.5 -> +1.5 a frame: shown from the second frame (3.0), not after a miss (1.0), again once back at 2.5 + 1.5 = 4.0.
    shown = [[t for t, _, _ in tr.step(*((car(f), np.array([2.5])) if f != 2 else (np.zeros((0, 7)), np.zeros(0))))] for f in range(5)]
    assert shown == [[], [1], [], [], [1]]
    assert tr.log_odds[0] == pytest.approx(1.5 + 1.5 - 2.0 + 1.5 + 1.5)
    tr = Box3DTracker(cfg)
    shown = [tr.step(car(f), np.array([0.5])) for f in range(8)]  # a low-scoring ghost: its log-odds only fall
    assert all(not s for s in shown) and tr.log_odds[0] == pytest.approx(-4.0)
    # The cap: after a long run of strong detections the track still fades within a few misses.
    tr = Box3DTracker(cfg.model_copy(update={"max_log_odds": 6.0}))
    for f in range(10):
        tr.step(car(f), np.array([9.0]))
    assert tr.log_odds[0] == 6.0
    # Without scores every detection is certain (the rule cannot drop anything).
    assert [t for t, _, _ in Box3DTracker(cfg).step(car(0))] == [1]


def test_score_aware_noise_trusts_a_confident_detection_more():
    """R scales by exp(-2 * slope * (score - ref)): a high-scoring detection pulls the box nearly onto it, a weak one barely."""
    cfg = Box3DConfig(min_hits=1, motion_model="cv", position_std=0.3, score_noise_slope=0.5, score_noise_ref=2.0)
    start = np.array([[10.0, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])
    moved = start + [[0.0, 0.6, 0, 0, 0, 0, 0]]  # 0.6 m to the side
    def pull(cfg, score):
        tr = Box3DTracker(cfg)
        for _ in range(6):
            tr.step(start, np.array([2.0]))  # at the reference score: R as configured
        ((_, box, _),) = tr.step(moved, np.array([score]))
        return box[1] / 0.6

    plain = pull(cfg.model_copy(update={"score_noise_slope": 0.0}), 8.0)
    assert pull(cfg, 2.0) == pytest.approx(plain, abs=1e-12)
    assert pull(cfg, 8.0) > 0.95 > plain and pull(cfg, -4.0) < 0.05 < plain
    # Without scores every detection has R as configured.
    tr = Box3DTracker(cfg)
    assert tr._measurement_noise(np.array([np.inf])) is None


def test_detection_box_output_and_per_type_settings(calib_file):
    tr = Box3DTracker(Box3DConfig(min_hits=1, motion_model="cv", output_box="detection"))
    car = np.array([[10.0, 0.0, -0.8, 4.0, 1.6, 1.5, 0.0]])
    for f in range(4):
        tr.step(car + [[0.5 * f, 0, 0, 0, 0, 0, 0]])
    flipped = car + [[2.2, 0.1, 0, 0, 0, 0, np.pi]]  # the detector turned its heading round
    (_, box, j), = tr.step(flipped)
    np.testing.assert_allclose(box[:6], flipped[0, :6])  # the detection's box, not the filter's
    assert j == 0 and abs(box[6]) < 1e-9  # its heading taken the track's way round
    calib = read_calib(calib_file)
    cfg = Box3DConfig(min_hits=3, per_type={"Pedestrian": {"min_hits": 1, "still_model": "slow"}})
    assert cfg.for_type("Pedestrian").min_hits == 1 and cfg.for_type("Car") is cfg
    assert Box3DConfig(**cfg.model_dump()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        Box3DConfig(per_type={"Car": {"bogus": 1}})
    rows = np.concatenate([_camera_rows(f, car + [[0.5 * f, 0, 0, 0, 0, 0, 0]], calib, t) for f in range(2) for t in ("Car", "Pedestrian")])
    res = track_detections(rows, calib, cfg)
    assert res["type"].tolist() == ["Pedestrian", "Pedestrian"]  # the car needs three hits, the pedestrian one


def test_score_calibration_recovers_a_known_logistic_and_noise_slope(calib_file):
    from baselines.calibrate import fit_scores

    calib = read_calib(calib_file)
    rng = np.random.default_rng(0)
    rows, labels = [], []
    for f in range(150):
        gt = np.array([[12.0 + 0.3 * f % 20, 4.0 * k - 6.0, -0.8, 4.0, 1.6, 1.5, 0.0] for k in range(4)])
        lab = _camera_rows(f, gt, calib, track_ids=np.arange(4))
        lab["truncated"], lab["occluded"] = 0, 0
        labels.append(lab)
        # Real detections: score ~ U(0, 10), centre std 0.4 * exp(-0.15 * (score - 2)); false ones: score ~ U(-2, 4), 30 m away.
        s = rng.uniform(0, 10, 4)
        std = 0.4 * np.exp(-0.15 * (s - 2.0))
        det = gt.copy()
        det[:, :2] += rng.normal(size=(4, 2)) * std[:, None]
        ghost = np.array([[40.0, rng.uniform(-5, 5), -0.8, 4.0, 1.6, 1.5, 0.0]])
        rows += [_camera_rows(f, det, calib, score=s), _camera_rows(f, ghost, calib, score=rng.uniform(-2, 4))]
    dets = np.concatenate(rows)
    # The false detections' scores overlap the real ones' on 0..4: P(real | s) = 4 * 0.1 / (4 * 0.1 + 1 / 6) for s in (0, 4).
    fit = fit_scores(dets, calib, np.concatenate(labels), "Car", noise_ref=2.0)
    assert (fit["real"], fit["false"], fit["ignored"]) == (600, 150, 0)
    assert fit["detection_probability"] == 1.0
    assert fit["score_noise_slope"] == pytest.approx(0.15, abs=0.03)
    assert fit["position_std"] == pytest.approx(0.4, rel=0.1)
    # Logistic: log-odds zero somewhere inside the overlap, rising with the score.
    assert 0.0 < fit["score_offset"] < 4.0 and fit["score_scale"] > 0.5


PRESET = Path(__file__).resolve().parents[1] / "baselines" / "presets" / "kitti_pointrcnn_car.json"


@pytest.mark.skipif(not DATA.is_dir(), reason="shared KITTI tracking files not present")
def test_pointrcnn_preset_is_what_sequence_0006_gives_and_runs_from_the_cli(tmp_path):
    """The preset's calibration is the fit on 0006 (the tuning sequence; 0001 is held out), rounded."""
    import json

    from baselines.calibrate import fit_scores
    from trackcmp.cli import app

    cfg = Box3DConfig(**json.loads(PRESET.read_text()))
    s = "0006"
    fit = fit_scores(read_detections(DATA / "pointrcnn" / "Car" / f"{s}.txt"), read_calib(DATA / "calib" / f"{s}.txt"),
                     read_labels(DATA / "label_02" / f"{s}.txt"), "Car", noise_ref=cfg.score_noise_ref)
    assert cfg.score_scale == pytest.approx(fit["score_scale"], abs=0.01)
    assert cfg.score_offset == pytest.approx(fit["score_offset"], abs=0.01)
    assert cfg.score_noise_slope == pytest.approx(fit["score_noise_slope"], abs=0.02)
    assert cfg.position_std == pytest.approx(fit["position_std"], abs=0.03)
    out = tmp_path / "0006.txt"
    r = CliRunner().invoke(app, ["track", "--detections", str(DATA / "pointrcnn" / "Car"), "--calib", str(DATA / "calib" / f"{s}.txt"),
                                 "--labels", str(DATA / "label_02"), "--out", str(out), "--config", str(PRESET)])
    assert r.exit_code == 0, r.output
    mota, idf1 = (float(r.output.split(k)[1].split()[0]) for k in ("MOTA", "IDF1"))
    assert mota > 0.93 and idf1 > 0.95  # the plain defaults give 0.906 / 0.857 on 0006
