"""A sweep of the faults a careful user would try (issue 44's target): every command that writes,
given bad paths, existing outputs of every kind, its own inputs, corrupted and truncated files, odd
option values, a full or read-only disk, odd names, kill -9 and a second run at once.

Each case is one row of a table: a setup that returns the command line, what must come of it (a
result, one error line, or either) and the files that must come out of it unchanged.  Every case
checks the same things: no traceback; exit status 0 or 2; a refusal is one ``trackcmp: error:``
line (naming what it says where a case gives that); no protected file changed (the inputs always,
and the user's files the case put beside the output); no ``*.partial`` left in sight.
"""

from __future__ import annotations

import errno
import gzip
import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from fakes import TINY_CALIB
from test_data_safety import carmen_log, run, tiny_sequence


@dataclass
class Case:
    args: list
    expect: str = "error"  # "ok", "error" or "either"
    says: str | None = None  # in the error line
    protect: list = field(default_factory=list)  # paths (files or folders) that must not change
    patch: Callable | None = None  # applied with monkeypatch before the command (a full disk ...)


@dataclass
class Assets:
    root: Path
    seq: Path
    res: Path
    log: Path
    calib: Path
    det: Path


@pytest.fixture(scope="module")
def assets(tmp_path_factory) -> Assets:
    root = tmp_path_factory.mktemp("assets")
    seq = tiny_sequence(root / "seq.tcseq")
    res = root / "res.json"
    r = run("evaluate", seq, "-t", "persistence", "--shown", 2, "--hidden", 2, "--bootstrap", 10, "--out", res, "--no-progress")
    assert r.exit_code == 0, r.output
    log = carmen_log(root / "room.log.gz", frames=12)
    (root / "calib.txt").write_text(TINY_CALIB)
    (root / "det.txt").write_text("0,2,100,100,200,200,0.9,1.5,1.6,3.9,1.0,1.5,10.0,0.0,0.0\n")
    return Assets(root, seq, res, log, root / "calib.txt", root / "det.txt")


def digest(p: Path) -> dict:
    p = Path(p)
    if p.is_symlink():
        return {".": "link:" + os.readlink(p)}
    if p.is_file():
        return {".": hashlib.sha256(p.read_bytes()).hexdigest()}
    if not p.exists():
        return {}
    return {str(q.relative_to(p)): hashlib.sha256(q.read_bytes()).hexdigest() for q in sorted(p.rglob("*")) if q.is_file()}


def mine(p: Path, text: str = "years of work") -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def mine_dir(p: Path) -> Path:
    mine(p / "thesis.tex")
    mine(p / "chapters" / "one.tex")
    return p


# -- the commands, cheaply -----------------------------------------------------------------------

def SIM(out, *x):
    return ["simulate", "intersection", "--frames", 6, "--out", out, "--no-progress", *x]


def GRIDS(a, out, *x):
    return ["grids", a.log, "--out", out, "--egomotion", "none", "--no-progress", *x]


def EVAL(a, out, *x):
    return ["evaluate", a.seq, "-t", "persistence", "--shown", 2, "--hidden", 2, "--bootstrap", 10, "--out", out, "--no-progress", *x]


def TRACK(a, out, *x):
    return ["track", a.seq, "--out", out, *x]


def REPORT(a, out, *x):
    return ["report", a.res, "--out", out, "--no-gif", *x]


def ODO(a, out, *x):
    return ["odometry", a.log, "--out", out, "--on-failure", "mark", "--no-progress", *x]


def COMPARE(a, out, *x):
    return ["compare", a.seq, "--trackers", "persistence", "--shown", 2, "--hidden", 2, "--bootstrap", 10, "--max-windows", 1,
            "--no-gif", "--no-progress", "--out", out, *x]


def TRAIN(a, out, *x):
    return ["train", a.seq, "--arch", "rnn16", "--steps", 1, "--seq-len", 8, "--shown", 2, "--hidden", 2, "--batch", 1,
            "--val-every", 1000, "--no-progress", "--out", out, *x]


