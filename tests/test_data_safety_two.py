"""Never lose a user's data, part two (issue 44): every writer under the one output policy
(:mod:`trackcmp.outputs`), reports swapped in whole, no leftovers on a full disk, one clear line for
every bad input.

Each case of the issue is a test here; each failed on the main branch before its fix.
"""

from __future__ import annotations

import errno
import json
from pathlib import Path

import numpy as np
import pytest

from test_data_safety import error_line, run, tiny_sequence, tree_digest


def _mine(d: Path, **files: str) -> dict:
    """A folder of a user's own files (name -> text); returns its digest."""
    d.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_text(text)
    return tree_digest(d)


# ---------------------------------------------------------------------------------------------
# D1: train --out DIR overwrote a user's metrics.csv, curves.png and convergence.json


@pytest.mark.parametrize("name", ["metrics.csv", "curves.png", "convergence.json"])
@pytest.mark.parametrize("resume", [False, True])
def test_train_refuses_a_folder_holding_a_users_run_files(tmp_path, name, resume):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    before = _mine(tmp_path / "fo5", **{name: "my"})
    r = run("train", seq, "--arch", "rnn16", "--steps", 1, "--seq-len", 8, "--shown", 2, "--hidden", 2, "--out", tmp_path / "fo5",
            "--no-progress", *(["--resume"] if resume else []))
    assert r.exit_code == 2, r.output
    assert name in error_line(r) and "choose another --out" in r.output
    assert tree_digest(tmp_path / "fo5") == before


# ---------------------------------------------------------------------------------------------
# D4: evaluate --out mine.json replaced a user's mine.examples.npz


def _evaluate(seq, out, *extra):
    return run("evaluate", seq, "-t", "persistence", "--out", out, "--shown", 2, "--hidden", 2, "--bootstrap", 10,
               "--no-progress", *extra)


def test_evaluate_never_replaces_an_examples_file_it_did_not_write(tmp_path):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    mine = tmp_path / "mine.examples.npz"
    mine.write_bytes(b"my arrays")
    for extra in ((), ("--overwrite",)):
        r = _evaluate(seq, tmp_path / "mine.json", *extra)
        assert r.exit_code == 2 and "mine.examples.npz" in error_line(r), r.output
        assert mine.read_bytes() == b"my arrays" and not (tmp_path / "mine.json").exists()
    # A folder of that name (it gave Errno 21 after the evaluation) is refused up front, too.
    (tmp_path / "d.examples.npz").mkdir()
    r = _evaluate(seq, tmp_path / "d.json", "--overwrite")
    assert r.exit_code == 2 and "d.examples.npz" in error_line(r) and "Errno" not in r.output
    # Its own examples file, beside its own results, is replaced with --overwrite (and only with it).
    assert _evaluate(seq, tmp_path / "r.json").exit_code == 0
    assert (tmp_path / "r.examples.npz").is_file()
    (tmp_path / "r.json").unlink()  # results gone, examples left: the examples file is no longer known to be ours
    r = _evaluate(seq, tmp_path / "r.json", "--overwrite")
    assert r.exit_code == 2 and "is not the examples file" in error_line(r)
    assert _evaluate(seq, tmp_path / "r2.json").exit_code == 0
    assert _evaluate(seq, tmp_path / "r2.json", "--overwrite").exit_code == 0


# ---------------------------------------------------------------------------------------------
# D6: track --detections ... --out label_02/0001.txt --overwrite replaced a KITTI ground-truth file


GT_LINES = ("0 1 Car 0 0 -1.57 100.0 150.0 200.0 250.0 1.5 1.6 3.9 1.0 1.5 10.0 -1.57\n"
            "0 -1 DontCare -1 -1 -10 300.0 150.0 350.0 200.0 -1 -1 -1 -1000 -1000 -1000 -10\n")


def test_track_never_replaces_kitti_ground_truth(tmp_path):
    from fakes import TINY_CALIB

    calib = tmp_path / "calib.txt"
    calib.write_text(TINY_CALIB)
    det = tmp_path / "det.txt"
    det.write_text("0,2,100,100,200,200,0.9,1.5,1.6,3.9,1.0,1.5,10.0,0.0,0.0\n")
    gt = tmp_path / "label_02" / "0001.txt"
    gt.parent.mkdir()
    gt.write_text(GT_LINES)
    r = run("track", "--detections", det, "--calib", calib, "--out", gt, "--overwrite")
    assert r.exit_code == 2 and "ground-truth" in error_line(r)
    assert gt.read_text() == GT_LINES
    # A result of its own (18 fields, with a score) is still replaced.
    res = tmp_path / "res.txt"
    assert run("track", "--detections", det, "--calib", calib, "--out", res).exit_code == 0
    assert run("track", "--detections", det, "--calib", calib, "--out", res, "--overwrite").exit_code == 0


