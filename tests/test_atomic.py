"""Atomic writes: the old file survives a failed write and no temporary file is left behind."""

import pytest

from trackcmp import atomic


def test_write_replaces_and_failure_keeps_the_old_file(tmp_path):
    path = tmp_path / "sub" / "out.json"
    atomic.write_text(path, "first")
    assert path.read_text() == "first"
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash mid-write")
    assert path.read_text() == "first"
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.json"]
    atomic.write_bytes(path, b"second")
    assert path.read_bytes() == b"second"


def test_partial_path_keeps_the_suffix_and_is_unique():
    import os
    import re

    a, b = atomic.partial_path("a/fig.png"), atomic.partial_path("a/fig.png")
    assert re.fullmatch(rf"fig\.{os.getpid()}-[0-9a-f]{{8}}\.partial\.png", a.name), a.name
    assert a != b and a.parent == b.parent == atomic.Path("a")


def test_leftovers_of_a_killed_writer_are_swept_and_nothing_else(tmp_path):
    import os
    import subprocess
    import sys
    import time

    from trackcmp.outputs import staged_files

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead, live = int(gone.stdout), os.getppid()  # a process that has exited; one that runs (our parent)
    old = time.time() - 2 * atomic.STALE_AFTER_S
    names = {
        f"results.{dead}-0123abcd.partial.json": True,  # a killed write: swept
        f".{dead}-89abcdef.partial": True,  # a killed report's staging directory: swept
        f"figures.{dead}-00ff00ff.old": True,  # a directory being replaced: swept
        f"results.{live}-0123abcd.partial.json": False,  # its writer still runs: kept
        f"notes.{dead}-0123abcd.old": False,  # a file, not one of our replaced directories: kept
        "results.json": False,
        "mine.partial": False,  # not one of our names: kept
    }
    for name in names:
        p = tmp_path / name
        p.mkdir() if name.startswith(".") or name.startswith("figures") else p.write_text("x")
        os.utime(p, (old, old))
    young = tmp_path / f"report.{dead}-11112222.partial.md"
    young.write_text("x")  # just written (it may be a writer on another machine sharing the folder): kept
    atomic.write_text(tmp_path / "new.json", "{}")
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {n for n, swept in names.items() if not swept} | {young.name, "new.json"}
    # a report's staging sweeps its output folder likewise
    stale = tmp_path / "report" / f".{dead}-deadbeef.partial"
    stale.mkdir(parents=True)
    os.utime(stale, (old, old))
    with staged_files(tmp_path / "report") as stage:
        (stage / "report.md").write_text("# r")
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == ["report.md"]
