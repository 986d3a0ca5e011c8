"""Never lose a user's data (issue 14): the output policy, unique temporary names, bounds, clear errors.

Each case of the issue's *Why* is a test here; they failed on the main branch before the fix.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fakes import TINY_CALIB

from trackcmp import __version__
from trackcmp.cli import app
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import Sequence, SequenceWriter

G = GridGeometry.centred(4.0, 0.5)  # 9 x 9 cells


def run(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env=env)


def error_line(r) -> str:
    """The single line an expected failure prints (asserting that there is one and no traceback)."""
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert "Traceback" not in r.output, r.output
    errors = [ln for ln in lines if ln.startswith("trackcmp: error:")]
    assert len(errors) == 1, r.output
    return errors[0]


def tiny_sequence(path, frames=12, *, overwrite=False, shift=0) -> Path:
    with SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=True, overwrite=overwrite) as w:
        for t in range(frames):
            g = np.zeros((2,) + G.shape, np.uint8)
            g[0] = 1
            g[1, (t + shift) % 9, 3:5] = 1
            w.append(g, t / 8.0, pose=(0.0, 0.0, 0.0), truth=g[1].copy())
    return Path(path)


def tree_digest(root: Path) -> dict:
    """Every file under root with its bytes' hash: a snapshot to compare before/after."""
    root = Path(root)
    if root.is_file():
        return {".": hashlib.sha256(root.read_bytes()).hexdigest()}
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def carmen_log(path: Path, frames=200, *, compress=True, seed=0) -> Path:
    """A synthetic CARMEN log: FLASER lines of a robot driving along a 10 x 6 m room."""
    rng = np.random.default_rng(seed)
    lines = []
    angles = np.linspace(-np.pi / 2, np.pi / 2, 181)
    for i in range(frames):
        x, y, th = 2.0 + 0.02 * i, 3.0 + 0.01 * i, 0.002 * i
        a = th + angles
        with np.errstate(divide="ignore"):
            dx = np.where(np.cos(a) > 0, (10 - x) / np.cos(a), np.where(np.cos(a) < 0, -x / np.cos(a), np.inf))
            dy = np.where(np.sin(a) > 0, (6 - y) / np.sin(a), np.where(np.sin(a) < 0, -y / np.sin(a), np.inf))
        r = np.minimum(dx, dy) + rng.normal(0, 0.01, a.size)
        t = 100.0 + 0.1 * i
        lines.append("FLASER 181 " + " ".join(f"{v:.3f}" for v in r) + f" {x:.4f} {y:.4f} {th:.5f} {x:.4f} {y:.4f} {th:.5f} {t:.3f} host {t:.3f}")
    text = ("\n".join(lines) + "\n").encode()
    path.write_bytes(gzip.compress(text) if compress else text)
    return path


def truncated(src: Path, dst: Path, fraction=0.6) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def pcd_folder(d: Path, frames=3) -> Path:
    from trackcmp.readers.pcd import write_pcd

    d.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(frames):
        write_pcd(d / f"{i:04d}.pcd", rng.uniform(-8, 8, (400, 4)).astype(np.float32))
    return d


def no_partials(root: Path) -> bool:
    return not [p for p in Path(root).rglob("*") if ".partial" in p.name]


# ---------------------------------------------------------------------------------------------
# --overwrite deletes whatever --out names


def test_simulate_overwrite_refuses_an_unrelated_folder(tmp_path):
    thesis = tmp_path / "mydata"
    (thesis / "chapters").mkdir(parents=True)
    (thesis / "thesis.tex").write_text("years of work")
    (thesis / "chapters" / "one.tex").write_text("chapter one")
    before = tree_digest(thesis)
    r = run("simulate", "intersection", "--frames", 5, "--out", thesis, "--overwrite", "--no-progress")
    assert r.exit_code == 2
    assert "is not a sequence" in error_line(r) and "--overwrite replaces only a sequence" in r.output
    assert tree_digest(thesis) == before


def test_grids_refuses_to_write_over_its_input(tmp_path):
    inp = pcd_folder(tmp_path / "inp")
    before = tree_digest(inp)
    r = run("grids", inp, "--out", inp, "--overwrite", "--egomotion", "none", "--no-progress")
    assert r.exit_code == 2 and "is the input" in error_line(r)
    r = run("grids", inp, "--out", inp / "sub.tcseq", "--egomotion", "none", "--no-progress")
    assert r.exit_code == 2 and "lies inside the input" in error_line(r)
    assert tree_digest(inp) == before