def DETECT(a, out, *x):
    return ["simulate", "detections", a.seq, "--out", out, *x]


WRITERS = {  # name: (command line of (assets, out, *extra), out is a whole file/folder (True) or a folder of files (False))
    "simulate": (lambda a, out, *x: SIM(out, *x), True),
    "grids": (GRIDS, True),
    "evaluate": (EVAL, True),
    "track": (TRACK, True),
    "report": (REPORT, False),
    "odometry": (ODO, False),
    "compare": (COMPARE, False),
    "train": (TRAIN, False),
}
INPUT_OF = {"grids": "log", "evaluate": "seq", "track": "seq", "report": "res", "odometry": "log", "compare": "seq", "train": "seq"}

CASES: dict[str, Callable[[Path, Assets], Case]] = {}


def case(name: str):
    def add(f):
        assert name not in CASES, name
        CASES[name] = f
        return f
    return add


# -- outputs: what --out names ----------------------------------------------------------------------

for _w, (_cmd, _whole) in WRITERS.items():
    def _user_file(t, a, cmd=_cmd):
        f = mine(t / "notes.txt")
        return Case(cmd(a, f, "--overwrite") if cmd is not TRAIN else cmd(a, f), protect=[f])

    def _user_dir(t, a, cmd=_cmd, whole=_whole):
        d = mine_dir(t / "mydata")
        return Case(cmd(a, d, "--overwrite") if cmd is not TRAIN else cmd(a, d), expect="error" if whole else "either", protect=[d])

    def _symlink(t, a, cmd=_cmd):
        f = mine(t / "precious.txt")
        (t / "link").symlink_to(f)
        return Case(cmd(a, t / "link", "--overwrite") if cmd is not TRAIN else cmd(a, t / "link"), protect=[f, t / "link"])

    def _under_a_file(t, a, cmd=_cmd):
        f = mine(t / "afile")
        return Case(cmd(a, f / "sub" / "out"), protect=[f])

    def _deep_new(t, a, cmd=_cmd, name=_w):
        out = t / "a" / "b" / "c" / ("out.json" if name == "evaluate" else "out.txt" if name == "track" else "out")
        return Case(cmd(a, out), expect="ok")

    case(f"outputs/{_w}/over-a-users-file")(_user_file)
    case(f"outputs/{_w}/over-a-users-folder")(_user_dir)
    case(f"outputs/{_w}/through-a-symlink")(_symlink)
    case(f"outputs/{_w}/under-a-file")(_under_a_file)
    if _w != "train":
        case(f"outputs/{_w}/in-new-folders")(_deep_new)
    if _w in INPUT_OF:
        def _is_input(t, a, cmd=_cmd, name=_w):
            return Case(cmd(a, getattr(a, INPUT_OF[name]), "--overwrite") if cmd is not TRAIN else cmd(a, a.seq), says="input")

        def _inside_input(t, a, cmd=_cmd, name=_w):
            inp = getattr(a, INPUT_OF[name])
            return Case(cmd(a, inp / "x", "--overwrite") if cmd is not TRAIN else cmd(a, inp / "x"))

        case(f"outputs/{_w}/is-its-input")(_is_input)
        case(f"outputs/{_w}/inside-its-input")(_inside_input)


for _w in ("simulate", "evaluate", "track", "report", "odometry"):
    def _again(t, a, name=_w):
        cmd = WRITERS[name][0]
        out = t / ("o.json" if name in ("evaluate", "track") else "o")
        assert run(*cmd(a, out)).exit_code == 0
        return Case(cmd(a, out), says="--overwrite", protect=[out])

    def _again_overwrite(t, a, name=_w):
        cmd = WRITERS[name][0]
        out = t / ("o.json" if name in ("evaluate", "track") else "o")
        assert run(*cmd(a, out)).exit_code == 0
        if name in ("report", "odometry"):
            mine(out / "README.md")  # the user's file beside the output
            return Case(cmd(a, out, "--overwrite"), expect="ok", protect=[out / "README.md"])
        return Case(cmd(a, out, "--overwrite"), expect="ok")

    case(f"outputs/{_w}/exists-without-overwrite")(_again)
    case(f"outputs/{_w}/exists-with-overwrite")(_again_overwrite)


