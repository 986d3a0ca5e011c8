"""Swap a folder in whole: build the complete new one beside the old, then exchange them by one rename.

A report folder (``report.md``, ``report.html``, ``figures/``, compare's ``results.json``) is replaced
as one thing, so that a reader, or a run killed at any instant, finds the complete old report or the
complete new one, never new figures under an old ``report.md``.  The folder may also hold the user's
own files (a README, notes, their own figures in ``figures/``): the output policy never deletes
what the earlier report did not write (issue 44, D7), so they are carried into the new folder.

How (:func:`swapped_folder`):

1. The new folder is built in a sibling of its own, ``.NAME.<pid>-<hex>.swap`` (same parent, so one
   file system), holding a marker file (:data:`MARKER`) that says "new, not yet swapped in".
2. When the new report is complete, every entry of the old folder that is the user's (not one the
   new report writes, nor a figure the old report's ``report.md`` shows) is carried into it: files
   as hard links (the same bytes, no copy; an edit in place shows in both), directories recreated
   with their permissions, links recreated.
3. One rename swaps them: ``renameat2(RENAME_EXCHANGE)`` (Linux 3.15+, via ctypes), which puts the new
   folder at NAME and the old one at the sibling's name in a single step.  Where the call or the
   file system lacks it: the old folder is renamed aside (to a sibling ``.swap`` name without the
   marker) and the new one renamed in: two renames, NAME briefly absent.
4. The marker is removed from NAME; a user file that changed in the old folder between step 2 and
   step 3 (replaced by an editor's save, or new) is moved into NAME; the old folder is deleted.

Recovery rule (:func:`recover`, run before every swap into NAME, i.e. by the next report written
there): a ``.NAME.<pid>-<hex>.swap`` sibling of a process that no longer runs is

* with the marker inside: a new folder never swapped in (killed in steps 1-3): deleted (its user
  files are links of those still in NAME);
* without it: an old folder swapped out (killed in step 4, or between the two renames of the
  fallback): where NAME is missing it is renamed back to NAME (the complete old report); else each
  of its user entries that NAME lacks is moved into NAME, and the rest deleted.

A marker left inside NAME itself (killed just after the exchange) is deleted.  ``.swap`` names are
never swept by :func:`trackcmp.atomic.sweep_stale`: only this rule, which first moves what is the
user's, deletes them.

The whole-folder swap is not used (the caller moves entries one by one instead, as
:func:`trackcmp.outputs.staged_files` does) where it would change or lose something: NAME a
symbolic link or a mount point, a parent directory that is not writable, NAME owned by another user
(the new folder would be ours), NAME holding this process's working directory, or a user entry that
cannot be hard-linked (another file system mounted inside, a file another user owns under
``fs.protected_hardlinks``, a directory another user owns) or more than :data:`MAX_CARRIED` of them.
Decided before anything changes.  A process (a shell) whose working directory is NAME is left in
the old, deleted folder after a swap: ``cd`` again to see the new report.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Callable, Iterator

from .atomic import _alive, _remove, _temp_name, unique_tag, write_error

#: The file that marks a folder built but not yet swapped in.
MARKER = ".trackcmp-swap-new"
#: Carry at most this many entries of the user's into a new folder; more, and entries are moved one by one.
MAX_CARRIED = 20_000
_SWAP = re.compile(r"\.(\d+)-[0-9a-f]{8}\.swap$")


class CannotSwap(Exception):
    """The whole-folder swap would change or lose something here (see the module docstring)."""


def _step(what: str, path) -> None:
    """Called before each change this module makes to the file system (tests crash here)."""


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names ``a`` and ``b`` (both existing) in one step; False where the system cannot."""
    import ctypes

    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # not Linux, or a libc before 2.28
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):  # a file system without it
        return False
    raise OSError(err, os.strerror(err), str(b))


def _siblings(target: Path) -> Iterator[tuple[Path, int]]:
    """The ``.swap`` siblings of ``target`` (this module's names for it), with their process ids."""
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return
    for e in entries:
        m = _SWAP.search(e.name)
        if m and e.name == _temp_name(f".{target.name}", m.group(0)) and e.is_dir(follow_symlinks=False):
            yield Path(e.path), int(m.group(1))