def test_a_failed_grids_run_leaves_the_old_sequence_untouched(tmp_path):
    good = tiny_sequence(tmp_path / "good.tcseq", frames=4)
    before = tree_digest(good)
    bad = truncated(carmen_log(tmp_path / "full.log.gz"), tmp_path / "bad.log.gz")
    r = run("grids", bad, "--out", good, "--overwrite", "--egomotion", "recording", "--extent", 4, "--resolution", 0.5, "--no-progress")
    assert r.exit_code == 2
    line = error_line(r)
    assert "bad.log.gz" in line and "byte" in line and "--keep-partial" in line
    assert tree_digest(good) == before and len(Sequence(good)) == 4
    assert no_partials(tmp_path)
    # Asked for: the frames before the damage are kept, and say why they stop.
    r = run("grids", bad, "--out", tmp_path / "kept.tcseq", "--keep-partial", "--egomotion", "recording", "--extent", 4,
            "--resolution", 0.5, "--no-progress")
    kept = Sequence(tmp_path / "kept.tcseq")
    assert r.exit_code == 2 and 0 < len(kept) < 200 and "truncated or corrupt" in kept.provenance["stopped_early"]["reason"]


def test_grids_refuses_to_regrid_a_sequence_in_place(tmp_path):
    raw = tiny_sequence(tmp_path / "raw.tcseq")
    before = tree_digest(raw)
    r = run("grids", raw, "--out", raw, "--overwrite", "--no-progress")
    assert r.exit_code == 2 and "is the input" in error_line(r)
    assert tree_digest(raw) == before and Sequence(raw).has_truth


def test_overwrite_replaces_a_sequence_only_once_the_new_one_is_complete(tmp_path):
    path = tiny_sequence(tmp_path / "s.tcseq", frames=4)
    with pytest.raises(FileExistsError, match="pass --overwrite"):
        tiny_sequence(path, frames=5)
    with pytest.raises(RuntimeError):
        with SequenceWriter(path, G, frame_rate_hz=8.0, overwrite=True) as w:
            w.append(np.zeros((2,) + G.shape, np.uint8), 0.0, pose=(0, 0, 0))
            raise RuntimeError("crash mid-run")
    assert len(Sequence(path)) == 4 and no_partials(tmp_path)
    tiny_sequence(path, frames=5, overwrite=True)
    assert len(Sequence(path)) == 5 and sorted(p.name for p in tmp_path.iterdir()) == ["s.tcseq"]


# ---------------------------------------------------------------------------------------------
# Outputs overwrite inputs; existing outputs replaced without a word