# ---------------------------------------------------------------------------------------------
# D3: simulate detections followed no output policy


@pytest.fixture(scope="module")
def raw_drive(tmp_path_factory):
    from trackcmp.simulate import DrivingConfig, simulate

    return simulate(DrivingConfig(frames=12, seed=2), tmp_path_factory.mktemp("drive") / "d.tcseq", raw=True, progress=False)


def test_simulate_detections_follows_the_output_policy(raw_drive, tmp_path):
    seq_before = tree_digest(raw_drive)
    export = ["simulate", "detections", raw_drive]
    # Into its own input sequence: refused, the sequence untouched.
    r = run(*export, "--out", raw_drive, "--overwrite")
    assert r.exit_code == 2 and "is the input" in error_line(r)
    assert tree_digest(raw_drive) == seq_before
    # A KITTI folder of the user's: their 0000 labels are refused, with or without --overwrite.
    kitti = tmp_path / "kitti"
    before = _mine(kitti, **{"label_02/0000.txt": GT_LINES, "calib/0000.txt": "P0: 1", "poses/0000.txt": "1 0 0"})
    for extra in ((), ("--overwrite",)):
        r = run(*export, "--out", kitti, *extra)
        assert r.exit_code == 2 and "label_02/0000.txt" in error_line(r), r.output
        assert tree_digest(kitti) == before
    # --out a file (it gave Errno 20): one line naming it.
    (tmp_path / "f").write_text("x")
    r = run(*export, "--out", tmp_path / "f")
    assert r.exit_code == 2 and "is a file" in error_line(r) and "Errno" not in r.output
    # Beside the user's other sequences' files: theirs stay, the export is written; again only with --overwrite.
    other = tmp_path / "other"
    mine = _mine(other, **{"label_02/0001.txt": GT_LINES, "calib/0001.txt": "P0: 1"})
    assert run(*export, "--out", other).exit_code == 0
    assert (other / "label_02" / "0000.txt").is_file() and (other / "detections" / "0000.txt").is_file()
    assert {k: v for k, v in tree_digest(other).items() if "0001" in k} == mine
    r = run(*export, "--out", other)
    assert r.exit_code == 2 and "pass --overwrite" in error_line(r)
    assert run(*export, "--out", other, "--overwrite", "--seed", 3).exit_code == 0
    assert {k: v for k, v in tree_digest(other).items() if "0001" in k} == mine
    assert not [p for p in other.rglob("*") if ".partial" in p.name]


# ---------------------------------------------------------------------------------------------
# D5: a killed or failed compare --overwrite left the new results.json beside the old report;
# D7: report --overwrite deleted the files a user put in the report's figures/


def _compare_args(seq, out, *extra) -> list:
    return ["compare", seq, "--trackers", "persistence,static", "--shown", 2, "--hidden", 2, "--bootstrap", 10,
            "--max-windows", 2, "--no-gif", "--no-progress", "--out", out, *extra]


def _outside_partials(d: Path) -> dict:
    return {k: v for k, v in tree_digest(d).items() if ".partial" not in k}


def test_a_failed_report_stage_leaves_the_old_results_and_report_together(tmp_path, monkeypatch):
    import trackcmp.report

    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    seq, out = tiny_sequence(tmp_path / "s.tcseq"), tmp_path / "rep"
    assert run(*_compare_args(seq, out)).exit_code == 0
    before = tree_digest(out)
    tiny_sequence(tmp_path / "s.tcseq", overwrite=True, shift=3)  # new data: new results

    def broken(*a, **k):
        raise UnicodeEncodeError("utf-8", "\udcff", 0, 1, "surrogates not allowed")  # as a non-UTF-8 --out did

    monkeypatch.setattr(trackcmp.report, "_write_into", broken)
    r = run(*_compare_args(seq, out, "--overwrite"))
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    assert tree_digest(out) == before  # nothing new at all, no partial left


KILL_IN_REPORT = """
import os, sys
import trackcmp.report
from trackcmp.cli import app
def killed(*a, **k):
    os.kill(os.getpid(), 9)  # kill -9 while the report is drawn, after the evaluation
trackcmp.report._write_into = killed
sys.argv = ["trackcmp"] + sys.argv[1:]
app()
"""


