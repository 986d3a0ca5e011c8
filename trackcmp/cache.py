"""The cache of simulated and converted sequences that ``trackcmp compare`` shares between runs.

* An entry is built under an exclusive lock (``fcntl.flock`` on ``ENTRY.lock`` beside it): a second
  ``compare`` wanting the same entry waits, then uses the first's completed entry.
* A converted recording is keyed by what it is, not by its folder's name: the resolved path, the
  size and modification time of the file (or of every file in the folder), and the gridding
  options; a different recording in a folder of the same name gets its own entry.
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


def recording_key(source, options: list[str] | tuple = ()) -> str:
    """A short hash of a recording's identity (resolved path, size and mtime of its files) and the gridding options."""
    root = Path(source).resolve()
    files = []
    if root.is_dir():
        for dirpath, dirnames, names in os.walk(root):
            dirnames.sort()
            for n in sorted(names):
                p = Path(dirpath) / n
                try:
                    st = p.stat()
                except OSError:
                    continue
                files.append([str(p.relative_to(root)), st.st_size, st.st_mtime_ns])
    else:
        st = root.stat()
        files.append([root.name, st.st_size, st.st_mtime_ns])
    doc = json.dumps({"path": str(root), "files": files, "options": list(options)}, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:12]


@contextmanager
def entry_lock(entry: Path, say: Callable[[str], None] = print) -> Iterator[None]:
    """Hold an exclusive lock on ``entry`` (a file ``ENTRY.lock`` beside it) while the block runs."""
    entry = Path(entry)
    entry.parent.mkdir(parents=True, exist_ok=True)
    lock = entry.with_name(entry.name + ".lock")
    with open(lock, "a+") as fh:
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
