"""The cache of simulated and converted sequences that ``trackcmp compare`` shares between runs.

* An entry is built under an exclusive lock (``fcntl.flock`` on ``ENTRY.lock`` beside it): a second
  ``compare`` wanting the same entry waits, then uses the first's completed entry.
* A converted recording is keyed by what it is, not by its folder's name or its files' times: the
  content of the file (or of every file in the folder, with their names) and the gridding options;
  a different recording in a folder of the same name gets its own entry, and a copy of the same
  recording (restored, mounted again) finds the entry of the original.
* An entry that fails to open is rebuilt, with a message; ``refresh`` rebuilds it anyway.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator


def recording_key(source, options: list[str] | tuple = (), memo: Path | None = None) -> str:
    """A short hash of a recording's content (the name and sha256 of each of its files) and the
    gridding options.

    By content, not by modification time: a recording copied or restored anew (a backup, a dataset
    mounted again, ``cp`` without ``-p``) is the same recording, and its cached grids, and the
    training runs keyed by them, are found again.  ``memo`` (a JSON file) remembers each file's hash
    by its path, size and modification time, so that only new or changed files are read again.
    """
    root = Path(source).resolve()
    if root.is_dir():
        paths = []
        for dirpath, dirnames, names in os.walk(root):
            dirnames.sort()
            paths += [Path(dirpath) / n for n in sorted(names)]
    else:
        paths = [root]
    known = _read_memo(memo)
    files, hashed = [], False
    for p in paths:
        try:
            st = p.stat()
        except OSError:
            continue
        stamp = [st.st_size, st.st_mtime_ns]
        entry = known.get(str(p))
        if not (isinstance(entry, list) and len(entry) == 3 and entry[:2] == stamp):
            entry = [*stamp, file_sha256(p)]
            known[str(p)], hashed = entry, True
        files.append([str(p.relative_to(root)) if p != root else root.name, entry[2]])
    if memo is not None and hashed:
        _write_memo(memo, known)
    doc = json.dumps({"files": files, "options": list(options)}, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:12]


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes (hex), read in 1 MiB blocks: recordings run to gigabytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_memo(memo: Path | None) -> dict:
    if memo is None:
        return {}
    try:
        doc = json.loads(Path(memo).read_text())
    except (OSError, ValueError):  # none yet, or damaged: hashes are read again, nothing is lost
        return {}
    return doc if isinstance(doc, dict) else {}


def _write_memo(memo: Path, known: dict) -> None:
    from . import atomic

    try:
        Path(memo).parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(Path(memo), json.dumps(known))
    except OSError:  # a read-only cache still works, only slower next time
        pass


@contextmanager
def entry_lock(entry: Path, say: Callable[[str], None] = print) -> Iterator[None]:
    """Hold an exclusive lock on ``entry`` (a file ``ENTRY.lock`` beside it) while the block runs."""
    from .atomic import write_error
    from .errors import WriteFailed

    entry = Path(entry)
    lock = entry.with_name(entry.name + ".lock")
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        fh = open(lock, "a+")
    except OSError as e:  # a read-only or full cache: one line naming it, not Errno 30
        failure = write_error(e, entry.parent)
        if failure is e:
            raise
        if (entry / "meta.json").is_file() and failure.why == "the file system is read-only":
            yield  # a complete entry on a read-only cache: nobody can be writing it, so no lock is needed
            return
        raise WriteFailed(entry.parent, failure.why, "set TRACKCMP_CACHE (or --cache) to a writable folder") from None
    with fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            say(f"waiting for another trackcmp that is building {entry}")
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def entry_problem(entry: Path) -> str | None:
    """None if the cached sequence ``entry`` opens and its last frame reads; else why not."""
    from .sequence import Sequence

    try:
        seq = Sequence(entry)
        seq.window(seq.frames - 1, 1)
    except (OSError, ValueError, IndexError, KeyError, TypeError) as e:
        return f"{type(e).__name__}: {e}"
    return None


def prepare_entry(entry: Path, refresh: bool, what: str, say: Callable[[str], None] = print) -> bool:
    """Call with the entry's lock held.  True if ``entry`` can be used as it is; otherwise make room
    for it to be rebuilt (a broken entry is removed; a readable one is left for an overwrite)."""
    entry = Path(entry)
    if not entry.exists():
        return False
    problem = entry_problem(entry)
    if problem is None and not refresh:
        say(f"using cached {what} {entry}")
        return True
    if problem is not None:
        say(f"the cached {what} {entry} cannot be read ({problem}); rebuilding it")
    from .outputs import SEQUENCE

    if not SEQUENCE.recognise(entry):  # not even a meta.json: it cannot be overwritten, so remove it (the cache's own entry)
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    return False