def test_a_compare_killed_in_its_report_stage_leaves_the_old_results_and_report(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "TRACKCMP_CACHE": str(tmp_path / "cache")}
    seq, out = tiny_sequence(tmp_path / "s.tcseq"), tmp_path / "rep"
    assert run(*_compare_args(seq, out)).exit_code == 0
    before = tree_digest(out)
    tiny_sequence(tmp_path / "s.tcseq", overwrite=True, shift=3)
    p = subprocess.run([sys.executable, "-c", KILL_IN_REPORT, *map(str, _compare_args(seq, out, "--overwrite"))],
                       env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == -9, p.stderr
    assert _outside_partials(out) == before  # the old results.json with the old report (the killed run's stage is swept later)
    # The next run (any time later) completes over it.
    assert run(*_compare_args(seq, out, "--overwrite")).exit_code == 0
    assert tree_digest(out)["results.json"] != before["results.json"]


def test_report_overwrite_keeps_the_files_a_user_put_in_figures(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    seq, out = tiny_sequence(tmp_path / "s.tcseq"), tmp_path / "rep"
    assert run(*_compare_args(seq, out)).exit_code == 0
    ours = sorted(p.name for p in (out / "figures").iterdir())
    assert ours
    (out / "figures" / "my-sketch.png").write_bytes(b"hand-drawn")
    (out / "figures" / "notes").mkdir()
    (out / "figures" / "notes" / "a.txt").write_text("mine")
    stale = out / "figures" / ours[0]  # a figure the earlier report wrote: it is the report's to replace
    res = tmp_path / "r.json"
    (out / "results.json").rename(res)
    (out / "results.examples.npz").rename(tmp_path / "r.examples.npz")
    for cmd in (["report", res, "--out", out, "--no-gif", "--overwrite"], _compare_args(seq, out, "--overwrite")):
        stale.write_bytes(b"old figure")
        assert run(*cmd).exit_code == 0
        assert (out / "figures" / "my-sketch.png").read_bytes() == b"hand-drawn"
        assert (out / "figures" / "notes" / "a.txt").read_text() == "mine"
        assert stale.read_bytes() != b"old figure"
    assert not [p for p in out.rglob("*") if ".partial" in p.name]


# ---------------------------------------------------------------------------------------------
# D2: compare --train --out DIR replaced DIR/<test name>.json and .examples.npz without --overwrite


@pytest.mark.parametrize("name", ["s-test-28-40.json", "s-test-28-40.examples.npz"])
def test_compare_train_refuses_a_results_file_of_the_users_before_training(tmp_path, monkeypatch, name):
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    seq = tiny_sequence(tmp_path / "s.tcseq", frames=40)
    out = tmp_path / "rep"
    before = _mine(out, **{name: "my results"})
    for extra in ((), ("--overwrite",)):
        r = run("compare", seq, "--train", "--seq-len", 8, "--shown", 2, "--hidden", 2, "--test-fraction", 0.3,
                "--train-budget", "5s", "--no-progress", "--out", out, *extra)
        assert r.exit_code == 2 and name in error_line(r), r.output
        assert "training" not in r.output and tree_digest(out) == before
    assert not (tmp_path / "cache" / "selftrain").exists()


# ---------------------------------------------------------------------------------------------
# D8: on a full disk a failed run left its .partial, and the message named no path


class _FullDisk:
    """``open`` for files on a disk with ``room`` bytes left: a write past it fails with ENOSPC, and
    so does closing the file afterwards (its buffered bytes cannot be flushed), as on a real disk."""

    def __init__(self, room: int):
        self.room = room

    def __call__(self, path, mode="r", *a, **k):
        import builtins

        fh = builtins.open(path, mode, *a, **k)
        return _FullFile(fh, self) if any(c in mode for c in "wa+") else fh


class _FullFile:
    def __init__(self, fh, disk):
        self.fh, self.disk, self.failed = fh, disk, False

    def write(self, data):
        self.disk.room -= len(data)
        if self.disk.room < 0:
            self.failed = True
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.fh.write(data)

    def close(self):
        self.fh.close()
        if self.failed:
            raise OSError(errno.ENOSPC, "No space left on device")

    def __getattr__(self, name):
        return getattr(self.fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@pytest.mark.parametrize("room", [3_000, 30_000])  # full while writing frames, or while finishing them
def test_a_sequence_on_a_full_disk_leaves_no_partial_and_names_its_path(tmp_path, monkeypatch, room):
    import trackcmp.sequence

    monkeypatch.setattr(trackcmp.sequence, "open", _FullDisk(room), raising=False)
    r = run("simulate", "intersection", "--frames", 40, "--out", tmp_path / "x.tcseq", "--no-progress")
    assert r.exit_code == 2, r.output
    line = error_line(r)
    assert f"cannot write {tmp_path / 'x.tcseq'}: no space left" in line and ".partial" not in line
    assert list(tmp_path.iterdir()) == []


def test_a_file_on_a_full_disk_leaves_no_partial_and_names_its_path(tmp_path, monkeypatch):
    from trackcmp import atomic
    from trackcmp.errors import WriteFailed

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)
    with pytest.raises(WriteFailed, match=rf"cannot write {tmp_path / 'r.json'}: no space left"):
        atomic.write_bytes(tmp_path / "r.json", b"{}")
    assert list(tmp_path.iterdir()) == []
    # Inside an output of many files (a report), the output is named, not its staging folder.
    from trackcmp.outputs import staged_files

    with pytest.raises(WriteFailed, match=rf"cannot write {tmp_path / 'rep'}: no space left"):
        with staged_files(tmp_path / "rep") as stage:
            atomic.write_bytes(stage / "report.md", b"#")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# T1: a CARMEN FLASER line with 0 readings gave ZeroDivisionError (exit status 1)


def test_an_empty_flaser_scan_is_one_line_naming_its_line_not_a_traceback(tmp_path):
    import gzip

    from test_data_safety import carmen_log

    from trackcmp.readers.carmen import flaser_angles

    lines = gzip.decompress(carmen_log(tmp_path / "room.log.gz", frames=12).read_bytes()).decode().splitlines()
    lines[5] = "FLASER 0 " + " ".join(lines[5].split()[2 + 181:])  # the scanner returned no readings
    log = tmp_path / "room.log"
    log.write_text("\n".join(lines) + "\n")
    r = run("grids", log, "--out", tmp_path / "g.tcseq", "--egomotion", "none", "--no-progress")
    assert r.exit_code == 2 and f"{log}, line 6: the scan has no beams" in error_line(r)
    assert not (tmp_path / "g.tcseq").exists()
    # As for any damaged scan, --keep-partial keeps the frames before it.
    r = run("grids", log, "--out", tmp_path / "g.tcseq", "--egomotion", "none", "--keep-partial", "--no-progress")
    assert "Traceback" not in r.output and (tmp_path / "g.tcseq" / "meta.json").is_file(), r.output
    assert json.loads((tmp_path / "g.tcseq" / "meta.json").read_text())["frames"] == 5
    assert flaser_angles(0).size == 0 and flaser_angles(1).tolist() == [0.0]


# ---------------------------------------------------------------------------------------------
# U1: compare printed a second, empty `trackcmp: error: ` line; U2: bad values silently replaced by
# the default (compare --frames 0 simulated 1440 frames, grids --max-range 0 gave the default);
# U6: compare --frames -3 gave two lines and left a lock file


@pytest.mark.parametrize("args, says", [
    (["--scenario", "nosuch"], "unknown scenario 'nosuch'"),
    (["SEQ", "--frames", 10], "--frames applies to simulation only"),
    (["--frames", 0], "--frames must be at least 1; got 0"),
    (["--frames", -3], "--frames must be at least 1; got -3"),
])
def test_compare_refuses_bad_options_with_one_line_and_leaves_nothing(tmp_path, monkeypatch, args, says):
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    seq = tiny_sequence(tmp_path / "s.tcseq")
    args = [seq if a == "SEQ" else a for a in args]
    r = run("compare", *args, "--trackers", "persistence", "--no-progress", "--out", tmp_path / "rep")
    assert r.exit_code == 2 and says in error_line(r)
    assert [ln for ln in r.output.splitlines() if ln.strip()] == [error_line(r)]  # that line only
    assert not (tmp_path / "cache").exists() and not (tmp_path / "rep").exists()


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_grids_refuses_a_max_range_that_is_not_positive(tmp_path, value):
    from test_data_safety import carmen_log

    log = carmen_log(tmp_path / "room.log.gz", frames=5)
    r = run("grids", log, "--out", tmp_path / "g.tcseq", "--egomotion", "none", "--max-range", value, "--no-progress")
    assert r.exit_code == 2 and "--max-range must be a positive number" in error_line(r)
    assert not (tmp_path / "g.tcseq").exists()


# ---------------------------------------------------------------------------------------------
# U3: legal long names refused only after the work, for their temporary names' length


def test_a_legal_long_name_is_written_and_one_too_long_is_refused_before_the_work(tmp_path):
    seq = tmp_path / ("a" * 244 + ".tcseq")  # 250 bytes: legal, but its temporary name was not
    for extra in ((), ("--overwrite",)):
        r = run("simulate", "intersection", "--frames", 6, "--out", seq, "--no-progress", *extra)
        assert r.exit_code == 0 and (seq / "meta.json").is_file(), r.output
    res = tmp_path / ("é" * 120 + ".json")  # 245 bytes in UTF-8
    r = _evaluate(seq, res)
    assert r.exit_code == 0 and res.is_file(), r.output
    # A results name whose examples file would pass 255 bytes: refused before the evaluation.
    long_res = tmp_path / ("c" * 245 + ".json")
    r = _evaluate(seq, long_res)
    assert r.exit_code == 2 and "more than the 255" in error_line(r) and "Errno" not in r.output
    assert "evaluated" not in r.output and not long_res.exists()
    assert not [p for p in tmp_path.iterdir() if ".partial" in p.name or p.name.endswith(".old")]


# ---------------------------------------------------------------------------------------------
# Small ones: "but no a report.md", "a odometry output"; a symlink to a sequence called "not a sequence"


def test_refusals_read_as_english_and_name_a_link_as_a_link(tmp_path):
    from trackcmp.outputs import ODOMETRY, REPORT, check_files_output

    mine = tmp_path / "mine"
    _mine(mine, **{"report.md": "# mine", "metrics.json": "{}"})
    with pytest.raises(ValueError) as e:
        check_files_output(mine, REPORT, overwrite=True)
    assert "holds report.md but not a report.md generated by trackcmp" in str(e.value) and "no a " not in str(e.value)
    with pytest.raises(ValueError) as e:
        check_files_output(mine, ODOMETRY, overwrite=True)
    assert "replaces only an odometry output" in str(e.value)
    with pytest.raises(ValueError) as e:
        check_files_output(mine, ODOMETRY)
    assert "already holds an odometry output" in str(e.value)
    seq = tiny_sequence(tmp_path / "s.tcseq")
    link = tmp_path / "l.tcseq"
    link.symlink_to(seq)
    before = tree_digest(seq)
    r = run("simulate", "intersection", "--frames", 3, "--out", link, "--overwrite", "--no-progress")
    assert r.exit_code == 2 and "is a symbolic link to a sequence" in error_line(r) and "not a sequence" not in r.output
    assert tree_digest(seq) == before and link.is_symlink()


# ---------------------------------------------------------------------------------------------
# U9: a corrupt .examples.npz read as "No example windows were saved"; an examples_file of
# ../../../etc/passwd gave "Invalid name" without naming the file, and left an empty folder


@pytest.mark.parametrize("damage", ["truncated", "random", "escape"])
def test_a_damaged_examples_file_is_named_and_the_report_leaves_nothing(tmp_path, damage):
    seq = tiny_sequence(tmp_path / "s.tcseq")
    res = tmp_path / "r.json"
    assert _evaluate(seq, res).exit_code == 0
    ex = tmp_path / "r.examples.npz"
    if damage == "truncated":
        ex.write_bytes(ex.read_bytes()[:200])
    elif damage == "random":
        ex.write_bytes(np.random.default_rng(0).bytes(4000))
    else:
        doc = json.loads(res.read_text())
        doc["examples_file"] = "../../../etc/passwd"
        res.write_text(json.dumps(doc))
    r = run("report", res, "--out", tmp_path / "rep", "--no-gif")
    assert r.exit_code == 2, r.output
    line = error_line(r)
    assert str(res) in line and ("damaged" in line if damage != "escape" else "is not a file name beside it" in line)
    assert not (tmp_path / "rep").exists()


# ---------------------------------------------------------------------------------------------
# U10: kill -9 of compare left its simulate/grids child running outside the cache lock


PARENT = """
import sys
from pathlib import Path
from trackcmp.workflows import sources
child = [sys.executable, "-c", "import os, sys, time; open(sys.argv[1], 'w').write(str(os.getpid())); time.sleep(60)", sys.argv[1]]
sources._run_trackcmp(child, Path(sys.argv[1]), "simulating", "failed", echo=lambda s: None)
"""


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_child_of_a_killed_compare_dies_with_it(tmp_path):
    import os
    import subprocess
    import sys
    import time

    pid_file = tmp_path / "child.pid"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(pid_file)])
    try:
        deadline = time.time() + 30
        while not (pid_file.is_file() and pid_file.read_text()) and time.time() < deadline:
            time.sleep(0.05)
        child = int(pid_file.read_text())
        parent.kill()  # kill -9
        parent.wait()
        deadline = time.time() + 5
        while time.time() < deadline:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            # a zombie counts as gone: reaped by init, it runs no more
            if Path(f"/proc/{child}/stat").is_file() and Path(f"/proc/{child}/stat").read_text().split()[2] == "Z":
                break
            time.sleep(0.05)
        else:
            os.kill(child, 9)
            pytest.fail("the child outlived its killed parent")
    finally:
        parent.kill()