@case("outputs/evaluate/a-users-examples-file")
def _(t, a):
    ex = mine(t / "r.examples.npz")
    return Case(EVAL(a, t / "r.json", "--overwrite"), says="r.examples.npz", protect=[ex])


@case("outputs/track/kitti-ground-truth")
def _(t, a):
    gt = mine(t / "label_02" / "0001.txt", "0 1 Car 0 0 -1.57 100 150 200 250 1.5 1.6 3.9 1.0 1.5 10.0 -1.57\n")
    return Case(["track", "--detections", a.det, "--calib", a.calib, "--out", gt, "--overwrite"], says="ground-truth", protect=[gt])


@case("outputs/report/a-users-figures")
def _(t, a):
    assert run(*REPORT(a, t / "rep")).exit_code == 0
    fig = mine(t / "rep" / "figures" / "my-plot.png")
    return Case(REPORT(a, t / "rep", "--overwrite"), expect="ok", protect=[fig])


@case("outputs/detections/into-its-input")
def _(t, a):
    return Case(DETECT(a, a.seq, "--overwrite"), says="input")


@case("outputs/detections/a-users-kitti-folder")
def _(t, a):
    d = t / "kitti"
    mine(d / "label_02" / "0000.txt")
    return Case(DETECT(a, d, "--overwrite"), protect=[d])


@case("outputs/train/a-users-metrics")
def _(t, a):
    f = mine(t / "run" / "metrics.csv")
    return Case(TRAIN(a, t / "run", "--resume"), says="metrics.csv", protect=[f])


@case("outputs/compare/default-folder-of-a-users-report")
def _(t, a):
    os.chdir(t)
    f = mine(t / "reports" / "seq" / "report.md", "# mine")
    return Case(COMPARE(a, "OUT")[:-2], says="the default report folder", protect=[f])


# -- bad files --------------------------------------------------------------------------------------

def _damaged_seq(t, a, how):
    s = t / "s.tcseq"
    shutil.copytree(a.seq, s)
    if how == "meta-truncated":
        (s / "meta.json").write_bytes((s / "meta.json").read_bytes()[:40])
    elif how == "meta-random":
        (s / "meta.json").write_bytes(np.random.default_rng(0).bytes(300))
    elif how == "grids-truncated":
        (s / "grids.npy").write_bytes((s / "grids.npy").read_bytes()[:200])
    elif how == "no-meta":
        (s / "meta.json").unlink()
    elif how == "meta-newer":
        m = json.loads((s / "meta.json").read_text())
        m["version"] = 99
        (s / "meta.json").write_text(json.dumps(m))
    return s


for _how in ("meta-truncated", "meta-random", "grids-truncated", "no-meta", "meta-newer"):
    def _bad_seq(t, a, how=_how):
        s = _damaged_seq(t, a, how)
        return Case(EVAL(a, t / "r.json")[:1] + [s] + EVAL(a, t / "r.json")[2:], says="s.tcseq", protect=[s])

    def _bad_seq_compare(t, a, how=_how):
        s = _damaged_seq(t, a, how)
        return Case(COMPARE(a, t / "rep")[:1] + [s] + COMPARE(a, t / "rep")[2:], says="s.tcseq", protect=[s])

    case(f"bad-files/evaluate/sequence-{_how}")(_bad_seq)
    case(f"bad-files/compare/sequence-{_how}")(_bad_seq_compare)


def _bad_results(t, a, how):
    r = t / "r.json"
    if how == "truncated":
        r.write_bytes(a.res.read_bytes()[:100])
    elif how == "random":
        r.write_bytes(np.random.default_rng(1).bytes(500))
    elif how == "other-schema":
        r.write_text('{"schema": "someone-else"}')
    elif how == "a-folder":
        r.mkdir()
    elif how == "missing":
        pass
    elif how == "examples-corrupt":
        shutil.copy(a.res, r)
        (t / json.loads(a.res.read_text())["examples_file"]).write_bytes(b"PK\x03\x04 not a zip")
    return r


