"""Run control of training: time budgets, the convergence rule, and fine-tuning from a checkpoint.

* :func:`parse_duration`: ``"90m"``, ``"2h"``, ``"1h30m"``, ``"45s"``, ``"3600"`` (seconds) -> seconds.
* :func:`convergence`: a run is *converged* when its validation F1 at the last blanked frame
  (``val_f1_last``) gained less than :data:`CONVERGED_GAIN` over the last :data:`LAST_SHARE` of its
  steps: the best value in that last stretch minus the best value before it (at least
  :data:`MIN_VALIDATIONS` validations, and a run still at F1 ~0 has not converged).
* :func:`load_init`: load the weights of a checkpoint into a fresh model of the same architecture
  and grid (fine-tuning); anything else is a clear error.
* :func:`run_lock`: one training run at a time in a run directory (``train.lock``);
  :func:`run_holder`: who trains there now; :func:`run_summary`: ``trackcmp info RUN_DIR``.

Which validation is the best (``best.pt``) is :mod:`deeptracking.history`'s.  The checkpoint module
(and with it torch) is imported only inside the functions that read a checkpoint, so that asking
:func:`is_run_dir` needs no torch.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: no lock, as before
    fcntl = None

CONVERGED_GAIN = 0.005
LAST_SHARE = 0.2
MIN_VALIDATIONS = 5  # fewer points than this say nothing about a plateau
NOTHING_LEARNED_F1 = 0.01  # a run flat at (almost) zero F1 has not started, it has not converged

LOCK_NAME = "train.lock"

_UNITS = {"d": 86400.0, "h": 3600.0, "m": 60.0, "s": 1.0}


def parse_duration(text) -> float:
    """Seconds in a duration such as ``"90m"``, ``"1h30m"``, ``"2.5h"``, ``"45s"`` or ``"3600"``."""
    if isinstance(text, (int, float)):
        value = float(text)
    else:
        s = str(text).strip().lower().replace(" ", "")
        if re.fullmatch(r"\d+(\.\d+)?", s):
            value = float(s)
        else:
            parts = re.findall(r"(\d+(?:\.\d+)?)([dhms])", s)
            if not parts or "".join(a + b for a, b in parts) != s:
                raise ValueError(f"cannot read the duration {text!r}: use e.g. 90m, 1h30m, 2.5h, 45s or a number of seconds")
            value = sum(float(a) * _UNITS[b] for a, b in parts)
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"a duration must be a positive time; got {text!r}")
    return value


def convergence(history: list[dict], key: str = "val_f1_last") -> dict:
    """The convergence verdict of a run from its metrics history (see the module docstring).

    Returns ``converged`` (bool), ``gain`` (best ``key`` in the last 20 % of steps minus the best before,
    None when undecidable), ``steps``, ``since_step`` (where the last stretch starts), ``validations`` and
    ``reason`` (one line).
    """
    points = [(int(h["step"]), float(h[key])) for h in history if key in h and h[key] == h[key]]
    if not points:
        return {"converged": False, "gain": None, "steps": 0, "since_step": None, "validations": 0,
                "reason": "no validation yet"}
    last_step = points[-1][0]
    since = last_step * (1.0 - LAST_SHARE)
    before = [v for s, v in points if s <= since]
    after = [v for s, v in points if s > since]
    out = {"steps": last_step, "since_step": int(math.floor(since)), "validations": len(points), "rule":
           f"best {key} over the last {LAST_SHARE:.0%} of steps gained < {CONVERGED_GAIN} on the best before"}
    if len(points) < MIN_VALIDATIONS or not before or not after:
        return {**out, "converged": False, "gain": None,
                "reason": f"too few validations ({len(points)}; at least {MIN_VALIDATIONS}, some in the last {LAST_SHARE:.0%})"}
    if max(v for _, v in points) <= NOTHING_LEARNED_F1:  # flat at zero: it has not begun to predict anything
        return {**out, "converged": False, "gain": None,
                "reason": f"not converged: {key} is still {max(v for _, v in points):.3f} (nothing predicted yet)"}
    gain = max(after) - max(before)
    ok = gain < CONVERGED_GAIN
    return {**out, "converged": bool(ok), "gain": float(gain),
            "reason": (f"converged: {key} gained {gain:+.4f} since step {out['since_step']}" if ok
                       else f"not converged: {key} still gained {gain:+.4f} since step {out['since_step']}")}


def load_init(model, path, arch: str, geometry) -> dict:
    """Load checkpoint ``path``'s weights into ``model`` (architecture ``arch`` on ``geometry``).

    Raises ValueError naming both sides when the architecture or the grid differ, except where ``arch``
    grows from the checkpoint's architecture (:func:`deeptracking.models.grown_from`: a feedback model
    from its feedback-free counterpart), whose weights then start it (``grown_into`` in the dict).  Returns a short
    provenance dict (path, architecture, step, its data, and ``frames_seen``: the training frames behind
    these weights, those of the fine-tunes they grew from included).
    """
    from trackcmp.geometry import GridGeometry

    from .checkpoint import CheckpointError, frames_seen, load_checkpoint, weights_mismatch
    from .models import get_spec, grow_state_dict, grown_from

    ck = load_checkpoint(path)
    grown = False
    if ck["architecture"] != arch:
        smaller = grown_from(get_spec(arch))
        if smaller is None or smaller.name != ck["architecture"]:
            raise ValueError(f"cannot fine-tune from {ck['path']}: it is a {ck['architecture']} model and this run trains {arch}; "
                             f"pass --arch {ck['architecture']} or another --init")
        grown = True  # a feedback model starts from its feedback-free counterpart's function
    g = GridGeometry.from_dict(ck["geometry"])
    if g != geometry:
        raise ValueError(f"cannot fine-tune from {ck['path']}: its grid is {g.rows} x {g.cols} at {g.resolution_m} m "
                         f"(sensor cell {g.sensor_row}, {g.sensor_col}), the training data's is {geometry.rows} x "
                         f"{geometry.cols} at {geometry.resolution_m} m (sensor cell {geometry.sensor_row}, {geometry.sensor_col}); "
                         f"to make a recording's grid fit this model, convert it with {g.fit_hint()}")
    try:
        model.load_state_dict(grow_state_dict(ck["model"], arch) if grown else ck["model"])
    except (RuntimeError, KeyError, ValueError) as e:
        raise CheckpointError(f"{ck['path']}: its weights do not fit {arch}: {weights_mismatch(e)}") from None
    data = ck.get("data") or {}
    # frames behind the weights: the checkpoint's own run and, where it was itself fine-tuned, its start's
    # (recorded the same way, so a chain of fine-tunes adds up); a start without a record counts none
    frames, before = frames_seen(ck), (ck.get("init") or {}).get("frames_seen") if isinstance(ck.get("init"), dict) else None
    return {"path": str(ck["path"]), "architecture": ck["architecture"], **({"grown_into": arch} if grown else {}), "step": ck.get("step"),
            "frames_seen": None if frames is None else frames + int(before or 0),
            "trained_on": data.get("sequence") or [s.get("kind") for s in data.get("sources", [])]}


class RunInUse(OSError):
    """Another training run holds the run directory."""


@contextlib.contextmanager
def run_lock(out_dir, enabled: bool = True):
    """Hold ``out_dir/train.lock`` for the duration of a training run.

    Two runs in one directory (a second terminal, a second training lane, two ``compare --train`` of
    the same recording) would interleave their checkpoints and ``metrics.csv``, and the resumed run
    would replay neither.  The second is refused with :class:`RunInUse`, naming the holder's pid.  The
    lock is an advisory ``flock``: the operating system releases it when the holder exits, killed
    or not, so a crash leaves no stale lock.  The small file stays beside the run's files; a run
    that fails before writing anything removes the directory it created.  ``enabled=False`` (the
    other ranks of a DDP run, which write nothing) does nothing.
    """
    if not enabled or fcntl is None:
        yield
        return
    out_dir = Path(out_dir)
    created = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(out_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _pid_in(fd)
            raise RunInUse(f"{out_dir} is in use by another training run (pid {holder}); wait for it to end, stop it "
                           f"(it continues with --resume), or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            if created and os.listdir(out_dir) == [LOCK_NAME]:  # nothing written (an early error): leave no trace
                os.unlink(out_dir / LOCK_NAME)
                out_dir.rmdir()
        os.close(fd)


def _pid_in(fd: int) -> str:
    """The pid a lock holder wrote into ``train.lock`` (open as ``fd``)."""
    return os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"


def run_holder(out_dir) -> str | None:
    """The pid (as written in ``train.lock``) of the run training in ``out_dir`` now, else None.

    It tests the lock by taking it shared for a moment; a run starting in that very moment would be
    refused, as by any other holder, and can simply be started again.
    """
    path = Path(out_dir) / LOCK_NAME
    if fcntl is None or not path.is_file():
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _pid_in(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def is_run_dir(path) -> bool:
    """A training run's directory (``last.pt`` or ``train.lock``), not a sequence (``meta.json``)."""
    p = Path(path)
    return p.is_dir() and not (p / "meta.json").exists() and ((p / "last.pt").is_file() or (p / LOCK_NAME).is_file())