# ---------------------------------------------------------------------------------------------
# U6: multi-line errors (a checkpoint whose weights do not fit: a 4-line state_dict dump; compare on a
# folder without meta.json: the child's line and the parent's)


def test_a_checkpoint_whose_weights_do_not_fit_is_one_line(tmp_path):
    import torch

    from deeptracking.checkpoint import FORMAT_NAME, FORMAT_VERSION
    from trackcmp.geometry import GridGeometry

    seq = tiny_sequence(tmp_path / "s.tcseq")
    ckpt = tmp_path / "bad.pt"
    torch.save({"format": FORMAT_NAME, "version": FORMAT_VERSION, "architecture": "rnn16", "stm": False,
                "geometry": GridGeometry.centred(4.0, 0.5).to_dict(),
                "model": {"conv.weight": torch.zeros(3, 3), "other.bias": torch.zeros(2)}}, ckpt)
    r = _evaluate(seq, tmp_path / "r.json", "-t", f"deeptracking={ckpt}")
    assert r.exit_code == 2, r.output
    line = error_line(r)
    assert "weights do not fit architecture 'rnn16'" in line and "more lines" not in line
    assert [ln for ln in r.output.splitlines() if ln.strip()] == [line]


def test_compare_on_a_folder_that_is_no_recording_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "nometa"
    folder.mkdir()
    (folder / "grids.npy").write_bytes(b"\x93NUMPY")
    r = run("compare", folder, "--trackers", "persistence", "--no-progress", "--out", tmp_path / "rep")
    assert r.exit_code == 2 and "a folder without *.bin, *.pcd, meta.json" in error_line(r)
    assert [ln for ln in r.output.splitlines() if ln.strip()] == [error_line(r)]


