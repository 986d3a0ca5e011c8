"""The sequence format: round trips, windows, atomic writes, bad input, and `trackcmp info`."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from trackcmp import se2
from trackcmp.cli import app
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_DTYPE, Sequence, SequenceFormatError, SequenceWriter

G = GridGeometry.centred(2.0, 0.2)  # 11 x 11


def frame(i, n=11):
    g = np.zeros((2, n, n), np.uint8)
    g[0, :, : 1 + i % n] = 1
    g[1, i % n, 0] = 1
    return g


def objects(i):
    o = np.zeros(2, OBJECT_DTYPE)
    o["id"] = [7, 9]
    o["cls"] = [0, 3]
    o["x"] = [i * 1.0, -i * 0.5]
    o["vx"] = [8.0, -4.0]
    o["length"], o["width"] = [4.5, 0.5], [1.8, 0.5]
    return o[: 1 + i % 2]


def write(path, n=6, **kw):
    with SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=True, has_objects=True, provenance={"made_by": "test"}, **kw) as w:
        for i in range(n):
            w.append(frame(i), i / 8.0, pose=(0.1 * i, 0.0, 0.05 * i), truth=frame(i)[1], objects=objects(i))
    return Sequence(path)


def test_round_trip(tmp_path):
    seq = write(tmp_path / "a.tcseq")
    assert len(seq) == 6 and seq.geometry == G and seq.frame_rate_hz == 8.0
    np.testing.assert_array_equal(seq.grids[3], frame(3))
    np.testing.assert_array_equal(seq.truth[5], frame(5)[1])
    np.testing.assert_allclose(seq.times, np.arange(6) / 8.0)
    np.testing.assert_allclose(seq.poses[:, 0], 0.1 * np.arange(6))
    np.testing.assert_allclose(seq.egomotion, se2.egomotion_from_poses(seq.poses))
    for i in range(6):
        np.testing.assert_array_equal(seq.objects(i), objects(i))
    assert seq.provenance == {"made_by": "test"}
    assert not (tmp_path / "a.tcseq.partial").exists()


def test_windows(tmp_path):
    seq = write(tmp_path / "a.tcseq", n=10)
    w = seq.window(4, 3)
    assert len(w) == 3 and w.start == 4
    np.testing.assert_array_equal(w.grids, np.stack([frame(i) for i in (4, 5, 6)]))
    np.testing.assert_array_equal(w.occupancy, w.grids[:, 1])
    assert [len(o) for o in w.objects] == [1, 2, 1]
    starts = [w.start for w in seq.windows(4, stride=3)]
    assert starts == [0, 3, 6]
    with pytest.raises(IndexError, match="outside frames 0..9"):
        seq.window(8, 3)


def test_egomotion_alone_integrates_poses(tmp_path):
    ego = np.array([1.0, 0.0, np.pi / 2])
    with SequenceWriter(tmp_path / "e.tcseq", G, frame_rate_hz=10.0) as w:
        w.append(frame(0), 0.0, pose=(0.0, 0.0, 0.0))
        w.append(frame(1), 0.1, egomotion=ego)
    seq = Sequence(tmp_path / "e.tcseq")
    np.testing.assert_allclose(seq.egomotion[1], ego)
    np.testing.assert_allclose(se2.egomotion_from_poses(seq.poses)[1], ego, atol=1e-12)


def test_still_tolerance_is_half_a_cell_at_the_farthest_cell():
    m, rad = GridGeometry.static_default().still_tolerance()  # 101 x 101 at 0.2 m: corners 10 m x 10 m off
    assert m == pytest.approx(0.1)
    assert rad == pytest.approx(0.1 / np.hypot(10.0, 10.0))  # 0.41 deg moves the corner cell by 0.1 m


@pytest.mark.parametrize("poses, sensor, moves", [
    ([(0.0, 0.0, 0.0), (0.02, -0.01, 0.002), (-0.01, 0.015, -0.003)], None, False),  # registration jitter, standing still
    ([(0.0, 0.0, 0.0), (0.06, 0.0, 0.0), (0.12, 0.0, 0.0)], None, True),  # 0.12 m: more than half a 0.2 m cell
    ([(0.0, 0.0, 0.0), (0.0, 0.0, 0.1), (0.0, 0.0, 0.2)], None, True),  # turning on the spot: corners move 0.28 m
    ([(0.0, 0.0, 0.0), (0.0, 0.0, 2 * np.pi - 0.001), (0.0, 0.0, 0.0)], None, False),  # a wrapped yaw is no turn
    ([(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0)], {"moving": False}, False),  # the metadata's flag decides
])
def test_sensor_moves_by_half_a_cell_or_the_flag(tmp_path, poses, sensor, moves):
    with SequenceWriter(tmp_path / "m.tcseq", G, frame_rate_hz=10.0, sensor=sensor) as w:
        for i, p in enumerate(poses):
            w.append(frame(i), 0.1 * i, pose=p)
    seq = Sequence(tmp_path / "m.tcseq")
    assert seq.sensor_moves is moves
    from deeptracking.data import is_moving
    from trackcmp.evaluation import sensor_moves

    assert sensor_moves(seq) is moves and is_moving(seq) is moves  # one rule for the evaluator and the trainer


def test_scans_and_clouds_round_trip(tmp_path):
    angles = np.linspace(-1, 1, 5)
    with SequenceWriter(tmp_path / "r.tcseq", G, frame_rate_hz=10.0, scan_angles=angles, store_clouds=True) as w:
        w.append(frame(0), 0.0, pose=(0, 0, 0), scan=[1, 2, 3, 4, np.inf], cloud=np.ones((3, 3)))
        w.append(frame(1), 0.1, pose=(0, 0, 0), scan=[5, 5, 5, 5, 5], cloud=np.zeros((2, 4)))
    seq = Sequence(tmp_path / "r.tcseq")
    np.testing.assert_allclose(seq.scan_angles, angles)
    assert np.isinf(seq.scans[0, 4]) and seq.window(1, 1).scans[0, 0] == 5
    assert seq.cloud(0).shape == (3, 4) and seq.cloud(1).shape == (2, 4)
    assert "5 beams" in seq.summary() and "3D clouds" in seq.summary()


def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "x.tcseq"
    with pytest.raises(RuntimeError):
        with SequenceWriter(path, G, frame_rate_hz=8.0) as w:
            w.append(frame(0), 0.0, pose=(0, 0, 0))
            raise RuntimeError("crash mid-run")
    assert not path.exists() and not (tmp_path / "x.tcseq.partial").exists()


def test_overwrite_is_explicit_and_replaces_whole(tmp_path):
    path = tmp_path / "a.tcseq"
    write(path, n=6)
    with pytest.raises(FileExistsError, match="overwrite"):
        SequenceWriter(path, G, frame_rate_hz=8.0)
    write(path, n=3, overwrite=True)
    assert len(Sequence(path)) == 3


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(grid=np.zeros((2, 5, 5), np.uint8)), "grid of shape \\(2, 11, 11\\) expected"),
        (dict(grid=np.zeros((2, 11, 11), np.float32)), "bool or unsigned integer"),
        (dict(grid=np.full((2, 11, 11), 3, np.uint8)), "values must be 0 or 1"),
        (dict(grid=np.stack([np.zeros((11, 11)), np.ones((11, 11))]).astype(np.uint8)), "occupancy must lie within visibility"),
        (dict(pose=None), "missing pose"),
        (dict(pose=(0, np.nan, 0)), "three finite numbers"),
        (dict(time_s=0.0), "not after the previous"),
        (dict(truth=None), "expects ground truth"),
    ],
)
def test_bad_frames_are_named_and_do_not_corrupt(tmp_path, kwargs, match):
    path = tmp_path / "b.tcseq"
    w = SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=True)
    w.append(frame(0), 0.0, pose=(0, 0, 0), truth=frame(0)[1])
    args = dict(grid=frame(1), time_s=0.125, pose=(0, 0, 0), truth=frame(1)[1])
    args.update(kwargs)
    with pytest.raises((ValueError, TypeError), match=match):
        w.append(args.pop("grid"), args.pop("time_s"), **args)
    # The writer is still usable and the bad frame left no trace.
    w.append(frame(1), 0.125, pose=(0, 0, 0), truth=frame(1)[1])
    w.close()
    seq = Sequence(path)
    assert len(seq) == 2 and len(seq.truth) == 2


def test_empty_writer_is_an_error(tmp_path):
    w = SequenceWriter(tmp_path / "e.tcseq", G, frame_rate_hz=8.0)
    with pytest.raises(ValueError, match="no frames"):
        w.close()
    assert not (tmp_path / "e.tcseq").exists()


def test_foreign_truncated_and_future_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        Sequence(tmp_path / "missing")
    (tmp_path / "plain").mkdir()
    with pytest.raises(SequenceFormatError, match="no meta.json"):
        Sequence(tmp_path / "plain")
    (tmp_path / "file.bin").write_bytes(b"\x00" * 10)
    with pytest.raises(SequenceFormatError, match="not a trackcmp sequence"):
        Sequence(tmp_path / "file.bin")

    path = tmp_path / "a.tcseq"
    write(path)
    meta = json.loads((path / "meta.json").read_text())

    (path / "meta.json").write_text("{not json")
    with pytest.raises(SequenceFormatError, match="not valid JSON"):
        Sequence(path)
    (path / "meta.json").write_text(json.dumps(dict(meta, format="something-else")))
    with pytest.raises(SequenceFormatError, match="format is 'something-else'"):
        Sequence(path)
    (path / "meta.json").write_text(json.dumps(dict(meta, version=99)))
    with pytest.raises(SequenceFormatError, match="format version 99"):
        Sequence(path)
    (path / "meta.json").write_text(json.dumps(meta))
    assert len(Sequence(path)) == 6

    data = (path / "grids.npy").read_bytes()
    (path / "grids.npy").write_bytes(data[: len(data) - 50])
    with pytest.raises(SequenceFormatError, match="grids.npy is truncated"):
        Sequence(path)
    (path / "grids.npy").unlink()
    with pytest.raises(SequenceFormatError, match="grids.npy is missing"):
        Sequence(path)


def test_se2_conventions_hand_computed():
    # The sensor drives 1 m forward and turns left by 90 deg.  A landmark 2 m ahead of the old pose
    # is then 1 m ahead in the old heading, which is now to the right: (0, -1) in the new frame.
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2]])
    ego = se2.egomotion_from_poses(poses)
    np.testing.assert_allclose(ego[0], [0, 0, 0])
    np.testing.assert_allclose(se2.apply(ego[1], [[2.0, 0.0]]), [[0.0, -1.0]], atol=1e-12)
    T = np.array([0.3, -1.2, 2.5])
    np.testing.assert_allclose(se2.compose(T, se2.inverse(T)), [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(se2.from_matrix(se2.to_matrix(T)), T)
    M = np.eye(4)
    M[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    M[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(se2.from_matrix(M), [1, 2, np.pi / 2])
    with pytest.raises(ValueError, match="\\(x, y, yaw\\)"):
        se2.compose([1, 2], T)


def test_info_command(tmp_path):
    write(tmp_path / "a.tcseq")
    runner = CliRunner()
    result = runner.invoke(app, ["info", str(tmp_path / "a.tcseq")])
    assert result.exit_code == 0, result.output
    assert "frames     6 at 8 Hz" in result.output
    assert "11 x 11 cells at 0.2 m" in result.output
    assert "objects (9 object-frames)" in result.output
    result = runner.invoke(app, ["info", str(tmp_path / "nope")])
    assert result.exit_code == 2 and "no such sequence" in result.output
