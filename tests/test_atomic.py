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