def test_compare_says_a_damaged_recording_once(tmp_path):
    """The conversion's child reports the damage in its one line; compare adds no second error line."""
    import os
    import subprocess
    import sys

    from test_data_safety import carmen_log, truncated

    log = truncated(carmen_log(tmp_path / "room.log.gz", frames=40), tmp_path / "cut.log.gz")
    p = subprocess.run([sys.executable, "-m", "trackcmp.cli", "compare", str(log), "--trackers", "persistence", "--no-progress",
                        "--out", str(tmp_path / "rep")], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "TRACKCMP_CACHE": str(tmp_path / "cache")})
    errors = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.startswith("trackcmp: error:")]
    assert p.returncode == 2 and len(errors) == 1 and "cut.log.gz" in errors[0] and "truncated" in errors[0], p.stderr
    assert "Traceback" not in p.stderr


# ---------------------------------------------------------------------------------------------
# Small one: train stopped by SIGTERM exited 0 before its steps were done


def test_train_stopped_by_sigterm_before_its_steps_exits_143(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    seq, out = tiny_sequence(tmp_path / "s.tcseq", frames=40), tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "trackcmp.cli", "train", str(seq), "--arch", "rnn16", "--steps", "100000",
                          "--seq-len", "8", "--shown", "2", "--hidden", "2", "--batch", "1", "--checkpoint-every", "1",
                          "--val-every", "100000", "--device", "cpu", "--threads", "1", "--out", str(out), "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "TRACKCMP_NO_C_KERNELS": "1"})
    try:
        deadline = time.time() + 60
        while not (out / "last.pt").is_file() and p.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert (out / "last.pt").is_file(), p.communicate()[0]
        p.send_signal(signal.SIGTERM)
        output = p.communicate(timeout=60)[0]
    finally:
        p.kill()
    assert p.returncode == 128 + signal.SIGTERM, output
    assert "stopped cleanly on a signal (continue with --resume)" in output and "Traceback" not in output


# ---------------------------------------------------------------------------------------------
# U4: a non-UTF-8 --out failed compare after the evaluation, leaving results without a report


def test_compare_writes_its_report_into_a_folder_whose_name_is_not_utf8(tmp_path):
    import os
    import subprocess
    import sys

    seq = tiny_sequence(tmp_path / "s.tcseq")
    out = os.fsencode(tmp_path) + b"/r\xff"  # a Latin-1 byte, as from an old archive
    env = {**os.environ, "TRACKCMP_CACHE": str(tmp_path / "cache"), "LC_ALL": "C.UTF-8", "PYTHONIOENCODING": "utf-8"}
    for extra in ((), ("--overwrite",)):
        args = [os.fsencode(str(a)) for a in _compare_args(seq, "OUT", *extra)]
        p = subprocess.run([os.fsencode(sys.executable), b"-m", b"trackcmp.cli", *[out if a == b"OUT" else a for a in args]],
                           env=env, capture_output=True, timeout=120)
        assert p.returncode == 0 and out in p.stdout, p.stderr.decode(errors="replace")
    out = Path(os.fsdecode(out))
    assert "Generated by trackcmp" in (out / "report.md").read_text(errors="replace")
    assert (out / "results.json").is_file() and (out / "report.html").is_file()


# ---------------------------------------------------------------------------------------------
# U5: raw errno messages: a read-only cache (Errno 30), a read-only output


def _read_only(monkeypatch, under: Path):
    """Every write under ``under`` fails with EROFS, as on a read-only mount (root ignores modes)."""
    import builtins

    real_open, real_mkdir = builtins.open, Path.mkdir

    def ro(p):
        raise OSError(errno.EROFS, "Read-only file system", str(p))

    def guarded_open(p, mode="r", *a, **k):
        if str(Path(p)).startswith(str(under)) and any(c in mode for c in "wax+"):
            ro(p)
        return real_open(p, mode, *a, **k)

    def guarded_mkdir(self, *a, **k):
        if str(self).startswith(str(under)) and not self.is_dir():
            ro(self)
        return real_mkdir(self, *a, **k)

    monkeypatch.setattr(builtins, "open", guarded_open)
    monkeypatch.setattr(Path, "mkdir", guarded_mkdir)


def test_a_read_only_cache_is_one_line_naming_it_and_a_complete_entry_is_still_used(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("TRACKCMP_CACHE", str(cache))
    args = ["compare", "--frames", 12, "--trackers", "persistence", "--shown", 2, "--hidden", 2, "--bootstrap", 10,
            "--max-windows", 1, "--no-gif", "--no-progress"]
    with monkeypatch.context() as m:
        _read_only(m, cache)
        r = run(*args, "--out", tmp_path / "a")
    assert r.exit_code == 2 and f"cannot write {cache / 'sim'}: the file system is read-only" in error_line(r)
    assert "Errno" not in r.output and "TRACKCMP_CACHE" in r.output
    assert run(*args, "--out", tmp_path / "b").exit_code == 0  # the entry is made
    with monkeypatch.context() as m:
        _read_only(m, cache)
        r = run(*args, "--out", tmp_path / "c")
    assert r.exit_code == 0, r.output  # ... and read from the read-only cache


def test_a_write_refused_by_a_read_only_disk_names_the_output(tmp_path, monkeypatch):
    from trackcmp import atomic
    from trackcmp.errors import WriteFailed

    def ro(self, data):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(Path, "write_bytes", ro)
    with pytest.raises(WriteFailed, match=rf"cannot write {tmp_path / 'r.json'}: the file system is read-only.*write elsewhere"):
        atomic.write_bytes(tmp_path / "r.json", b"{}")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# Small one: default-folder refusals talked of --out when none was given


def test_a_refusal_in_the_default_folder_does_not_talk_of_an_out_never_given(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    seq = tiny_sequence(tmp_path / "s.tcseq")
    before = _mine(tmp_path / "reports" / "s", **{"report.md": "# my notes", "figures/plan.png": "mine"})
    r = run("compare", seq, "--trackers", "persistence", "--no-progress")
    assert r.exit_code == 2
    line = error_line(r)
    assert line.startswith("trackcmp: error: the default report folder reports/s holds") and "give --out elsewhere" in line
    assert "--overwrite" not in line and "another --out" not in line
    assert tree_digest(tmp_path / "reports" / "s") == before


# ---------------------------------------------------------------------------------------------
# U8: a bag with 1 KB of random bytes in the middle was accepted (rc 0), its grids garbage


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_bag_with_random_bytes_in_a_message_is_refused_naming_it(tmp_path, seed):
    from test_readers import _write_ros1

    bag = tmp_path / "s.bag"
    _write_ros1(bag, [list(3.0 + 0.5 * np.sin(np.linspace(0, 6, 1200) + 0.1 * k)) for k in range(20)])
    data = bytearray(bag.read_bytes())
    ops = [i for i in range(len(data)) if data.startswith(b"op=\x02", i)]  # the message-data records
    at = ops[10] + 800 + 300 * seed  # inside message 10's ranges
    data[at:at + 1024] = np.random.default_rng(seed).bytes(1024)
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    r = run("grids", bad, "--out", tmp_path / "x.tcseq", "--egomotion", "none", "--no-progress")
    assert r.exit_code == 2 and "/scan message 10 (recorded at 101.000 s): the message is damaged" in error_line(r)
    assert not (tmp_path / "x.tcseq").exists()
    r = run("grids", bad, "--out", tmp_path / "x.tcseq", "--egomotion", "none", "--keep-partial", "--no-progress")
    assert json.loads((tmp_path / "x.tcseq" / "meta.json").read_text())["frames"] == 10, r.output
    # The clean bag still reads whole.
    assert run("grids", bag, "--out", tmp_path / "c.tcseq", "--egomotion", "none", "--no-progress").exit_code == 0


def test_laserscan_fields_that_disagree_are_damage():
    from types import SimpleNamespace

    from trackcmp.readers.base import SourceError
    from trackcmp.readers.rosbag import checked_laserscan

    good = dict(angle_min=-1.0, angle_max=1.0, angle_increment=0.5, range_min=0.1, range_max=10.0,
                ranges=np.ones(5, np.float32), intensities=np.zeros(0, np.float32))
    assert checked_laserscan(SimpleNamespace(**good), "m").tolist() == [1.0] * 5
    for change, says in ((dict(angle_increment=float("nan")), "angle_increment not a number"),
                         (dict(angle_min=-1e9), "angles from"), (dict(angle_increment=0.0), "angles from"),
                         (dict(ranges=np.ones(40, np.float32)), "its angles give 5 beams but it holds 40"),
                         (dict(intensities=np.ones(3, np.float32)), "3 intensities for 5 ranges"),
                         (dict(ranges=np.array([1, 2, 3e30, 4, 5], np.float32)), "1 of its 5 ranges are no distance")):
        with pytest.raises(SourceError, match=says):
            checked_laserscan(SimpleNamespace(**{**good, **change}), "m")
    marks = np.array([1, np.nan, np.inf, -np.inf, 0], np.float32)  # NaN and inf are marks, not damage
    assert np.isnan(checked_laserscan(SimpleNamespace(**{**good, "ranges": marks}), "m")[1])


# ---------------------------------------------------------------------------------------------
# U7: a truncated ROS1 bag: the message named byte 4,117 (its first chunk's start) of a file cut at
# 392,431, and --keep-partial kept nothing although the README says it keeps the frames before the damage


@pytest.mark.parametrize("compression", ["none", "bz2"])
def test_a_truncated_ros1_bag_names_where_its_messages_stop_and_keeps_the_frames_before(tmp_path, compression):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from test_readers import _laserscan

    from trackcmp.sequence import Sequence

    ts = get_typestore(Stores.ROS1_NOETIC)
    bag = tmp_path / "s.bag"
    w = Writer(bag)
    if compression == "bz2":
        w.set_compression(Writer.CompressionFormat.BZ2)
    w.chunk_threshold = 4000  # several chunks, as a long recording has: a cut loses the last one only
    with w:
        c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for k in range(30):
            msg = _laserscan(ts, 100.0 + 0.1 * k, list(3.0 + 0.5 * np.sin(np.linspace(0, 6, 180) + 0.1 * k)))
            w.write(c, int((100.0 + 0.1 * k) * 1e9), ts.serialize_ros1(msg, "sensor_msgs/msg/LaserScan"))
    data = bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # the index, at the end, is gone; the chunk is cut short
    opts = ["--egomotion", "none", "--no-progress"]
    r = run("grids", cut, "--out", tmp_path / "x.tcseq", *opts)
    assert r.exit_code == 2 and not (tmp_path / "x.tcseq").exists()
    line = error_line(r)
    offset = int(line.split("truncated or corrupt at byte ")[1].split(" of ")[0].replace(",", ""))
    assert "whole messages before that byte were read" in line and offset > 4200  # not the first chunk's start
    if compression == "none":  # the first message cut short
        assert len(data) * 0.6 - 1000 < offset <= len(data) * 0.6
    r = run("grids", cut, "--out", tmp_path / "x.tcseq", "--keep-partial", *opts)
    assert "kept in" in r.output and "Traceback" not in r.output, r.output
    assert run("grids", bag, "--out", tmp_path / "whole.tcseq", *opts).exit_code == 0
    part, whole = Sequence(tmp_path / "x.tcseq"), Sequence(tmp_path / "whole.tcseq")
    assert 10 <= part.frames < whole.frames
    assert np.array_equal(part.grids[:], whole.grids[: part.frames])  # the frames before the damage, as they were


# ---------------------------------------------------------------------------------------------
# Every bad input one line: a bad or missing option or argument too (it was click's framed box)


@pytest.mark.parametrize("args, says", [
    (["simulate", "intersection", "--frames", "abc", "--out", "x.tcseq"], "Invalid value for '--frames'"),
    (["evaluate"], "Missing argument 'sequence'"),
    (["nosuch"], "No such command 'nosuch'"),
    (["--bogus"], "No such option: --bogus"),
    (["compare", "--egomotion"], "Option '--egomotion' requires an argument"),
])
def test_a_usage_error_is_one_line_naming_the_option(tmp_path, monkeypatch, args, says):
    monkeypatch.chdir(tmp_path)
    r = run(*args)
    assert r.exit_code == 2 and says in error_line(r)
    assert [ln for ln in r.output.splitlines() if ln.strip()] == [error_line(r)] and "╭" not in r.output