def test_evaluate_and_track_refuse_an_out_inside_the_input_sequence(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    before = tree_digest(seq)
    r = run("evaluate", seq, "-t", "persistence", "--out", seq / "meta.json", "--shown", 2, "--hidden", 2, "--no-progress")
    assert r.exit_code == 2 and "lies inside the input" in error_line(r)
    r = run("track", seq, "--out", seq / "grids.npy")
    assert r.exit_code == 2 and "lies inside the input" in error_line(r)
    assert tree_digest(seq) == before


def test_evaluate_track_save_config_and_report_replace_only_with_overwrite(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    res = tmp_path / "r.json"
    ev = ["evaluate", seq, "-t", "persistence", "-t", "static", "--out", res, "--shown", 2, "--hidden", 2, "--bootstrap", 10, "--no-progress"]
    assert run(*ev).exit_code == 0
    first = res.read_bytes()
    r = run(*ev)
    assert r.exit_code == 2 and "r.json exists; pass --overwrite" in error_line(r) and res.read_bytes() == first
    assert run(*ev, "--overwrite").exit_code == 0
    # track --out: an existing tracks file only with --overwrite, and never a file of another kind.
    tracks, notes = tmp_path / "tracks.json", tmp_path / "notes.txt"
    notes.write_text("my notes")
    assert run("track", seq, "--out", tracks).exit_code == 0
    r = run("track", seq, "--out", tracks)
    assert r.exit_code == 2 and "exists" in error_line(r)
    assert run("track", seq, "--out", tracks, "--overwrite").exit_code == 0
    r = run("track", seq, "--out", notes, "--overwrite")
    assert r.exit_code == 2 and "is not a tracks file" in error_line(r) and notes.read_text() == "my notes"
    # --save-config: refused before tuning starts (no trial is run).
    r = run("track", seq, "--tune", "--trials", 1, "--save-config", notes, "--overwrite")
    assert r.exit_code == 2 and "not a tracker config" in error_line(r) and "trial" not in r.output
    # report: an earlier report is replaced only with --overwrite; its results may live in the same directory.
    rep = tmp_path / "rep"
    rep.mkdir()
    (rep / "README.md").write_text("hand-written")
    assert run("report", res, "--out", rep, "--no-gif").exit_code == 0
    r = run("report", res, "--out", rep, "--no-gif")
    assert r.exit_code == 2 and "already holds a report" in error_line(r)
    assert run("report", res, "--out", rep, "--no-gif", "--overwrite").exit_code == 0
    assert (rep / "README.md").read_text() == "hand-written" and no_partials(rep)
    # A report.md the user wrote is not a report of trackcmp's: --overwrite refuses it.
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("# my own report")
    r = run("report", res, "--out", mine, "--no-gif", "--overwrite")
    assert r.exit_code == 2 and "report.md generated by trackcmp" in error_line(r)
    assert (mine / "report.md").read_text() == "# my own report"


def test_odometry_removes_only_the_files_it_wrote_before(tmp_path):
    log = carmen_log(tmp_path / "room.log.gz", frames=12)
    out = tmp_path / "odo"
    opts = ["--on-failure", "mark", "--no-progress"]
    assert run("odometry", log, "--out", out, "--format", "both", *opts).exit_code == 0
    assert (out / "poses_tum.txt").is_file() and (out / "poses_kitti.txt").is_file()
    (out / "notes.txt").write_text("mine")
    r = run("odometry", log, "--out", out, "--format", "kitti", *opts)
    assert r.exit_code == 2 and "pass --overwrite" in error_line(r)
    assert run("odometry", log, "--out", out, "--format", "kitti", "--overwrite", *opts).exit_code == 0
    assert not (out / "poses_tum.txt").exists() and (out / "poses_kitti.txt").is_file()
    assert (out / "notes.txt").read_text() == "mine" and no_partials(out)
    # A poses_tum.txt in a folder that is not odometry's output is the user's: refused.
    other = tmp_path / "other"
    other.mkdir()
    (other / "poses_tum.txt").write_text("hand-made")
    r = run("odometry", log, "--out", other, "--overwrite", *opts)
    assert r.exit_code == 2 and (other / "poses_tum.txt").read_text() == "hand-made"


# ---------------------------------------------------------------------------------------------
# Writers share one fixed .partial name


def _simulate_cmd(out: Path, seed: int) -> list[str]:
    return [sys.executable, "-m", "trackcmp.cli", "simulate", "intersection", "--frames", "16", "--seed", str(seed),
            "--out", str(out), "--no-progress"] + (["--noise-free"] if seed % 2 else [])


def test_two_simulate_runs_racing_to_one_out_give_one_whole_run_or_a_refusal(tmp_path):
    from trackcmp.simulate import IntersectionConfig, NoiseConfig, simulate

    out = tmp_path / "race.tcseq"
    procs = [subprocess.Popen(_simulate_cmd(out, seed), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for seed in (1, 2)]
    done = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in done)
    assert codes in ([0, 2], [0, 0]), done
    for rc, err in done:
        if rc == 2:
            assert err.count("trackcmp: error:") == 1 and ("exists" in err or "another process" in err), err
    seq = Sequence(out)
    seed = seq.provenance["seed"]
    # Whole: meta.json and every array come from the same run (the noise-free run for seed 1).
    ref = simulate(IntersectionConfig(frames=16, seed=seed, noise=NoiseConfig.noise_free() if seed % 2 else IntersectionConfig().noise),
                   tmp_path / "ref.tcseq", progress=False)
    ref = Sequence(ref)
    np.testing.assert_array_equal(seq.grids, ref.grids)
    np.testing.assert_array_equal(seq.truth, ref.truth)
    assert seq.meta["provenance"]["config"] == ref.meta["provenance"]["config"]
    assert no_partials(tmp_path)


def test_compare_runs_share_one_cache(tmp_path):
    """Two compares at once on one cache: the simulation is made once, both reports are whole."""
    cache = tmp_path / "cache"
    env = {**os.environ, "TRACKCMP_CACHE": str(cache)}

    def cmd(name):
        return [sys.executable, "-m", "trackcmp.cli", "compare", "--frames", "24", "--trackers", "persistence,static",
                "--bootstrap", "10", "--max-windows", "1", "--no-gif", "--no-progress", "--out", str(tmp_path / name)]

    procs = [subprocess.Popen(cmd(n), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env) for n in ("a", "b")]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert sum("simulating:" in o for o in outs) == 1 and sum("using cached simulation" in o for o in outs) == 1, outs
    for n in ("a", "b"):
        assert json.loads((tmp_path / n / "results.json").read_text())["schema"] == "trackcmp-results"
        assert (tmp_path / n / "report.html").is_file()
    assert no_partials(tmp_path)


def test_a_broken_cache_entry_is_rebuilt_with_a_message_and_refresh_rebuilds(tmp_path, capfd):
    from trackcmp.workflows.sources import simulate_cached

    cache = tmp_path / "sim"
    entry = cache / "intersection-f16-s7.tcseq"
    entry.mkdir(parents=True)
    (entry / "meta.json").write_text("{ not json")
    path = simulate_cached("intersection", 16, 7, cache, progress=False)
    assert len(Sequence(path)) == 16 and "cannot be read" in capfd.readouterr().out
    # Arrays damaged after a good meta.json: found and rebuilt as well.
    g = entry / "grids.npy"
    g.write_bytes(g.read_bytes()[:300])
    simulate_cached("intersection", 16, 7, cache, progress=False)
    assert "cannot be read" in capfd.readouterr().out and len(Sequence(entry).window(15, 1)) == 1
    simulate_cached("intersection", 16, 7, cache, progress=False)
    assert "using cached simulation" in capfd.readouterr().out
    stamp = (entry / "meta.json").stat().st_mtime_ns
    simulate_cached("intersection", 16, 7, cache, progress=False, refresh=True)
    assert "simulating" in capfd.readouterr().out and (entry / "meta.json").stat().st_mtime_ns != stamp


def test_the_cache_key_of_a_recording_is_what_it_is_not_its_folder_name(tmp_path, monkeypatch, capsys):
    from trackcmp.workflows import sources

    a = pcd_folder(tmp_path / "one" / "pcd")
    b = pcd_folder(tmp_path / "two" / "pcd", frames=2)
    converted = []

    def fake_grids(cmd, out, *args, **kw):  # stands in for the `trackcmp grids` subprocess
        converted.append(Path(cmd[cmd.index("grids") + 1]))
        return tiny_sequence(out, frames=len(list(converted[-1].glob("*.pcd"))))

    monkeypatch.setattr(sources, "_run_trackcmp", fake_grids)
    cache = tmp_path / "cache"
    opts = ["--egomotion", "none"]  # the fakes stand still: with auto, compare would convert them again as static
    sa = sources.sequence_from_source(a, cache, opts, progress=False)
    sb = sources.sequence_from_source(b, cache, opts, progress=False)
    assert sa != sb and converted == [a, b] and len(Sequence(sb)) == 2  # b's own grids, not a's
    assert sources.sequence_from_source(a, cache, opts, progress=False) == sa and converted == [a, b]
    assert "using cached grids" in capsys.readouterr().out

    from trackcmp.cache import recording_key

    assert recording_key(a) == recording_key(a)
    assert recording_key(a) != recording_key(b)  # same folder name, another recording
    assert recording_key(a) != recording_key(a, ["--extent", "10"])  # other gridding options
    # keyed by content: a copy of the recording elsewhere, with other file times, is the same recording
    # (its grids and the training runs keyed by them are found again); other bytes are another recording
    k = recording_key(a)
    copy = tmp_path / "restored" / "pcd"
    shutil.copytree(a, copy)
    st = (copy / "0000.pcd").stat()
    os.utime(copy / "0000.pcd", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert recording_key(copy) == k
    assert sources.sequence_from_source(copy, cache, opts, progress=False) == sa and converted == [a, b]
    memo = cache / "content-hashes.json"
    assert str((copy / "0000.pcd").resolve()) in json.loads(memo.read_text())  # hashed once, remembered by size and time
    data = bytearray((copy / "0000.pcd").read_bytes())
    data[-1] ^= 1  # same size, a later time (as any write gives): hashed again, not taken from the memo
    (copy / "0000.pcd").write_bytes(bytes(data))
    os.utime(copy / "0000.pcd", ns=(st.st_atime_ns, st.st_mtime_ns + 2 * 10**9))
    assert recording_key(copy, memo=memo) != k and recording_key(copy) != k


# ---------------------------------------------------------------------------------------------
# Bounds


def test_a_huge_grid_is_refused_before_anything_is_allocated(tmp_path):
    inp = pcd_folder(tmp_path / "pcd")
    r = run("grids", inp, "--out", tmp_path / "s.tcseq", "--extent", 10000, "--resolution", 0.01, "--egomotion", "none", "--no-progress")
    assert r.exit_code == 2 and "exceeds the limit of 16,777,216 cells" in error_line(r)
    r = run("grids", inp, "--out", tmp_path / "s.tcseq", "--extent", 40, "--resolution", 0.1, "--egomotion", "none", "--no-progress",
            env={"TRACKCMP_MAX_FRAME_BYTES": str(1 << 20)})
    assert r.exit_code == 2 and "over the limit of 1 MiB" in error_line(r)
    assert not (tmp_path / "s.tcseq").exists()


def test_detection_frame_numbers_are_checked_against_the_recording(tmp_path):
    import time

    root = tmp_path / "training"
    (root / "calib").mkdir(parents=True)
    calib = root / "calib" / "0001.txt"
    calib.write_text(TINY_CALIB)
    det = tmp_path / "det.txt"
    det.write_text("0,2,100,100,200,200,0.9,1.5,1.6,3.9,1.0,1.5,10.0,0.0,0.0\n"
                   "99999999,2,100,100,200,200,0.9,1.5,1.6,3.9,1.0,1.5,10.0,0.0,0.0\n")
    t0 = time.perf_counter()
    r = run("track", "--detections", det, "--calib", calib, "--out", tmp_path / "res.txt")
    assert r.exit_code == 2 and "frame 99,999,999 lies outside frames 0..999,999" in error_line(r)
    assert time.perf_counter() - t0 < 10 and not (tmp_path / "res.txt").exists()
    # With the recording beside the calibration, its frame count is the bound.
    (root / "velodyne" / "0001").mkdir(parents=True)
    for i in range(5):
        (root / "velodyne" / "0001" / f"{i:06d}.bin").write_bytes(b"")
    det.write_text("7,2,100,100,200,200,0.9,1.5,1.6,3.9,1.0,1.5,10.0,0.0,0.0\n")
    r = run("track", "--detections", det, "--calib", calib, "--out", tmp_path / "res.txt")
    assert r.exit_code == 2 and "frame 7 lies outside frames 0..4 (the 5 frames of" in error_line(r)


@pytest.mark.parametrize("voxel", ["-1", "0", "nan"])
def test_odometry_refuses_a_voxel_size_that_is_not_positive(tmp_path, voxel):
    log = carmen_log(tmp_path / "room.log", frames=3, compress=False)
    r = run("odometry", log, "--out", tmp_path / "odo", "--voxel-size", voxel, "--no-progress")
    assert r.exit_code == 2 and "--voxel-size must be a finite positive number" in error_line(r)
    assert not (tmp_path / "odo").exists()


# ---------------------------------------------------------------------------------------------
# Tracebacks and vague errors


def test_truncated_and_corrupt_compressed_logs_give_one_line_naming_file_and_offset(tmp_path):
    import bz2

    full = carmen_log(tmp_path / "full.log.gz")
    r = run("grids", truncated(full, tmp_path / "t.log.gz"), "--out", tmp_path / "x.tcseq", "--egomotion", "recording", "--no-progress")
    line = error_line(r)
    assert r.exit_code == 2 and "t.log.gz: gzip data is truncated or corrupt at byte" in line
    assert not (tmp_path / "x.tcseq").exists() and no_partials(tmp_path)
    bad = bytearray(full.read_bytes())
    bad[len(bad) // 2 : len(bad) // 2 + 64] = bytes(64)  # zeros in the middle of the deflate stream
    (tmp_path / "c.log.gz").write_bytes(bytes(bad))
    r = run("odometry", tmp_path / "c.log.gz", "--out", tmp_path / "odo", "--no-progress")
    assert r.exit_code == 2 and "c.log.gz" in error_line(r) and not (tmp_path / "odo").exists()
    (tmp_path / "full.log.bz2").write_bytes(bz2.compress(gzip.decompress(full.read_bytes())))
    r = run("grids", truncated(tmp_path / "full.log.bz2", tmp_path / "t.log.bz2"), "--out", tmp_path / "y.tcseq", "--no-progress")
    assert r.exit_code == 2 and "t.log.bz2: bz2 data is truncated or corrupt at byte" in error_line(r)


def test_a_truncated_ros1_bag_names_the_offset_of_its_incomplete_record(tmp_path):
    bag = tmp_path / "t.bag"
    # A ROS1 bag header record (header of 4 bytes, data of 8) and a record cut short.
    bag.write_bytes(b"#ROSBAG V2.0\n" + (4).to_bytes(4, "little") + b"hhhh" + (8).to_bytes(4, "little") + b"d" * 8
                    + (100).to_bytes(4, "little") + b"short")
    r = run("grids", bag, "--out", tmp_path / "x.tcseq", "--no-progress")
    assert r.exit_code == 2 and "t.bag: the ROS1 bag is truncated or corrupt at byte 33 of 42" in error_line(r)


def test_a_bag_damaged_mid_file_names_the_last_message_read(tmp_path):
    from test_readers import _write_ros1

    bag = tmp_path / "s.bag"
    _write_ros1(bag, [[1.0, 2.0, 3.0, 4.0, 5.0]] * 20)
    data = bag.read_bytes()
    ops = [i for i in range(len(data)) if data.startswith(b"op=\x02", i)]  # the message-data records
    assert len(ops) == 20
    bad = tmp_path / "bad.bag"
    bad.write_bytes(data[: ops[10] + 3] + b"\x07" + data[ops[10] + 4 :])  # message 10's record type destroyed
    r = run("grids", bad, "--out", tmp_path / "x.tcseq", "--no-progress")
    assert r.exit_code == 2
    assert "bad.bag: the bag is damaged: reading /scan failed after message 9 (recorded at 100.900 s)" in error_line(r)


def test_an_unwritable_out_is_refused_before_the_work_starts(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    log = carmen_log(tmp_path / "room.log", frames=3, compress=False)
    for args in (["odometry", log, "--out", blocker / "odo", "--no-progress"],
                 ["train", seq, "--out", blocker / "run", "--steps", 1, "--no-progress"],
                 ["track", seq, "--out", blocker / "t.json"],
                 ["track", seq, "--tune", "--trials", 1, "--save-config", blocker / "c.json"]):
        r = run(*args)
        assert r.exit_code == 2 and "is a file, not a directory" in error_line(r), (args, r.output)
        assert "trial" not in r.output
    assert blocker.read_text() == "x"


def test_a_read_only_out_is_refused_before_the_work_starts(tmp_path, monkeypatch):
    """A directory without write permission (simulated: the tests may run as root, who writes anyway)."""
    from trackcmp import outputs

    seq = tiny_sequence(tmp_path / "s.tcseq")
    ro = tmp_path / "read-only"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(outputs.os, "access", lambda p, mode: False if Path(p) == ro else real_access(p, mode))
    for args in (["track", seq, "--out", ro / "t.json"], ["train", seq, "--out", ro / "run", "--steps", 1, "--no-progress"],
                 ["track", seq, "--tune", "--trials", 1, "--save-config", ro / "c.json"],
                 ["simulate", "intersection", "--frames", 3, "--out", ro / "x.tcseq", "--no-progress"]):
        r = run(*args)
        assert r.exit_code == 2 and f"the directory {ro} is not writable" in error_line(r), (args, r.output)
        assert "trial" not in r.output
    assert list(ro.iterdir()) == []


def test_a_failed_cleanup_never_hides_the_real_error(tmp_path):
    from trackcmp import atomic

    with pytest.raises(RuntimeError, match="the real error"):
        with atomic.atomic_path(tmp_path / "out.txt") as tmp:
            tmp.mkdir()  # a tool that wrote a directory where the file should be: unlink() would fail
            raise RuntimeError("the real error")
    assert list(tmp_path.iterdir()) == []


def _poison(seq: Path, name: str, value) -> None:
    a = np.load(seq / f"{name}.npy", mmap_mode="r+")
    a[3] = value
    a.flush()
    del a


def test_nan_poses_are_refused_where_they_are_used(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    _poison(seq, "poses", np.nan)
    r = run("evaluate", seq, "-t", "persistence", "--out", tmp_path / "r.json", "--shown", 2, "--hidden", 2, "--no-progress")
    assert r.exit_code == 2 and "poses.npy holds NaN or infinite values (first at row 3)" in error_line(r)
    assert list(p.name for p in tmp_path.iterdir()) == ["s.tcseq"]  # no orphan .examples.npz
    r = run("track", seq, "--split", "all")
    assert r.exit_code == 2 and "NaN" in error_line(r)
    with pytest.raises(ValueError, match="NaN"):
        Sequence(seq)


def test_train_refuses_grid_values_other_than_0_and_1(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq", frames=20)
    _poison(seq, "grids", 2)
    r = run("train", seq, "--out", tmp_path / "run", "--steps", 1, "--seq-len", 8, "--shown", 2, "--hidden", 2, "--no-progress")
    assert r.exit_code == 2 and "frame 3 holds grid value 2; grid values must be 0 or 1" in error_line(r)
    assert not (tmp_path / "run" / "last.pt").exists()


def test_a_grid_shape_that_disagrees_with_meta_json_is_a_clear_error(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    meta = json.loads((seq / "meta.json").read_text())
    meta["geometry"].update(rows=11, cols=11, sensor_row=5, sensor_col=5)
    (seq / "meta.json").write_text(json.dumps(meta))
    r = run("info", seq)
    assert r.exit_code == 2 and "grids.npy holds grids of shape (2, 9, 9), but meta.json's geometry says (2, 11, 11)" in error_line(r)


def test_report_validates_results_and_leaves_no_empty_figures(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    res = tmp_path / "r.json"
    assert run("evaluate", seq, "-t", "persistence", "--out", res, "--shown", 2, "--hidden", 2, "--bootstrap", 10, "--no-progress").exit_code == 0
    doc = json.loads(res.read_text())
    del doc["trackers"]["persistence"]["metrics"]
    res.write_text(json.dumps(doc))
    r = run("report", res, "--out", tmp_path / "rep")
    assert r.exit_code == 2 and "tracker 'persistence' has no metrics" in error_line(r)
    assert not (tmp_path / "rep" / "figures").exists()


def test_random_bytes_as_a_checkpoint_give_no_advice_to_unpickle(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    ck = tmp_path / "random.pt"
    ck.write_bytes(np.random.default_rng(0).bytes(4096))
    r = run("evaluate", seq, "-t", f"deeptracking={ck}", "--out", tmp_path / "r.json", "--shown", 2, "--hidden", 2, "--no-progress")
    line = error_line(r)
    assert r.exit_code == 2 and "is not a readable checkpoint" in line and "weights_only" not in r.output


# ---------------------------------------------------------------------------------------------
# The top-level error handler


def test_unexpected_failures_print_traceback_version_and_command(tmp_path, monkeypatch):
    seq = tiny_sequence(tmp_path / "s.tcseq")

    def boom(self):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(Sequence, "summary", boom)
    r = run("info", seq)
    assert r.exit_code == 1
    assert "Traceback" in r.output and "ZeroDivisionError: a bug" in r.output
    assert f"trackcmp {__version__} failed unexpectedly" in r.output and "command:" in r.output


def test_a_closed_output_pipe_is_not_reported_as_a_bug(tmp_path, monkeypatch):
    seq = tiny_sequence(tmp_path / "s.tcseq")

    def closed(self):
        raise BrokenPipeError(32, "Broken pipe")  # as `trackcmp info SEQ | head -1` gives once head exits

    monkeypatch.setattr(Sequence, "summary", closed)
    r = run("info", seq)
    assert r.exit_code == 141 and "a bug" not in r.output and "Traceback" not in r.output


def test_expected_failures_exit_2_with_one_line(tmp_path, monkeypatch):
    from trackcmp.errors import UserError

    seq = tiny_sequence(tmp_path / "s.tcseq")

    def refuse(self):
        raise UserError("first line\nsecond line")

    monkeypatch.setattr(Sequence, "summary", refuse)
    r = CliRunner().invoke(app, ["info", str(seq)])
    # info's own handler reports ValueErrors; the message is one line either way.
    assert r.exit_code == 2 and "first line" in error_line(r)
    r = run("simulate", "intersection", "--out", seq, "--frames", 3)
    assert r.exit_code == 2 and error_line(r).startswith("trackcmp: error: ")


# ---------------------------------------------------------------------------------------------
# The output policy over random layouts of inputs and outputs

from hypothesis import example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

NAMES = ["a", "b", "c"]
NODE_KINDS = ["dir", "file", "sequence", "results", "report"]


def _make(root: Path, rel: tuple, kind: str) -> None:
    p = root.joinpath(*rel)
    if any(q.is_file() for q in [root.joinpath(*rel[:i]) for i in range(1, len(rel))]) or p.exists():
        return  # a file on the way, or already made: leave the layout as it is
    p.parent.mkdir(parents=True, exist_ok=True)
    if kind == "dir":
        p.mkdir()
        (p / "keep.txt").write_text(f"kept {rel}")
    elif kind == "file":
        p.write_text(f"user data {rel}")
    elif kind == "sequence":
        tiny_sequence(p, frames=2)
    elif kind == "report":
        _fake_report(p)
    else:
        p.write_text(json.dumps({"schema": "trackcmp-results", "schema_version": 1, "trackers": {"x": {}}}))


def _fake_report(d: Path, tag="old") -> None:
    """What a report writer leaves: report.md (generated by trackcmp), report.html, figures/."""
    (d / "figures").mkdir(parents=True, exist_ok=True)
    (d / "figures" / "f1.png").write_text(tag)
    (d / "report.md").write_text(f"# r\n\nGenerated by trackcmp {tag}\n")
    (d / "report.html").write_text(tag)


def _digest_all(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    layout=st.lists(st.tuples(st.lists(st.sampled_from(NAMES), min_size=1, max_size=3).map(tuple), st.sampled_from(NODE_KINDS)),
                    min_size=1, max_size=6),
    input_picks=st.lists(st.integers(0, 100), min_size=1, max_size=2),
    out_rel=st.one_of(  # related to an input (it, inside it, its parent), an existing node, or any path
        st.tuples(st.sampled_from(["input", "inside", "parent", "node", "node-child"]), st.integers(0, 100)),
        st.lists(st.sampled_from(NAMES + ["new"]), min_size=1, max_size=4).map(tuple)),
    overwrite=st.booleans(),
    write=st.sampled_from(["sequence", "results", "report"]),
)
# The cases of the issue, always tried beside the random ones (nodes are numbered in sorted order).
@example(layout=[(("a",), "results"), (("b",), "file")], input_picks=[1], out_rel=("node", 0), overwrite=False, write="results")
@example(layout=[(("a",), "results"), (("b",), "file")], input_picks=[1], out_rel=("node", 0), overwrite=True, write="results")
@example(layout=[(("a",), "results"), (("b",), "file")], input_picks=[0], out_rel=("node", 1), overwrite=True, write="results")
@example(layout=[(("a",), "sequence")], input_picks=[0], out_rel=("input", 0), overwrite=True, write="sequence")
@example(layout=[(("a",), "sequence")], input_picks=[1], out_rel=("node", 0), overwrite=True, write="sequence")
@example(layout=[(("a",), "dir"), (("b",), "dir")], input_picks=[0], out_rel=("node", 2), overwrite=True, write="sequence")
@example(layout=[(("a",), "dir"), (("a", "r"), "results")], input_picks=[1], out_rel=("node", 0), overwrite=False, write="report")
@example(layout=[(("a",), "report"), (("b",), "file")], input_picks=[4], out_rel=("node", 0), overwrite=False, write="report")
@example(layout=[(("a",), "report"), (("b",), "file")], input_picks=[4], out_rel=("node", 0), overwrite=True, write="report")
@example(layout=[(("a",), "dir"), (("a", "report.md"), "file"), (("b",), "file")], input_picks=[2], out_rel=("node", 0),
         overwrite=True, write="report")
def test_output_policy_over_random_layouts(layout, input_picks, out_rel, overwrite, write):
    import tempfile

    from trackcmp.errors import OutputRefused
    from trackcmp.evaluation.results import save_results
    from trackcmp.outputs import REPORT, RESULTS, SEQUENCE, check_files_output, check_output, check_results_output, staged_files

    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        for rel, kind in layout:
            _make(root, rel, kind)
        nodes = sorted(p for p in root.rglob("*") if p.name != "keep.txt")  # files inside a sequence are inputs too
        inputs = [nodes[i % len(nodes)] for i in input_picks] if nodes else []
        if isinstance(out_rel[0], str) and out_rel[0] in ("input", "inside", "parent", "node", "node-child"):
            how, k = out_rel
            pool = inputs if how in ("input", "inside", "parent") else nodes
            base = pool[k % len(pool)].relative_to(root).parts if pool else ()
            out_rel = {"input": base, "node": base, "inside": base + ("new",), "node-child": base + ("new",),
                       "parent": base[:-1]}[how] or ("new",)
        out = root.joinpath(*out_rel)
        before = _digest_all(root)
        kind = {"sequence": SEQUENCE, "results": RESULTS, "report": REPORT}[write]
        existed = out.exists()
        blocked = any(root.joinpath(*out_rel[:k]).is_file() for k in range(1, len(out_rel)))
        if write == "report":  # a set of files inside --out, which may hold other things (the results, say)
            targets = [out / n for n in REPORT.files]
            overlap = any(out == i or i in out.parents for i in inputs) or any(
                t == i or i in t.parents or t in i.parents for t in targets for i in inputs)
            present = any(t.exists() for t in targets)
            expect_refused = overlap or blocked or out.is_file() or (present and not (overwrite and REPORT.recognise(out)))
        else:
            overlap = any(out == i or i in out.parents or out in i.parents for i in inputs)
            expect_refused = overlap or blocked or (existed and not (overwrite and kind.recognise(out)))
        try:
            if write == "report":
                check_files_output(out, REPORT, inputs=inputs, overwrite=overwrite)
                with staged_files(out) as stage:
                    _fake_report(stage, tag="new")
            elif write == "sequence":
                check_output(out, SEQUENCE, inputs=inputs, overwrite=overwrite)
                tiny_sequence(out, frames=3, overwrite=overwrite)
            else:
                check_results_output(out, inputs=inputs, overwrite=overwrite)
                save_results(out, {"schema": "trackcmp-results", "schema_version": 1, "trackers": {"new": {}}})
            refused = False
        except OutputRefused:
            refused = True
        assert refused == expect_refused, (layout, inputs, out, overwrite, write)
        after = _digest_all(root)
        if refused:
            assert after == before  # a refusal changes nothing at all
        else:
            assert kind.recognise(out)
            # Everything outside the output is as it was (inputs included); no temporary file is left.
            owned = [out / n for n in REPORT.files] if write == "report" else [out]

            def outside(dig):  # leaving out the output, and the directories made to hold it
                return {k: v for k, v in dig.items()
                        if not (any(root / k == o or o in (root / k).parents for o in owned)
                                or (v is None and (root / k == out or root / k in out.parents) and k not in before))}

            assert outside(after) == outside(before)
            assert not [k for k in after if ".partial" in k or k.endswith(".old")]
