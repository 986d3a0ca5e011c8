"""KITTI tracking labels attached to a lidar sequence: placement, classes, DontCare, fit checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trackcmp.evaluation import EvaluationConfig, evaluate
from trackcmp.geometry import GridGeometry
from trackcmp.kitti_labels import (KITTI_CLASSES, LabelFitError, attach_kitti_labels, objects_per_frame, surface_labels)
from trackcmp.readers.kitti_tracking import read_calib, read_labels
from trackcmp.sequence import SURFACE_OBJECT, Sequence, SequenceWriter

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti-tracking-format"
G = GridGeometry.centred(20.0, 0.2)
CALIB_TEXT = """P0: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0
P1: 7.215377e+02 0 6.095593e+02 -3.875744e+02 0 7.215377e+02 1.728540e+02 0 0 0 1 0
P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03
P3: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03
R_rect 0.9999239 0.00983776 -0.007445048 -0.009869795 0.9999421 -0.004278459 0.007402527 0.004351614 0.9999631
Tr_velo_cam 0.007533745 -0.9999714 -0.000616602 -0.004069766 0.01480249 0.0007280733 -0.9998902 -0.07631618 0.9998621 0.00752379 0.01480755 -0.2717806
Tr_imu_velo 0.9999976 0.0007553071 -0.002035826 -0.8086759 -0.0007854027 0.9998898 -0.01482298 0.3195559 0.002024406 0.01482454 0.9998881 -0.7997231
"""


def _recording(path, n, occupied=None):
    """A static-sensor 'recording': everything visible, occupied where given (list of (rows, cols) masks)."""
    with SequenceWriter(path, G, frame_rate_hz=10.0, overwrite=True, sensor={"moving": False}) as w:
        for t in range(n):
            grid = np.zeros((2,) + G.shape, np.uint8)
            grid[0] = 1
            if occupied is not None:
                grid[1] = occupied[t]
            w.append(grid, t / 10.0, pose=(0.0, 0.0, 0.0))
    return path


def _label_line(frame, track, kind, calib, centre_velo, l, w, h, yaw_velo):
    """A KITTI label line for a box given in the lidar frame, converted by hand with the calibration matrices."""
    M = calib.velo_to_rect
    centre = M[:3, :3] @ np.asarray(centre_velo, float) + M[:3, 3]
    b = centre + np.array([0.0, h / 2, 0.0])  # KITTI gives the bottom centre: half the height down the camera's y
    d = M[:3, :3] @ np.array([np.cos(yaw_velo), np.sin(yaw_velo), 0.0])
    ry = np.arctan2(-d[2], d[0])
    return f"{frame} {track} {kind} 0 0 0 100 100 200 200 {h} {w} {l} {b[0]:.6f} {b[1]:.6f} {b[2]:.6f} {ry:.6f}\n"


def test_a_box_in_the_camera_frame_lands_on_the_right_cells(tmp_path):
    calib_file = tmp_path / "calib.txt"
    calib_file.write_text(CALIB_TEXT)
    calib = read_calib(calib_file)
    labels = tmp_path / "labels.txt"
    # A car 4 x 2 m centred 6 m ahead, 2 m left; a pedestrian behind it (hidden by it from the sensor).
    labels.write_text(_label_line(0, 3, "Car", calib, (6.0, 2.0, -0.9), 4.0, 2.0, 1.6, 0.0)
                      + _label_line(0, 4, "Pedestrian", calib, (9.0, 3.0, -0.9), 0.6, 0.6, 1.7, 0.0)
                      + "0 -1 DontCare -1 -1 -10 700 150 800 250 -1000 -1000 -1000 -10 -1 -1 -1\n")
    rec = _recording(tmp_path / "r.tcseq", 2)
    done = attach_kitti_labels(rec, labels, calib_file, check_fit=False)
    assert done["objects"] == 2 and done["dontcare"] == 1
    seq = Sequence(rec)
    assert seq.object_classes == KITTI_CLASSES and seq.ignore is not None
    objs = seq.objects(0)
    car = objs[objs["id"] == 3][0]
    assert KITTI_CLASSES[car["cls"]] == "car"
    assert car["x"] == pytest.approx(6.0, abs=1e-3) and car["y"] == pytest.approx(2.0, abs=1e-3)
    assert car["length"] == pytest.approx(4.0) and car["width"] == pytest.approx(2.0) and abs(car["yaw"]) < 1e-3
    lab = np.asarray(seq.surface[0])
    k = int(np.flatnonzero(objs["id"] == 3)[0])
    rr, cc = np.nonzero(lab == SURFACE_OBJECT + k)
    x = (cc - G.sensor_col) * 0.2
    y = (rr - G.sensor_row) * 0.2
    near_face = np.isclose(x, 4.0) & (y >= 1.0 - 1e-9) & (y <= 3.0 + 1e-9)
    side_face = np.isclose(y, 1.0) & (x >= 4.0 - 1e-9) & (x <= 8.0 + 1e-9)
    assert (near_face | side_face).all()  # only the two faces the sensor looks at, nothing of the far sides
    assert near_face.sum() >= 9 and side_face.sum() >= 19
    ped = int(np.flatnonzero(objs["id"] == 4)[0])
    assert (lab == SURFACE_OBJECT + ped).any()  # traced alone: its surface is there though the car hides it
    ign = np.asarray(seq.ignore[0]) > 0
    assert ign.any() and ((np.nonzero(ign)[1] - G.sensor_col) > 0).all()  # DontCare lies ahead, in the camera's view
    assert not np.asarray(seq.ignore[1]).any()
    # DontCare cells are left out of scores: an evaluation counts fewer visible cells than the grid has.
    res, _ = evaluate(seq, {"none": _Zero()}, EvaluationConfig(shown=1, hidden=1, bootstrap=0), progress=False)
    scored = res["trackers"]["none"]["metrics"]["visible"]["cells_scored"][0]
    assert scored == G.rows * G.cols - int(ign.sum())


class _Zero:
    name = "none"

    def reset(self, geometry):
        pass

    def step(self, frame, egomotion=None):
        return np.zeros(G.shape, np.float32)


def test_label_file_longer_than_the_recording_and_a_wrong_calibration_are_refused(tmp_path):
    calib_file = tmp_path / "calib.txt"
    calib_file.write_text(CALIB_TEXT)
    calib = read_calib(calib_file)
    labels = tmp_path / "labels.txt"
    labels.write_text(_label_line(5, 1, "Car", calib, (6.0, 2.0, -0.9), 4.0, 2.0, 1.6, 0.0))
    rec = _recording(tmp_path / "r.tcseq", 3)
    with pytest.raises(LabelFitError, match="labels run to frame 5 but .* has 3 frames"):
        attach_kitti_labels(rec, labels, calib_file)
    assert Sequence(rec).surface is None  # nothing written
    bad = tmp_path / "bad.txt"
    bad.write_text(CALIB_TEXT.replace("Tr_velo_cam 0.007533745 -0.9999714 -0.000616602", "Tr_velo_cam 1 0 0")
                   .replace("-0.004069766 0.01480249 0.0007280733 -0.9998902", "0 0 1 0")
                   .replace("-0.07631618 0.9998621 0.00752379 0.01480755", "0 0 0 1"))
    with pytest.raises(LabelFitError, match="forward axis"):
        attach_kitti_labels(rec, labels, bad)


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/kitti-tracking-format is absent")
def test_real_kitti_labels_0001_classes_placement_and_fit(tmp_path):
    labels_file, calib_file = DATA / "label_02" / "0001.txt", DATA / "calib" / "0001.txt"
    labels, calib = read_labels(labels_file), read_calib(calib_file)
    n = int(labels["frame"].max()) + 1
    poses = np.zeros((n, 3))
    objects = objects_per_frame(labels, calib, poses, 10.0)
    kinds = {KITTI_CLASSES[c] for o in objects for c in o["cls"]}
    assert {"car", "van", "truck", "pedestrian", "misc"} <= kinds and "dontcare" not in kinds
    assert sum(len(o) for o in objects) == int((labels["type"] != "DontCare").sum())
    cars = np.concatenate(objects)
    assert np.median(cars["x"]) > 3.0  # labelled boxes lie ahead of the lidar (the camera looks forward)
    # A recording whose occupancy is where the boxes' surfaces are fits; an empty one does not.
    occ = [(surface_labels(objects[t], poses[t], G) >= SURFACE_OBJECT).astype(np.uint8) for t in range(n)]
    good = _recording(tmp_path / "good.tcseq", n, occ)
    done = attach_kitti_labels(good, labels_file, calib_file)
    assert done["boxes_checked"] >= 20 and done["boxes_on_returns"] >= 0.9 * done["boxes_checked"]
    empty = _recording(tmp_path / "empty.tcseq", n)
    with pytest.raises(LabelFitError, match="do not belong to this recording"):
        attach_kitti_labels(empty, labels_file, calib_file)
    res, _ = evaluate(Sequence(good), {"none": _Zero()}, EvaluationConfig(max_windows=5, bootstrap=0), progress=False)
    assert "occluded" in res["trackers"]["none"]["metrics"] and res["truth_kind"] == "visible-surface"


def test_velocities_from_a_tracks_consecutive_boxes_hand_computed(tmp_path):
    """A car labelled at x = 6, 7, 9 m (lidar frame, static sensor, 10 Hz) on frames 0, 1, 2 and a pedestrian
    seen once: the car's velocity is its displacement to the next labelled frame (10 then 20 m/s), its last
    frame keeps the previous one (20 m/s); a track of one box has no neighbour (0)."""
    calib_file = tmp_path / "calib.txt"
    calib_file.write_text(CALIB_TEXT)
    calib = read_calib(calib_file)
    labels = tmp_path / "labels.txt"
    labels.write_text("".join(_label_line(f, 3, "Car", calib, (x, 2.0, -0.9), 4.0, 2.0, 1.6, 0.0) for f, x in ((0, 6.0), (1, 7.0), (2, 9.0)))
                      + _label_line(1, 4, "Pedestrian", calib, (9.0, 3.0, -0.9), 0.6, 0.6, 1.7, 0.0))
    objs = objects_per_frame(read_labels(labels), calib, np.zeros((3, 3)), 10.0)
    car = [o[o["id"] == 3][0] for o in objs]
    np.testing.assert_allclose([c["vx"] for c in car], [10.0, 20.0, 20.0], atol=1e-4)  # the label text rounds the boxes
    np.testing.assert_allclose([c["vy"] for c in car], [0.0, 0.0, 0.0], atol=1e-4)
    walker = objs[1][objs[1]["id"] == 4][0]
    assert walker["vx"] == 0.0 and walker["vy"] == 0.0