#: How to continue a run of ``trackcmp train`` (run_summary's default).
CONTINUE_TRAIN = "continue it with the same trackcmp train command and --resume"


def run_summary(out_dir, continue_hint: str = CONTINUE_TRAIN) -> str:
    """A few lines on a run directory for ``trackcmp info RUN_DIR``: whether it is training now (and, if
    not, ``continue_hint``: how to continue it), its last checkpoint (step, validation, convergence) and
    which step ``best.pt`` holds."""
    from .checkpoint import checkpoint_summary, load_checkpoint

    out_dir = Path(out_dir)
    holder = run_holder(out_dir)
    last, best = out_dir / "last.pt", out_dir / "best.pt"
    state = f"training now (pid {holder})" if holder else f"not training now ({continue_hint})"
    lines = [f"{out_dir}: a training run, {state}"]
    if not last.is_file():
        return "\n".join(lines + ["no checkpoint yet (the first is saved after --checkpoint-every steps)"])
    lines.append(checkpoint_summary(last))
    if best.is_file():
        meta = load_checkpoint(best)
        vals = [h for h in meta.get("history") or [] if "val_f1" in h]
        f1 = f" (validation F1 {vals[-1]['val_f1']:.3f}, at the last blanked frame {vals[-1].get('val_f1_last', float('nan')):.3f})" if vals else ""
        lines.append(f"best.pt: the model of step {meta.get('step')}{f1}")
    return "\n".join(lines)
