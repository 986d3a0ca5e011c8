"""Atomic file writes: write beside the target, flush to disk, then rename over it.

A reader therefore sees the old file or the new one, never half of one, and a crash mid-write
leaves the previous file intact (and at worst a ``*.partial`` file beside it, which the next write
into that directory sweeps away once its writer is gone: :func:`sweep_stale`).  Every temporary
name is unique (process id plus a random suffix, in the target's own directory, so the rename
never crosses a file system): two processes writing the same target never touch each other's
temporary files, and the last complete write wins whole.
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import shutil
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

#: Every temporary name holds this marker (``NAME.<pid>-<hex>.partial[.suffix]``).
PARTIAL_MARK = ".partial"


def unique_tag() -> str:
    """``<pid>-<8 hex digits>``: unique among processes, and among calls within one."""
    return f"{os.getpid()}-{secrets.token_hex(4)}"


#: The longest file name most file systems take, in bytes (ext4, xfs, btrfs, tmpfs).
NAME_MAX = 255


def _temp_name(head: str, tail: str) -> str:
    """``head + tail``, with ``head`` cut short (at a character boundary) where the whole would pass
    :data:`NAME_MAX` bytes: a legal long output name must not fail for its temporary name's length."""
    room = NAME_MAX - len(tail.encode())
    raw = head.encode(errors="surrogateescape")
    if len(raw) > room:
        head = raw[:room].decode(errors="ignore")
    return head + tail


def partial_path(path) -> Path:
    """A fresh temporary name beside ``path``, used while ``path`` is written; it keeps the suffix
    so tools that choose a format by extension (matplotlib, numpy) still write the right one."""
    path = Path(path)
    return path.with_name(_temp_name(path.stem, f".{unique_tag()}{PARTIAL_MARK}{path.suffix}"))


def partial_dir(path) -> Path:
    """A fresh temporary directory name beside the directory ``path`` (``NAME.<pid>-<hex>.partial``)."""
    path = Path(path)
    return path.with_name(_temp_name(path.name, f".{unique_tag()}{PARTIAL_MARK}"))


#: The temporary names this module makes: ``.<pid>-<hex>.partial`` (a staging directory),
#: ``NAME.<pid>-<hex>.partial[.suffix]`` and ``NAME.<pid>-<hex>.old`` (a directory being replaced).
_TEMP_NAME = re.compile(r"(?:^|\.)(\d+)-[0-9a-f]{8}(?:\.partial(?:\.[^.]+)?|\.old)$")
#: Leftovers younger than this are never swept, even of a process that has gone: the process could
#: live on another machine sharing the directory.
STALE_AFTER_S = 3600.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # it exists (or we cannot tell): keep its files
    return True


def sweep_stale(directory, now: float | None = None) -> list[Path]:
    """Remove the temporary files and directories that a killed writer (SIGKILL, power loss) left in
    ``directory``: only names this module makes, of a process that no longer runs, older than
    :data:`STALE_AFTER_S`.  Returns what was removed; never raises."""
    now = time.time() if now is None else now
    gone = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return gone
    for e in entries:
        m = _TEMP_NAME.search(e.name)
        if not m or int(m.group(1)) == os.getpid() or (e.name.endswith(".old") and not e.is_dir(follow_symlinks=False)):
            continue
        try:
            age = now - e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if age > STALE_AFTER_S and not _alive(int(m.group(1))):
            _remove(Path(e.path))
            gone.append(Path(e.path))
    return gone


def _remove(p: Path) -> None:
    """Best-effort removal of a temporary file or directory: a failure to clean up must never hide
    the error that made the cleanup necessary."""
    try:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    except OSError:
        pass


#: The errors of a write that the user fixes on their side, by errno: (what happened, what to do).
_WRITE_FAILURES = {
    errno.ENOSPC: ("no space left on the device", "free some space, or write elsewhere"),
    errno.EDQUOT: ("the disk quota is exceeded", "free some space, or write elsewhere"),
    errno.EROFS: ("the file system is read-only", "write elsewhere"),
    errno.EACCES: ("permission denied", "write elsewhere"),
}


def write_error(e: BaseException, path) -> BaseException:
    """The error to raise for a write of ``path`` that failed with ``e``: a full, over-quota or
    read-only disk as a one-line :class:`~trackcmp.errors.WriteFailed` naming ``path`` (the output
    asked for, not a temporary name; also a WriteFailed of a file inside it); anything else ``e`` itself."""
    from .errors import WriteFailed

    if isinstance(e, WriteFailed):  # a write inside an output of many files: named by the output
        return WriteFailed(path, e.why, e.advice)
    known = _WRITE_FAILURES.get(getattr(e, "errno", None)) if isinstance(e, OSError) else None
    return e if known is None else WriteFailed(path, *known)


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``, on error it is removed
    (a full or read-only disk then raises :func:`write_error`, naming ``path``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path.parent)
    tmp = partial_path(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        _remove(tmp)
        failure = write_error(e, path)
        if failure is e:
            raise
        raise failure from None


def replace_dir(new: Path, target: Path) -> Path:
    """Move the complete directory ``new`` to ``target``, replacing a directory there.

    The old directory is first renamed aside (a unique name), the new one renamed in, and only
    then the old one deleted; if the second rename fails the old one is put back.
    """
    new, target = Path(new), Path(target)
    if not target.exists() and not target.is_symlink():
        os.replace(new, target)
        return target
    old = target.with_name(_temp_name(target.name, f".{unique_tag()}.old"))
    os.replace(target, old)
    try:
        os.replace(new, target)
    except BaseException:
        os.replace(old, target)
        raise
    _remove(old)
    return target


def write_bytes(path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path, text: str, errors: str = "strict") -> Path:
    """``errors``: as for :meth:`str.encode` (UTF-8), e.g. ``"replace"`` for a document that names
    paths which are not UTF-8 (a path's undecodable bytes arrive as surrogates)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", errors=errors)
    return Path(path)


def json_default(o):
    """``json.dump(..., default=json_default)``: numpy scalars and arrays, and paths, as plain JSON."""
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot store a {type(o).__name__} as JSON")


def save_figure(fig, path, **savefig_kwargs) -> Path:
    """Save a matplotlib figure atomically and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, **savefig_kwargs)
    finally:
        plt.close(fig)
    return Path(path)
