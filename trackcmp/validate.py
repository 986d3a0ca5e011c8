"""Bounds and checks on inputs, each failing with one line that names the limit.

Everything here runs before the work it protects: a grid's size before any array is allocated, a
detection file's frame numbers before the tracker loops over them, a sequence's arrays against its
``meta.json`` when it is opened.  Failures raise :class:`trackcmp.errors.UserError` subclasses.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .errors import BadField, LimitExceeded, SequenceFormatError, UserError

#: Cells in one grid frame (16.8 M = 4096 x 4096; the paper's grids are 101 x 101).
DEFAULT_MAX_GRID_CELLS = 4096 * 4096
#: Bytes one frame may need while it is made and written: the stored channels plus the ray
#: tracer's per-cell float64 work arrays (about 2 of them).
DEFAULT_MAX_FRAME_BYTES = 1 << 30
WORK_BYTES_PER_CELL = 16
#: Frame numbers in detection / label files, where no recording gives the count (1 M frames =
#: 28 hours at 10 Hz).
DEFAULT_MAX_FRAME_NUMBER = 1_000_000


def _env_int(name: str, default: int) -> int:
    try:
        return int(os.environ.get(name, default))
    except ValueError:
        return default


def max_grid_cells() -> int:
    return _env_int("TRACKCMP_MAX_GRID_CELLS", DEFAULT_MAX_GRID_CELLS)


def max_frame_bytes() -> int:
    return _env_int("TRACKCMP_MAX_FRAME_BYTES", DEFAULT_MAX_FRAME_BYTES)


def check_grid_budget(geometry, channels: int = 2) -> None:
    """Refuse a grid whose cells or memory per frame exceed the limits, before anything is allocated."""
    cells = int(geometry.rows) * int(geometry.cols)
    limit = max_grid_cells()
    if cells > limit:
        raise LimitExceeded(
            f"a grid of {geometry.rows} x {geometry.cols} = {cells:,} cells per frame exceeds the limit of {limit:,} cells "
            f"(use a larger --resolution or a smaller --extent; TRACKCMP_MAX_GRID_CELLS raises the limit)"
        )
    need = cells * (channels + WORK_BYTES_PER_CELL)
    mem = max_frame_bytes()
    if need > mem:
        raise LimitExceeded(
            f"a grid of {geometry.rows} x {geometry.cols} cells needs about {need / 2**20:,.0f} MiB per frame, over the "
            f"limit of {mem / 2**20:,.0f} MiB (TRACKCMP_MAX_FRAME_BYTES raises the limit)"
        )


def check_positive(value, name: str, *, allow_none: bool = False, allow_zero: bool = False) -> None:
    """A finite positive number (or non-negative with ``allow_zero``); ``name``: the config field
    (:class:`~trackcmp.errors.BadField`: the command line names its option)."""
    if value is None:
        if allow_none:
            return
        raise BadField(name, "must be given")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise BadField(name, f"must be a number; got {value!r}") from None
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise BadField(name, f"must be a finite {'non-negative' if allow_zero else 'positive'} number; got {value}")


def duration(text, field: str) -> float:
    """Seconds of a duration typed by the user (``"90m"``, ``"1h30m"``, ``"3600"``:
    :func:`deeptracking.runcontrol.parse_duration`), or :class:`~trackcmp.errors.BadField` naming ``field``."""
    from deeptracking.runcontrol import parse_duration

    try:
        return parse_duration(text)
    except ValueError as e:
        raise BadField(field, f": {e}") from None


def check_finite(array, what: str) -> None:
    """Refuse NaN or infinite values (poses, egomotion, times), naming the first bad row."""
    a = np.asarray(array, dtype=np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        row = int(np.argwhere(bad)[0][0]) if a.ndim else 0
        raise UserError(f"{what} holds NaN or infinite values (first at row {row}); refusing to use it")


def check_frame_numbers(frames, limit: int, what: str, against: str) -> None:
    """Frame numbers in a detection or label file must lie in 0 .. limit-1 (the recording's frames)."""
    f = np.asarray(frames)
    if f.size == 0:
        return
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= limit:
        bad = lo if lo < 0 else hi
        raise LimitExceeded(f"{what}: frame {bad:,} lies outside frames 0..{limit - 1:,} ({against})")


def check_grid_values(grids, where: str, chunk: int = 256) -> None:
    """Grid values must be 0 or 1 (visibility, occupancy); reads ``grids`` in chunks of frames."""
    n = len(grids)
    for s in range(0, n, chunk):
        g = np.asarray(grids[s:s + chunk])
        if g.size and int(g.max()) > 1:
            k = s + int(np.argwhere(g.reshape(len(g), -1).max(axis=1) > 1)[0][0])
            raise UserError(f"{where}: frame {k} holds grid value {int(np.asarray(grids[k]).max())}; grid values must be 0 or 1")


def check_sequence_arrays(seq) -> None:
    """A sequence's arrays against its meta.json: grid shape, truth shape, finite poses and times."""
    rows, cols = seq.geometry.shape
    g = seq.grids
    if tuple(g.shape[1:]) != (2, rows, cols):
        raise SequenceFormatError(f"{seq.path}: grids.npy holds grids of shape {tuple(g.shape[1:])}, "
                                  f"but meta.json's geometry says (2, {rows}, {cols})")
    if seq.truth is not None and tuple(seq.truth.shape[1:]) != (rows, cols):
        raise SequenceFormatError(f"{seq.path}: truth.npy holds frames of shape {tuple(seq.truth.shape[1:])}, "
                                  f"but meta.json's geometry says ({rows}, {cols})")
    for name, width in (("poses", 3), ("egomotion", 3)):
        a = seq._arrays[name]
        if a.shape[1:] != (width,):
            raise SequenceFormatError(f"{seq.path}: {name}.npy has rows of shape {a.shape[1:]}; expected ({width},)")
        try:
            check_finite(a, f"{seq.path}: {name}.npy")
        except UserError as e:
            raise SequenceFormatError(str(e)) from None
    try:
        check_finite(seq.times, f"{seq.path}: times.npy")
    except UserError as e:
        raise SequenceFormatError(str(e)) from None


def kitti_recording_frames(calib) -> tuple[int, str] | None:
    """The frame count of the KITTI tracking recording a calibration file belongs to, where its data
    lie beside it (``ROOT/calib/NNNN.txt`` with ``ROOT/velodyne/NNNN/``, ``image_02/NNNN/`` or
    ``oxts/NNNN.txt``); None where none is found."""
    from pathlib import Path

    calib = Path(calib)
    root, seq = calib.parent.parent, calib.stem
    for sub in ("velodyne", "image_02"):
        d = root / sub / seq
        if d.is_dir():
            n = sum(1 for p in d.iterdir() if p.is_file())
            if n:
                return n, f"the {n} frames of {d}"
    oxts = root / "oxts" / f"{seq}.txt"
    if oxts.is_file():
        n = sum(1 for line in open(oxts, errors="replace") if line.strip())
        if n:
            return n, f"the {n} lines of {oxts}"
    return None


def check_box_frames(frames, calib, what) -> None:
    """Frame numbers of a KITTI detection or label file against the recording beside the calibration,
    or against :data:`DEFAULT_MAX_FRAME_NUMBER` where no recording is found."""
    found = kitti_recording_frames(calib)
    if found is None:
        limit = _env_int("TRACKCMP_MAX_FRAME_NUMBER", DEFAULT_MAX_FRAME_NUMBER)
        check_frame_numbers(frames, limit, str(what), f"the limit without a recording beside {calib}; TRACKCMP_MAX_FRAME_NUMBER raises it")
    else:
        check_frame_numbers(frames, found[0], str(what), found[1])
