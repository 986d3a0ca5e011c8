"""The simulator's KITTI-format detection export, and tracking it in the world frame from the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from trackcmp.cli import app


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from trackcmp.simulate import DrivingConfig, simulate

    root = tmp_path_factory.mktemp("drive")
    seq = simulate(DrivingConfig(frames=40, seed=2), root / "d.tcseq", raw=True, progress=False)
    return root, seq


def test_export_matches_the_simulator_objects_and_noise(drive):
    from baselines.boxes import bev_distance
    from trackcmp.odometry import read_pose_file
    from trackcmp.readers.kitti_tracking import boxes_to_lidar, read_calib, read_detections, read_labels
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.detections import DetectorNoise, export_detections

    root, seq_path = drive
    out = root / "kitti"
    s = export_detections(seq_path, out, DetectorNoise(view="all", false_positives_per_frame=0.0, detect_probability=1.0))
    cal = read_calib(out / "calib" / "0000.txt")
    lab, det = read_labels(out / "label_02" / "0000.txt"), read_detections(out / "detections" / "0000.txt")
    poses, _ = read_pose_file(out / "poses" / "0000.txt")
    seq = Sequence(seq_path)
    assert len(poses) == seq.frames == 40 and s["labels"] == len(lab) > 40
    # A label's centre carried into the world by the true pose is its simulator object's centre.
    f = int(lab["frame"][0])
    b = boxes_to_lidar(lab[lab["frame"] == f], cal)
    w = b[:, :3] @ poses[f][:3, :3].T + poses[f][:3, 3]
    objs = seq.objects(f)
    for tid, p in zip(lab["track_id"][lab["frame"] == f], w):
        o = objs[objs["id"] == tid][0]
        assert np.hypot(p[0] - o["x"], p[1] - o["y"]) < 1e-3
    # Every detectable label is detected, with centre errors of about the documented std (0.25 m per axis + range term).
    dl, dd = lab[np.isin(lab["type"], ["Car", "Pedestrian", "Cyclist"])], det
    errs = []
    for f in range(40):
        g, h = boxes_to_lidar(dl[dl["frame"] == f], cal), boxes_to_lidar(dd[dd["frame"] == f], cal)
        if len(g) and len(h):
            errs += list(bev_distance(g, h).min(1))
    e = np.array(errs)
    assert len(det) == len(dl) and 0.2 < np.median(e) < 0.5


def test_cli_exports_and_tracks_with_true_poses_and_kiss_icp(drive):
    root, seq_path = drive
    out = root / "cli"
    r = CliRunner().invoke(app, ["simulate", "detections", str(seq_path), "--out", str(out), "--view", "all"])
    assert r.exit_code == 0, r.output
    args = ["track", "--detections", str(out / "detections"), "--calib", str(out / "calib" / "0000.txt"),
            "--labels", str(out / "label_02"), "--out", str(root / "res.txt"), "--overwrite"]
    r = CliRunner().invoke(app, args + ["--poses", str(out / "poses" / "0000.txt")])
    assert r.exit_code == 0, r.output
    assert "tracked in the poses from" in r.output and "Car: MOTA" in r.output and "ms per frame" in r.output
    first = r.output
    # The same poses as a TUM file give the same tracks.
    from trackcmp.odometry import read_pose_file, write_tum

    P, _ = read_pose_file(out / "poses" / "0000.txt")
    write_tum(root / "poses.tum", P, np.arange(len(P)) * 0.1)
    r = CliRunner().invoke(app, args + ["--poses", str(root / "poses.tum")])
    assert r.exit_code == 0, r.output
    assert [ln for ln in r.output.splitlines() if ln.startswith("Car:")] == [ln for ln in first.splitlines() if ln.startswith("Car:")]
    r = CliRunner().invoke(app, args + ["--odometry", str(seq_path), "--min-z", "-1.5", "--max-elevation", "1"])
    assert r.exit_code == 0, r.output
    assert "KISS-ICP poses" in r.output
    r = CliRunner().invoke(app, args + ["--poses", str(out / "poses" / "0000.txt"), "--odometry", str(seq_path)])
    assert r.exit_code == 2 and "not both" in r.output