def _swap_name(target: Path) -> Path:
    return target.with_name(_temp_name(f".{target.name}", f".{unique_tag()}.swap"))


def _owned_by_us(p: Path) -> bool:
    return not hasattr(os, "getuid") or os.lstat(p).st_uid == os.getuid()


def check_swappable(target) -> None:
    """:class:`CannotSwap` where ``target`` must not be swapped whole (see the module docstring)."""
    target = Path(os.path.abspath(target))
    parent = target.parent
    if not os.access(parent if parent.exists() else parent.parent, os.W_OK | os.X_OK):
        raise CannotSwap(f"{parent} is not writable")
    if not target.exists() and not target.is_symlink():
        return
    if target.is_symlink() or not target.is_dir():
        raise CannotSwap(f"{target} is a link or not a directory")
    if os.stat(target).st_dev != os.stat(parent).st_dev or os.path.ismount(target):
        raise CannotSwap(f"{target} is a mount point")
    if not _owned_by_us(target):
        raise CannotSwap(f"{target} belongs to another user")
    cwd = Path(os.getcwd()).resolve()
    if cwd == target.resolve() or target.resolve() in cwd.parents:
        raise CannotSwap(f"{target} holds the working directory")


def _walk(old: Path, skip: Callable[[str], bool], rel: str = "") -> Iterator[tuple[str, os.DirEntry]]:
    """Every entry under ``old`` (directories before their contents) whose relative path ``skip`` refuses."""
    with os.scandir(old / rel if rel else old) as it:
        entries = sorted(it, key=lambda e: e.name)
    for e in entries:
        r = f"{rel}/{e.name}" if rel else e.name
        if r == MARKER or skip(r):
            continue
        yield r, e
        if e.is_dir(follow_symlinks=False):
            yield from _walk(old, skip, r)


def _carry(old: Path, new: Path, skip: Callable[[str], bool]) -> dict[str, int]:
    """Link into ``new`` every entry of ``old`` that ``skip`` refuses and ``new`` lacks; the inodes
    of the files linked, by relative path.  :class:`CannotSwap` where one cannot be, what was
    carried removed again (nothing of ``old`` is changed either way)."""
    carried: dict[str, int] = {}
    made: list[Path] = []
    made_dirs: list[tuple[Path, Path]] = []
    try:
        for count, (rel, e) in enumerate(_walk(old, skip), 1):
            if count > MAX_CARRIED:
                raise CannotSwap(f"{old} holds more than {MAX_CARRIED} entries of the user's")
            dest = new / rel
            if e.is_dir(follow_symlinks=False):
                if not _owned_by_us(Path(e.path)):
                    raise CannotSwap(f"{e.path} belongs to another user")
                if not dest.exists():
                    _step("mkdir", dest)
                    dest.mkdir()
                    made.append(dest)
                    made_dirs.append((Path(e.path), dest))
                continue
            if dest.exists() or dest.is_symlink():
                continue  # the new report writes that name (a figure of the same name): it replaces its own
            try:
                if e.is_symlink():
                    _step("symlink", dest)
                    os.symlink(os.readlink(e.path), dest)
                else:
                    _step("link", dest)
                    os.link(e.path, dest, follow_symlinks=False)
                    carried[rel] = e.inode()
            except OSError as err:
                raise CannotSwap(f"cannot carry {e.path} into the new folder: {err.strerror}") from None
            made.append(dest)
    except CannotSwap:
        for p in reversed(made):  # the new folder as it was: the report only
            _remove(p)
        raise
    for src, dest in reversed(made_dirs):  # deepest first: their permissions as the user's
        with suppress(OSError):
            shutil.copystat(src, dest, follow_symlinks=False)
    return carried


def _merge_back(old: Path, new: Path, skip: Callable[[str], bool], carried: dict[str, int] | None) -> None:
    """Move into ``new`` each user file of ``old`` that ``new`` lacks, or (``carried``: the inodes
    linked before the swap) that was replaced in ``old`` after it was linked."""
    for rel, e in _walk(old, skip):
        dest = new / rel
        if e.is_dir(follow_symlinks=False):
            continue
        lacking = not dest.exists() and not dest.is_symlink()
        replaced = carried is not None and rel in carried and e.inode() != carried[rel]
        if lacking or replaced:
            dest.parent.mkdir(parents=True, exist_ok=True)
            _step("merge", dest)
            os.replace(e.path, dest)