for _how in ("truncated", "random", "other-schema", "a-folder", "missing", "examples-corrupt"):
    def _bad_res(t, a, how=_how):
        r = _bad_results(t, a, how)
        return Case(["report", r, "--out", t / "rep", "--no-gif"], says="r.json", protect=[r])

    case(f"bad-files/report/results-{_how}")(_bad_res)


def _carmen_variant(t, a, how):
    text = gzip.decompress(a.log.read_bytes()).decode().splitlines()
    p = t / "bad.log"
    if how == "truncated-gz":
        p = t / "bad.log.gz"
        p.write_bytes(a.log.read_bytes()[: len(a.log.read_bytes()) // 2])
    elif how == "random":
        p.write_bytes(np.random.default_rng(2).bytes(3000))
    elif how == "empty-scan":
        text[3] = "FLASER 0 " + " ".join(text[3].split()[183:])
        p.write_text("\n".join(text) + "\n")
    elif how == "non-number":
        text[3] = text[3].replace(text[3].split()[5], "abc", 1)
        p.write_text("\n".join(text) + "\n")
    elif how == "short-line":
        text[3] = "FLASER 181 1.0 2.0"
        p.write_text("\n".join(text) + "\n")
    elif how == "empty-file":
        p.write_bytes(b"")
    return p


for _how in ("truncated-gz", "random", "empty-scan", "non-number", "short-line", "empty-file"):
    def _bad_log(t, a, how=_how):
        p = _carmen_variant(t, a, how)
        return Case(["grids", p, "--out", t / "g.tcseq", "--egomotion", "none", "--no-progress"], says=p.name, protect=[p])

    def _bad_log_odo(t, a, how=_how):
        p = _carmen_variant(t, a, how)
        return Case(["odometry", p, "--out", t / "odo", "--no-progress"], says=p.name, protect=[p])

    case(f"bad-files/grids/carmen-{_how}")(_bad_log)
    case(f"bad-files/odometry/carmen-{_how}")(_bad_log_odo)


@case("bad-files/grids/bag-random")
def _(t, a):
    p = t / "x.bag"
    p.write_bytes(b"#ROSBAG V2.0\n" + np.random.default_rng(3).bytes(2000))
    return Case(["grids", p, "--out", t / "g.tcseq", "--no-progress"], says="x.bag", protect=[p])


@case("bad-files/evaluate/checkpoint-random")
def _(t, a):
    p = t / "m.pt"
    p.write_bytes(np.random.default_rng(4).bytes(2000))
    return Case(EVAL(a, t / "r.json", "-t", f"deeptracking={p}"), says="m.pt", protect=[p])


@case("bad-files/evaluate/checkpoint-missing")
def _(t, a):
    return Case(EVAL(a, t / "r.json", "-t", f"deeptracking={t / 'none.pt'}"), says="none.pt")


@case("bad-files/evaluate/egomotion-file-garbage")
def _(t, a):
    p = mine(t / "ego.txt", "not numbers\n")
    return Case(EVAL(a, t / "r.json", "--egomotion", p), says="ego.txt", protect=[p])


@case("bad-files/track/config-not-json")
def _(t, a):
    p = mine(t / "c.json", "{not json")
    return Case(TRACK(a, t / "o.json", "--config", p), says="c.json", protect=[p])


@case("bad-files/track/config-an-array")
def _(t, a):
    p = mine(t / "c.json", "[1, 2]")
    return Case(TRACK(a, t / "o.json", "--config", p), says="c.json", protect=[p])


@case("bad-files/track/detections-garbage")
def _(t, a):
    p = mine(t / "d.txt", "this is not, a detection\n")
    return Case(["track", "--detections", p, "--calib", a.calib, "--out", t / "o.txt"], says="d.txt", protect=[p])


@case("bad-files/track/calib-garbage")
def _(t, a):
    p = mine(t / "cal.txt", "P0: x y z\n")
    return Case(["track", "--detections", a.det, "--calib", p, "--out", t / "o.txt"], says="cal.txt", protect=[p])


@case("bad-files/info/random-file")
def _(t, a):
    p = t / "blob.bin"
    p.write_bytes(np.random.default_rng(5).bytes(100))
    return Case(["info", p], says="blob.bin", protect=[p])


# -- option values ----------------------------------------------------------------------------------

OPTION_CASES = {
    "simulate --frames 0": lambda t, a: SIM(t / "s.tcseq", "--frames", 0),
    "simulate --frames -1": lambda t, a: SIM(t / "s.tcseq", "--frames", -1),
    "simulate --frames abc": lambda t, a: SIM(t / "s.tcseq", "--frames", "abc"),
    "simulate --range-noise -1": lambda t, a: SIM(t / "s.tcseq", "--range-noise", -1),
    "compare --frames 0": lambda t, a: ["compare", "--frames", 0, "--out", t / "rep", "--no-progress"],
    "compare --frames -3": lambda t, a: ["compare", "--frames", -3, "--out", t / "rep", "--no-progress"],
    "compare --scenario": lambda t, a: ["compare", "--scenario", "nosuch", "--out", t / "rep", "--no-progress"],
    "compare --trackers": lambda t, a: COMPARE(a, t / "rep")[:2] + ["--trackers", "nosuch"] + COMPARE(a, t / "rep")[4:],
    "compare --frames": lambda t, a: COMPARE(a, t / "rep", "--frames", 10),
    "compare --test-fraction": lambda t, a: COMPARE(a, t / "rep", "--train", "--test-fraction", 1.5),
    "evaluate --shown": lambda t, a: EVAL(a, t / "r.json", "--shown", 0),
    "evaluate --hidden": lambda t, a: EVAL(a, t / "r.json", "--hidden", -1),
    "evaluate --bootstrap": lambda t, a: EVAL(a, t / "r.json", "--bootstrap", -5),
    "evaluate --split": lambda t, a: EVAL(a, t / "r.json", "--split", "bogus"),
    "evaluate --tracker": lambda t, a: EVAL(a, t / "r.json", "-t", "nosuch"),
    "grids --extent 0": lambda t, a: GRIDS(a, t / "g.tcseq", "--extent", 0),
    "grids --extent nan": lambda t, a: GRIDS(a, t / "g.tcseq", "--extent", "nan"),
    "grids --resolution": lambda t, a: GRIDS(a, t / "g.tcseq", "--resolution", 0),
    "grids --max-range 0": lambda t, a: GRIDS(a, t / "g.tcseq", "--max-range", 0),
    "grids --max-range nan": lambda t, a: GRIDS(a, t / "g.tcseq", "--max-range", "nan"),
    "grids --egomotion": lambda t, a: ["grids", a.log, "--out", t / "g.tcseq", "--egomotion", "bogus", "--no-progress"],
    "odometry --voxel-size": lambda t, a: ODO(a, t / "odo", "--voxel-size", 0),
    "odometry --format": lambda t, a: ODO(a, t / "odo", "--format", "bogus"),
    "train --steps": lambda t, a: TRAIN(a, t / "run", "--steps", 0),
    "train --batch": lambda t, a: TRAIN(a, t / "run", "--batch", 0),
    "train --arch": lambda t, a: TRAIN(a, t / "run", "--arch", "nosuch"),
    "train --lr": lambda t, a: TRAIN(a, t / "run", "--lr", -1),
    "train --time-budget": lambda t, a: TRAIN(a, t / "run", "--time-budget", "xyz"),
    "track --tracker": lambda t, a: TRACK(a, t / "o.json", "--tracker", "nosuch"),
    "report (no results)": lambda t, a: ["report", "--out", t / "rep"],
}

#: What the error line says for an option whose message names its field, not the flag.
SAID_AS = {"--arch": "architecture", "--time-budget": "duration", "--trackers": "tracker", "--tracker": "tracker",
           "--test-fraction": "test-fraction", "--egomotion": "egomotion", "--voxel-size": "voxel"}

for _name, _args in OPTION_CASES.items():
    def _opt(t, a, args=_args, name=_name):
        flag = name.split()[1] if name.split()[1].startswith("--") else None
        return Case(args(t, a), says=SAID_AS.get(flag, flag.lstrip("-")) if flag else None)

    case(f"options/{_name}")(_opt)


# -- full and read-only disks (the writes made to fail, as the issue allows) ------------------------

def _failing_writes(code: int):
    def patch(m):
        import builtins

        import trackcmp.sequence

        real_open = builtins.open

        def failing_open(p, mode="r", *a, **k):
            if any(c in mode for c in "wax+") and "assets" not in str(p):
                raise OSError(code, os.strerror(code))
            return real_open(p, mode, *a, **k)

        def failing_write(self, *a, **k):
            raise OSError(code, os.strerror(code))

        m.setattr(Path, "write_bytes", failing_write)
        m.setattr(Path, "write_text", failing_write)
        m.setattr(trackcmp.sequence, "open", failing_open, raising=False)
        m.setattr("numpy.save", lambda *a, **k: failing_write(None))
    return patch


for _code, _kind in ((errno.ENOSPC, "full"), (errno.EROFS, "read-only")):
    for _w in ("simulate", "grids", "evaluate", "track", "report", "odometry"):
        def _disk(t, a, name=_w, code=_code):
            cmd = WRITERS[name][0]
            out = t / ("o.json" if name in ("evaluate", "track") else "o")
            return Case(cmd(a, out), says=f"cannot write {t / 'o'}", patch=_failing_writes(code))

        case(f"disks/{_kind}/{_w}")(_disk)


# -- odd paths --------------------------------------------------------------------------------------

ODD_NAMES = {
    "unicode": "résultats-ü-漢字",
    "spaces": "my results  (v2)",
    "long-250-bytes": "a" * 240,
    "leading-dash": "-x",
    "newline": "a\nb",
}
for _label, _stem in ODD_NAMES.items():
    def _odd_eval(t, a, stem=_stem):
        return Case(EVAL(a, t / f"{stem}.json"), expect="ok")

    def _odd_sim(t, a, stem=_stem):
        return Case(SIM(t / f"{stem}.tcseq"), expect="ok")

    case(f"odd-paths/evaluate/{_label}")(_odd_eval)
    case(f"odd-paths/simulate/{_label}")(_odd_sim)


@case("odd-paths/evaluate/name-too-long")
def _(t, a):
    return Case(EVAL(a, t / ("b" * 300 + ".json")), says="more than the 255")


@case("odd-paths/simulate/name-too-long")
def _(t, a):
    return Case(SIM(t / ("b" * 300 + ".tcseq")), says="more than the 255")


@case("odd-paths/evaluate/dangling-link-parent")
def _(t, a):
    (t / "gone").symlink_to(t / "nowhere")
    return Case(EVAL(a, t / "gone" / "r.json"), says="dangling link")


@case("odd-paths/evaluate/non-utf8")
def _(t, a):
    return Case(EVAL(a, Path(os.fsdecode(os.fsencode(t) + b"/r\xff.json"))), expect="ok")


@case("odd-paths/compare/input-through-a-symlink")
def _(t, a):
    (t / "l.tcseq").symlink_to(a.seq)
    return Case(COMPARE(a, t / "rep")[:1] + [t / "l.tcseq"] + COMPARE(a, t / "rep")[2:], expect="ok")


@case("odd-paths/evaluate/relative-dotdot")
def _(t, a):
    (t / "sub").mkdir()
    os.chdir(t / "sub")
    return Case(EVAL(a, Path("..") / "r.json"), expect="ok")


# -- the sweep -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(CASES))
def test_fault(name, assets, tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    c = CASES[name](tmp_path, assets)
    protect = [assets.root, *c.protect]
    before = {str(p): digest(p) for p in protect}
    with monkeypatch.context() as m:
        if c.patch:
            c.patch(m)
        r = run(*c.args)
    out = r.output
    assert "Traceback" not in out, out
    assert r.exit_code in (0, 2), out
    if c.expect != "either":
        assert r.exit_code == (0 if c.expect == "ok" else 2), out
    if r.exit_code == 2:
        errors = [ln for ln in out.splitlines() if ln.startswith("trackcmp: error:")]
        assert len(errors) == 1 and errors[0].strip() != "trackcmp: error:", out
        if c.says:
            assert c.says in errors[0], errors[0]
    after = {str(p): digest(p) for p in protect}
    lost = {p: sorted(k for k, v in d.items() if after[p].get(k) != v) for p, d in before.items()}  # new files are no loss
    assert not any(lost.values()), f"data lost: {lost}: {out}"
    shown = [p for p in tmp_path.rglob("*") if ".partial" in p.name and not p.name.startswith(".")]
    assert not shown, shown


def test_the_sweep_has_at_least_100_cases():
    assert len(CASES) >= 100, len(CASES)


# -- interruption and concurrency (real processes) ---------------------------------------------------

KILLED = """
import os, sys
def killed(*a, **k):
    os.kill(os.getpid(), 9)  # kill -9, in the middle of writing the new output
{patch}
from trackcmp.cli import app
sys.argv = ["trackcmp"] + sys.argv[1:]
app()
"""

KILL_POINTS = {  # command: (where it is killed, its command line of (assets, out))
    "simulate": ("from trackcmp.sequence import SequenceWriter; SequenceWriter._finish = killed",
                 lambda a, out: SIM(out, "--overwrite")),
    "evaluate": ("import trackcmp.evaluation.results as m; m.quantise_predictions = killed",
                 lambda a, out: EVAL(a, out, "--overwrite")),
    "report": ("import trackcmp.report as m; m._write_into = killed", lambda a, out: REPORT(a, out, "--overwrite")),
    "compare": ("import trackcmp.report as m; m._write_into = killed", lambda a, out: COMPARE(a, out, "--overwrite")),
    "odometry": ("import trackcmp.atomic as m; m.write_text = killed", lambda a, out: ODO(a, out, "--overwrite")),
}


@pytest.mark.parametrize("command", sorted(KILL_POINTS))
def test_kill_9_leaves_the_old_output_whole(command, assets, tmp_path):
    patch, cmd = KILL_POINTS[command]
    out = tmp_path / ("o.json" if command == "evaluate" else "o")
    env = {**os.environ, "TRACKCMP_CACHE": str(tmp_path / "cache")}
    args = [str(x) for x in cmd(assets, out)]
    assert run(*args).exit_code == 0
    before = {k: v for k, v in digest(out).items() if ".partial" not in k}
    p = subprocess.run([sys.executable, "-c", KILLED.format(patch=patch), *args], env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == -9, (p.stdout, p.stderr)
    assert {k: v for k, v in digest(out).items() if ".partial" not in k} == before  # the old output, whole
    assert run(*args).exit_code == 0  # and the next run completes over what the killed one left


@pytest.mark.parametrize("command", ["simulate", "evaluate", "report"])
def test_two_runs_at_once_give_one_whole_output(command, assets, tmp_path):
    out = tmp_path / ("o.json" if command == "evaluate" else "o")
    cmd = [str(x) for x in WRITERS[command][0](assets, out)]
    env = {**os.environ, "TRACKCMP_CACHE": str(tmp_path / "cache")}
    procs = [subprocess.Popen([sys.executable, "-m", "trackcmp.cli", *cmd], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes in ([0, 0], [0, 2]) and not any("Traceback" in o for o in outs), outs
    if command == "evaluate":
        assert json.loads(out.read_text())["schema"] == "trackcmp-results"
    elif command == "simulate":
        assert json.loads((out / "meta.json").read_text())["frames"] == 6
    else:
        assert "Generated by trackcmp" in (out / "report.md").read_text()
    assert not [p for p in tmp_path.rglob("*") if ".partial" in p.name]
