"""Where a workflow's sequences come from: a sequence as is, a recording converted by ``trackcmp grids``
into the cache, or a scenario simulated by ``trackcmp simulate`` into the cache.

Each cache entry is built once, under a lock, and reused (:mod:`trackcmp.cache`); the conversion
and the simulation run in a process of their own, so that their progress bars and errors show as
they would on the command line.  Training sources (``train``, ``compare --train``) may also be a
folder of recordings, each converted.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path
from typing import Callable

from ..cache import entry_lock, prepare_entry, recording_key
from ..errors import AlreadyReported

Echo = Callable[[str], None]

SCENARIOS = {
    # scenario: (default frames, frame rate Hz) -- 180 s at 8 Hz; 120 s at 10 Hz
    "intersection": 1440,
    "driving": 1200,
}
DEFAULT_SEED = 7
RECORDING_SUFFIXES = (".bag", ".db3", ".mcap", ".log", ".gz", ".clf")


def say(message: str) -> None:
    """The workflows' default voice: a line on stdout, at once (a progress note, not a result)."""
    print(message, flush=True)


def cache_dir() -> Path:
    """Where simulated sequences are kept between runs: $TRACKCMP_CACHE or ~/.cache/trackcmp."""
    env = os.environ.get("TRACKCMP_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "trackcmp"


def has_command(name: str) -> bool:
    """Whether this installation's command line has ``trackcmp NAME`` (one module per command in
    :mod:`trackcmp.commands`), which the workflows run in a process of their own."""
    return importlib.util.find_spec(f"trackcmp.commands.{name}") is not None


def _die_with_parent(parent: int) -> None:
    """In a child, before it runs: be killed when the parent dies (Linux ``PR_SET_PDEATHSIG``).

    A compare killed with kill -9 releases its cache lock; a simulate or grids child left running
    would go on building that entry outside the lock, beside the next compare that takes it."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return  # no prctl: the child outlives a killed parent, as before
    if os.getppid() != parent:  # the parent (pid ``parent``) died before the call took effect
        os._exit(1)


def _run_trackcmp(cmd: list[str], out: Path, doing: str, failure: str, advice: str | None = None, echo: Echo = say) -> Path:
    """Run a trackcmp sub-command in its own process (its progress bars and errors show as they
    would on the command line); the sequence it writes at ``out`` must exist afterwards."""
    echo(f"{doing}: trackcmp " + " ".join(cmd[3:]))
    me = os.getpid()
    done = subprocess.run(cmd, preexec_fn=(lambda: _die_with_parent(me)) if sys.platform.startswith("linux") else None)
    if done.returncode == 2:  # bad input: the child said why in its own one line
        raise AlreadyReported(f"{failure} (exit status 2; its error above)")
    if done.returncode != 0 or not (out / "meta.json").is_file():
        raise RuntimeError(f"{failure} (exit status {done.returncode}); " + (advice or f"command: {' '.join(cmd)}"))
    return out


def _outdated(path: Path) -> bool:
    """A cached sequence of an older format (without the visible-surface truth) is simulated again."""
    if not (path / "meta.json").is_file():
        return False
    from ..sequence import Sequence, SequenceFormatError

    try:
        return Sequence(path).outdated
    except (SequenceFormatError, OSError, ValueError):
        return False  # an unreadable entry is the cache's to rebuild (prepare_entry says why)


def simulate_cached(scenario: str, frames: int, seed: int, cache: Path, *, refresh: bool = False, progress: bool = True,
                    echo: Echo = say) -> Path:
    """Run ``trackcmp simulate SCENARIO`` once per (scenario, frames, seed) and reuse its output."""
    path = cache / f"{scenario}-f{frames}-s{seed}.tcseq"
    with entry_lock(path, echo):  # a second compare waits here, then uses the first one's entry
        outdated = _outdated(path)
        if outdated:
            echo(f"cached simulation {path} is of an older format: simulating it again")
        if prepare_entry(path, refresh or outdated, "simulation", echo):
            return path
        if not has_command("simulate"):
            raise RuntimeError(
                "the simulator (`trackcmp simulate`) is not available in this installation; "
                "give a sequence instead: trackcmp compare PATH.tcseq"
            )
        cmd = [sys.executable, "-m", "trackcmp.cli", "simulate", scenario, "--frames", str(frames), "--seed", str(seed), "--out", str(path)]
        if path.exists():
            cmd.append("--overwrite")
        if not progress:
            cmd.append("--no-progress")
        return _run_trackcmp(cmd, path, "simulating", "the simulation failed", echo=echo)


def is_sequence_dir(source: Path) -> bool:
    return source.is_dir() and (source / "meta.json").is_file()


def source_name(source: Path, grids_options: list[str] | None = None) -> str:
    """The run's name: a sequence's own, or a recording's folder name with the gridding options."""
    if is_sequence_dir(source):
        return source.name.removesuffix(".tcseq")
    opts = list(grids_options or [])
    tag = "".join(c if c.isalnum() or c in "-_." else "_" for c in "-".join(o.lstrip("-") for o in opts))
    return f"{source.resolve().name}{'-' + tag if tag else ''}"


def name_options(opts: list[str]) -> list[str]:
    """The gridding options that name a report: all but compare's own default ``--on-failure mark``."""
    out, i = [], 0
    while i < len(opts):
        if opts[i] == "--on-failure" and i + 1 < len(opts) and opts[i + 1] == "mark":
            i += 2
            continue
        out.append(opts[i])
        i += 1
    return out


def grids_args(*, egomotion: str | None, odom_topic: str | None, on_failure: str | None, deskew: bool = False,
               min_z: float | None = None, max_elevation: float | None = None, voxel_size: float | None = None) -> list[str]:
    """The same choices as ``trackcmp grids`` command-line arguments (for ``compare``'s conversion)."""
    out: list[str] = []
    for flag, value in (("--egomotion", egomotion), ("--odom-topic", odom_topic), ("--on-failure", on_failure),
                        ("--min-z", min_z), ("--max-elevation", max_elevation), ("--voxel-size", voxel_size)):
        if value is not None:
            out += [flag, str(value)]
    if deskew:
        out.append("--deskew")
    return out


def sequence_from_source(source: Path, cache: Path, grids_options: list[str] | None = None, *, progress: bool = True,
                         refresh: bool = False, echo: Echo = say) -> Path:
    """A sequence path as is, or a recording converted by ``trackcmp grids`` into the cache.

    The cache entry is keyed by the recording itself (the content of its files) and the gridding
    options, and built under a lock (:mod:`trackcmp.cache`).
    """
    from ..sequence import Sequence, SequenceFormatError

    try:
        Sequence(source)
        return source
    except SequenceFormatError:
        if is_sequence_dir(source):
            raise  # a damaged sequence is not a recording to convert
    if not has_command("grids"):
        raise RuntimeError(f"{source} is not a trackcmp sequence and `trackcmp grids` is not available to convert it")
    from ..readers import recording_kind

    recording_kind(source)  # here, in one line, what no reader reads (not after a child that says so too)
    opts = list(grids_options or [])
    key = recording_key(source, opts, memo=cache / "content-hashes.json")
    out = cache / f"{source_name(source, opts)}-{key}.tcseq"
    i = opts.index("--egomotion") if "--egomotion" in opts else -1
    auto = i < 0 or opts[i + 1] == "auto"
    with entry_lock(out, echo):
        if not prepare_entry(out, refresh, "grids", echo):
            # with auto egomotion, grids decides "standing still" before gridding (one conversion, on the
            # static grid) and leaves the note to this function
            cmd = [sys.executable, "-m", "trackcmp.cli", "grids", str(source), "--out", str(out), *opts, *(["--static-if-still"] if auto else [])]
            if out.exists():
                cmd.append("--overwrite")
            if not progress:
                cmd.append("--no-progress")
            _run_trackcmp(cmd, out, "converting", f"`trackcmp grids` failed on {source}", "convert it yourself and pass the sequence",
                          echo=echo)
    if not auto:
        return out
    # Egomotion "auto" on a sensor that stood still (a static laser with no odometry: registration
    # only jitters) would give the moving grid, on which the static models cannot run, and the moving
    # protocol.  grids --static-if-still gridded such a recording as static already; an entry cached
    # before it did is converted again as static.  Either way the user is told, once.
    found = _standing_still_found(out)
    if found:
        echo(f"note: {source.name}: the sensor did not move ({found}): converted as a static sensor, "
             "as --egomotion none does (the static grid and models); give --egomotion kiss-icp to keep the estimate")
        return out
    still = still_sensor(out)
    if still is None:
        return out
    echo(f"note: {source.name}: the sensor did not move ({still}): converting it as a static sensor, "
         "as --egomotion none does (the static grid and models); give --egomotion kiss-icp to keep the estimate")
    static_opts = opts[:i] + opts[i + 2:] if i >= 0 else list(opts)
    return sequence_from_source(source, cache, static_opts + ["--egomotion", "none"], progress=progress, refresh=refresh, echo=echo)


def _standing_still_found(path) -> str | None:
    """What ``grids --static-if-still`` found of a sensor that stood still, from the sequence's provenance."""
    from ..sequence import Sequence

    prov = Sequence(path).provenance or {}
    found = prov.get("standing_still") if isinstance(prov, dict) else None
    return found.get("found") if isinstance(found, dict) else None


def still_sensor(path) -> str | None:
    """Where the sensor of the sequence at ``path`` stood still: the evidence, said for a note (``compare``
    converts such a recording as static; ``grids`` suggests it); None where it moved.

    A registration on 2D scans records its still-sensor check (:mod:`trackcmp.odometry.still`: each
    scan aligned directly against the first one's static structure) in the provenance; that decides,
    so that the drift of the integrated registration (walkers pull it) does not.  Otherwise the
    registered poses do (:attr:`Sequence.sensor_moves`)."""
    import numpy as np

    from .. import se2
    from ..sequence import Sequence

    seq = Sequence(path)
    check = seq.provenance.get("still_check") if isinstance(seq.provenance, dict) else None
    if check:
        if not check.get("still"):
            return None
        metres, radians = se2.excursion(seq.poses)
        return (f"standing still: largest offset {check['largest_offset_m']:.3f} m and {check['largest_turn_deg']:.2f} deg from the "
                f"first scan over {check['checks']} direct alignments, under half a cell; the integrated registration wandered "
                f"{metres:.3f} m / {np.degrees(radians):.2f} deg")
    if seq.sensor_moves:
        return None
    metres, radians = se2.excursion(seq.poses)
    return f"registered poses within {metres:.3f} m and {np.degrees(radians):.2f} deg of the first, under half a cell"


# ------------------------------------------------------------------------------------------------
# Training sources: a sequence, a recording, or a folder of them


def _is_sequence(p: Path) -> bool:
    return (p / "meta.json").is_file()


def recording_files(folder: Path) -> list[Path]:
    """The sequences or recording files in a folder, in name order (empty when the folder is itself one
    recording, such as a KITTI or PCD folder)."""
    seqs = sorted(q for q in folder.iterdir() if _is_sequence(q))
    if seqs:
        return seqs
    return sorted(q for q in folder.iterdir() if q.is_file() and q.name.lower().endswith(RECORDING_SUFFIXES))


def training_sequences(src: Path, cache: Path, grids_options: list[str] | None = None, *, progress: bool = True,
                       echo: Echo = say) -> list[Path]:
    """Sequences for a training source: a sequence as is; a folder of sequences or recordings, each; a
    recording (file or KITTI/PCD folder) converted by ``trackcmp grids`` into ``cache``."""
    src = Path(src)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such sequence, recording or folder")
    if _is_sequence(src):
        return [src]
    if src.is_dir():
        files = recording_files(src)
        if files:
            return [f if _is_sequence(f) else sequence_from_source(f, cache, grids_options, progress=progress, echo=echo)
                    for f in files]
    return [sequence_from_source(src, cache, grids_options, progress=progress, echo=echo)]


def display_names(src: Path, sequences: list[Path]) -> dict[Path, str]:
    """A short name for each of :func:`training_sequences`' results: the recording's own stem
    (``positive_6`` for ``positive_6.bag``), not the cache entry's keyed name."""
    src = Path(src)
    files = recording_files(src) if src.is_dir() and not _is_sequence(src) else [src]
    if len(files) != len(sequences):
        return {p: p.name.removesuffix(".tcseq") for p in sequences}
    return {p: (f.name.removesuffix(".tcseq") if _is_sequence(f) else f.stem) for p, f in zip(sequences, files)}