def recover(target, skip: Callable[[Path], Callable[[str], bool]]) -> None:
    """Finish or undo a swap into ``target`` that a killed process left (the recovery rule of the
    module docstring).  ``skip(old)``: the predicate of the old report's own entries in ``old``."""
    target = Path(os.path.abspath(target))
    marker = target / MARKER
    if marker.is_file() and _gone(_marker_pid(marker)):
        marker.unlink(missing_ok=True)
    for sibling, pid in list(_siblings(target)):
        if not _gone(pid):
            continue
        with suppress(OSError):  # what cannot be recovered now stays for the next run: nothing is deleted unmoved
            if (sibling / MARKER).exists():  # built, never swapped in
                _remove(sibling)
            elif not target.exists() and not target.is_symlink():  # swapped out, the new one never renamed in
                os.rename(sibling, target)
            else:  # swapped out: what is the user's goes back, the old report goes
                _merge_back(sibling, target, skip(sibling), None)
                shutil.rmtree(sibling)


def _gone(pid: int) -> bool:
    """The process ``pid`` no longer runs (nor is it this one): what it left may be recovered."""
    return pid <= 0 or (pid != os.getpid() and not _alive(pid))  # 0: a marker that says no process


def _marker_pid(marker: Path) -> int:
    try:
        return int(marker.read_text().strip() or 0)
    except (OSError, ValueError):
        return 0


@contextmanager
def swapped_folder(target, skip: Callable[[Path], Callable[[str], bool]]) -> Iterator[Path]:
    """Yield the folder to build the complete new ``target`` in; when the block succeeds, carry the
    user's entries of the old ``target`` into it and swap it in whole (the module docstring).  A
    failed block leaves ``target`` as it was.  ``skip(old)``: True for the paths (relative, ``/``)
    of ``old`` that belong to the old report, never carried (its ``report.md``, its own figures).
    Raises :class:`CannotSwap` on entry where ``target`` must not be swapped whole, and from the
    block's end, the new folder left complete in the yielded path for the caller to move entry by
    entry, where a user entry cannot be carried."""
    target = Path(os.path.abspath(target))
    check_swappable(target)
    recover(target, skip)
    target.parent.mkdir(parents=True, exist_ok=True)
    build = _swap_name(target)
    _step("mkdir", build)
    build.mkdir()
    marked = False
    try:
        (build / MARKER).write_text(str(os.getpid()))
        marked = True
        yield build
        old, carried = _swap_in(build, target, skip)
    except CannotSwap:
        raise  # the new folder stays complete in ``build``, for the caller to move and remove
    except BaseException as e:
        if not marked or (build / MARKER).exists():  # not swapped in: the old folder is untouched
            _remove(build)
        failure = write_error(e, target)
        if failure is e:
            raise
        raise failure from None
    if old is not None:
        try:  # the new folder is in place: what is left is tidying, redone by recover() if it fails
            _step("unmark", target)
            (target / MARKER).unlink(missing_ok=True)
            _fsync_dir(target.parent)
            _merge_back(old, target, skip(old), carried)
            _step("remove", old)
            shutil.rmtree(old)
        except OSError:
            pass


def _swap_in(build: Path, target: Path, skip) -> tuple[Path | None, dict[str, int]]:
    """Steps 2 and 3: carry the user's entries of ``target`` into ``build`` and swap; the old folder's
    new name (None: there was none) and the inodes carried (:func:`_carry`)."""
    if not target.exists():
        _step("unmark", build)
        (build / MARKER).unlink()
        _step("rename", target)
        os.rename(build, target)
        return None, {}
    carried = _carry(target, build, skip(target))
    with suppress(OSError):
        shutil.copystat(target, build, follow_symlinks=False)
    _step("exchange", target)
    if _exchange(build, target):
        old = build
    else:  # two renames: the old one aside (a .swap name without the marker), the new one in
        old = _swap_name(target)
        _step("rename", old)
        os.rename(target, old)
        try:
            _step("rename", target)
            os.rename(build, target)
        except BaseException:
            os.rename(old, target)  # the old one back
            raise
    return old, carried


def _fsync_dir(d: Path) -> None:
    with suppress(OSError, AttributeError):
        fd = os.open(d, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
