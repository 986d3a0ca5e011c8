"""``trackcmp train`` as a function (:func:`train_run`), its data and its ending.

Training data: one or several sequences or recordings (files, or folders of them; recordings are
converted by ``trackcmp grids`` into the cache first), mixed by weight, and/or a stream of freshly
generated varied worlds (:mod:`trackcmp.simulate.worlds`, :mod:`deeptracking.data`), as
:func:`deeptracking.train.train` takes them; then the curves and lines that say how a run went.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from .sources import Echo, say, training_sequences


def training_data(sources, weights, cfg, *, cache: Path, grids_options=(), world_stream: dict | None = None,
                  progress: bool = True, echo: Echo = say) -> list:
    """(sequence, weight) for every sequence of each training source (:func:`training_sequences`,
    recordings converted into ``cache / "grids"``), and the world stream (``world_stream``: the fields
    of a :class:`deeptracking.data.WorldStreamConfig`, checked against ``cfg.seq_len``) where given."""
    data: list = []
    for k, src in enumerate(sources):
        w = weights[k] if weights else 1.0
        data += [(p, w) for p in training_sequences(src, cache / "grids", list(grids_options), progress=progress, echo=echo)]
    if world_stream is not None:
        from deeptracking.data import WorldStreamConfig

        data.append(WorldStreamConfig(**world_stream).validate(cfg.seq_len))
    return data


def train_run(sources, out: Path, cfg, *, weights=None, world_stream: dict | None = None, world_ranges: str | None = None,
              val_world_ranges: str | None = None, egomotion: str | None = None, extent: float | None = None,
              cache: Path | None = None, resume: bool = False, init: Path | None = None, progress: bool = True,
              echo: Echo = say):
    """``trackcmp train``: train ``cfg`` (a :class:`~deeptracking.config.TrainConfig`) into the run
    directory ``out`` on ``sources`` (sequences, recordings, folders of them; by ``weights``) and/or the
    stream of varied worlds ``world_stream`` (:func:`training_data`; its worlds drawn from the
    ``world_ranges`` spec, its validation worlds from ``val_world_ranges``); a TrainResult.  Recordings
    are converted with ``egomotion`` and ``extent``.  ValueError for a bad choice, before any conversion."""
    from deeptracking.train import train as run_training

    from ..simulate.world_spec import world_ranges_from_spec
    from .sources import cache_dir

    sources = list(sources or [])
    if not sources and world_stream is None:
        raise ValueError("give training SEQUENCEs or recordings, or --worlds")
    if (world_ranges or val_world_ranges) and world_stream is None:
        raise ValueError("--world-ranges and --val-world-ranges shape the --worlds stream; give --worlds too")
    ranges = world_ranges_from_spec(world_ranges) if world_ranges else None  # before any conversion: a bad spec fails now
    val_ranges = world_ranges_from_spec(val_world_ranges) if val_world_ranges else None
    if weights and len(weights) != len(sources):
        raise ValueError(f"--weight was given {len(weights)} times for {len(sources)} SEQUENCEs; give one per SEQUENCE or none")
    grids_opts = (["--egomotion", egomotion] if egomotion else []) + (["--extent", str(extent)] if extent else [])
    stream = None if world_stream is None else {**world_stream, "ranges": ranges, "val_ranges": val_ranges}
    data = training_data(sources, weights, cfg, cache=Path(cache) if cache else cache_dir(), grids_options=grids_opts,
                         world_stream=stream, progress=progress, echo=echo)
    return run_training(data, out, with_precision(cfg, echo), resume=resume, init=init)


def with_precision(cfg, echo: Echo = say):
    """``cfg`` with its ``--bf16 auto|on|off`` choice resolved for its device (a bool, as the run will
    record it), said at the start (by rank 0 under torchrun); a resolved cfg as it is."""
    if not isinstance(cfg.bf16, str):
        return cfg
    from deeptracking.accel import precision_line, resolve_precision
    from deeptracking.train import resolve_device

    device = resolve_device(cfg.device, int(os.environ.get("LOCAL_RANK", "0")))
    cfg = replace(cfg, bf16=resolve_precision(cfg.bf16, device))
    if int(os.environ.get("RANK", "0")) == 0:
        echo(precision_line(cfg.bf16, device, "training"))
    return cfg


def finish_run(result, out: Path, arch: str, stm: bool) -> list[str]:
    """Plot a run's learning curves (``curves.png`` beside ``metrics.csv``) and say how it went: its
    steps and checkpoint, its last validation, why it stopped and its convergence verdict."""
    from deeptracking.curves import plot_curves

    if (out / "metrics.csv").is_file():
        try:
            plot_curves(out / "metrics.csv", out / "curves.png")
        except ValueError:
            pass
    last = next((h for h in reversed(result.history) if "val_f1" in h), None)
    msg = f"trained {arch}{' + STM' if stm else ''} for {result.step} steps; checkpoint {result.checkpoint}"
    if last:
        msg += f"; validation F1 {last['val_f1']:.3f} (last blanked frame {last['val_f1_last']:.3f})"
        if "val_f1_dynamic" in last:
            msg += f", on the dynamic cells {last['val_f1_dynamic']:.3f}"
    why = {"time budget": "stopped by --time-budget (continue with --resume)", "steps": "all steps done",
           "signal": "stopped cleanly on a signal (continue with --resume)"}.get(result.stopped, result.stopped)
    return [msg, f"{why}; {result.frames_seen:,} training frames seen; {result.convergence.get('reason', '')}"]
