"""``trackcmp compare``: the main job.  Simulate (or take) a sequence, run every tracker, write a report.

With no arguments: simulate the default ``intersection`` scenario (seeded, a few minutes of
frames, cached), build every tracker that is available (shipped learned checkpoints, the Kalman
baseline, the reference baselines), evaluate them on the same windows and write
``reports/<scenario>/`` (results.json, report.md, report.html).  With a sequence (``trackcmp grids``
output) or a recording path, the same on the user's data.  Families that are missing are said so,
on the terminal and in the report; nothing is faked.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import typer

from ..odometry.egomotion import HELP as _EGOMOTION_HELP
from .odometry import DESKEW as _DESKEW, MAX_ELEVATION as _MAX_ELEVATION, MIN_Z as _MIN_Z, VOXEL_SIZE as _VOXEL_SIZE, grids_args

SCENARIOS = {
    # scenario: (default frames, frame rate Hz) -- 180 s at 8 Hz; 120 s at 10 Hz
    "intersection": 1440,
    "driving": 1200,
}
DEFAULT_SEED = 7


def cache_dir() -> Path:
    """Where simulated sequences are kept between runs: $TRACKCMP_CACHE or ~/.cache/trackcmp."""
    env = os.environ.get("TRACKCMP_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "trackcmp"


def _registered_commands() -> set[str]:
    from ..cli import app

    names = set()
    for c in app.registered_commands:
        names.add(c.name or (c.callback.__name__.replace("_", "-") if c.callback else ""))
    for g in app.registered_groups:
        names.add(g.name or "")
    return names


def _run_trackcmp(cmd: list[str], out: Path, doing: str, failure: str, advice: str | None = None) -> Path:
    """Run a trackcmp sub-command in its own process (its progress bars and errors show as they
    would on the command line); the sequence it writes at ``out`` must exist afterwards."""
    typer.echo(f"{doing}: trackcmp " + " ".join(cmd[3:]))
    done = subprocess.run(cmd)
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


def simulate_cached(scenario: str, frames: int, seed: int, cache: Path, *, refresh: bool = False, progress: bool = True) -> Path:
    """Run ``trackcmp simulate SCENARIO`` once per (scenario, frames, seed) and reuse its output."""
    from ..cache import entry_lock, prepare_entry

    path = cache / f"{scenario}-f{frames}-s{seed}.tcseq"
    with entry_lock(path, typer.echo):  # a second compare waits here, then uses the first one's entry
        outdated = _outdated(path)
        if outdated:
            typer.echo(f"cached simulation {path} is of an older format: simulating it again")
        if prepare_entry(path, refresh or outdated, "simulation", typer.echo):
            return path
        if "simulate" not in _registered_commands():
            raise RuntimeError(
                "the simulator (`trackcmp simulate`) is not available in this installation; "
                "give a sequence instead: trackcmp compare PATH.tcseq"
            )
        cmd = [sys.executable, "-m", "trackcmp.cli", "simulate", scenario, "--frames", str(frames), "--seed", str(seed), "--out", str(path)]
        if path.exists():
            cmd.append("--overwrite")
        if not progress:
            cmd.append("--no-progress")
        return _run_trackcmp(cmd, path, "simulating", "the simulation failed")


def _is_sequence_dir(source: Path) -> bool:
    return source.is_dir() and (source / "meta.json").is_file()


def _source_name(source: Path, grids_options: list[str] | None = None) -> str:
    """The run's name: a sequence's own, or a recording's folder name with the gridding options."""
    if _is_sequence_dir(source):
        return source.name.removesuffix(".tcseq")
    opts = list(grids_options or [])
    tag = "".join(c if c.isalnum() or c in "-_." else "_" for c in "-".join(o.lstrip("-") for o in opts))
    return f"{source.resolve().name}{'-' + tag if tag else ''}"


def sequence_from_source(source: Path, cache: Path, grids_options: list[str] | None = None, *, progress: bool = True,
                         refresh: bool = False) -> Path:
    """A sequence path as is, or a recording converted by ``trackcmp grids`` into the cache.

    The cache entry is keyed by the recording itself (the content of its files) and the gridding
    options, and built under a lock (:mod:`trackcmp.cache`).
    """
    from ..cache import entry_lock, prepare_entry, recording_key
    from ..sequence import Sequence, SequenceFormatError

    try:
        Sequence(source)
        return source
    except SequenceFormatError:
        if _is_sequence_dir(source):
            raise  # a damaged sequence is not a recording to convert
    if "grids" not in _registered_commands():
        raise RuntimeError(f"{source} is not a trackcmp sequence and `trackcmp grids` is not available to convert it")
    opts = list(grids_options or [])
    key = recording_key(source, opts, memo=cache / "content-hashes.json")
    out = cache / f"{_source_name(source, opts)}-{key}.tcseq"
    with entry_lock(out, typer.echo):
        if not prepare_entry(out, refresh, "grids", typer.echo):
            cmd = [sys.executable, "-m", "trackcmp.cli", "grids", str(source), "--out", str(out), *opts]
            if out.exists():
                cmd.append("--overwrite")
            if not progress:
                cmd.append("--no-progress")
            _run_trackcmp(cmd, out, "converting", f"`trackcmp grids` failed on {source}", "convert it yourself and pass the sequence")
    i = opts.index("--egomotion") if "--egomotion" in opts else -1
    if i >= 0 and opts[i + 1] != "auto":
        return out
    # Egomotion "auto" on a sensor that stood still (a static laser with no odometry: registration
    # only jitters) would give the moving grid, on which the static models cannot run, and the moving
    # protocol.  Such a recording is converted again as static, and the user told so.
    from .grids import still_sensor

    still = still_sensor(out)
    if still is None:
        return out
    typer.echo(f"note: {source.name}: the sensor did not move ({still}): converting it as a static sensor, "
               "as --egomotion none does (the static grid and models); give --egomotion kiss-icp to keep the estimate")
    static_opts = opts[:i] + opts[i + 2:] if i >= 0 else list(opts)
    return sequence_from_source(source, cache, static_opts + ["--egomotion", "none"], progress=progress, refresh=refresh)


def _name_options(opts: list[str]) -> list[str]:
    """The gridding options that name a report: all but compare's own default ``--on-failure mark``."""
    out, i = [], 0
    while i < len(opts):
        if opts[i] == "--on-failure" and i + 1 < len(opts) and opts[i + 1] == "mark":
            i += 2
            continue
        out.append(opts[i])
        i += 1
    return out


def default_out(source, scenario, opts) -> Path:
    """compare's report folder when no --out is given: reports/<scenario or recording name>."""
    return Path("reports") / (scenario if source is None else _source_name(source, _name_options(opts)))


def _check_outputs(out_dir: Path, source, trackers, overwrite) -> None:
    """The output policy for compare's report directory: results.json and the report files."""
    from ..outputs import REPORT, check_files_output, check_results_output

    specs = [t.strip() for t in trackers.split(",")] if trackers else []
    check_results_output(out_dir / "results.json", inputs=[source, *specs], overwrite=overwrite)
    check_files_output(out_dir, REPORT, inputs=[source], overwrite=overwrite)


def register(app: typer.Typer) -> None:
    from ..cli import fail

    @app.command()
    def compare(
        source: Path = typer.Argument(None, help="A sequence (NAME.tcseq) or a recording; default: simulate --scenario."),
        scenario: str = typer.Option("intersection", help="Scenario simulated when no SOURCE is given: intersection or driving."),
        frames: int = typer.Option(None, help="Frames to simulate (default 1440 for intersection = 3 min at 8 Hz, 1200 for driving)."),
        seed: int = typer.Option(DEFAULT_SEED, help="Seed of the simulation."),
        out: Path = typer.Option(None, help="Report directory (default reports/<scenario or sequence name>, whose earlier generated report is replaced; an explicit --out needs --overwrite for that)."),
        trackers: str = typer.Option(None, help="Comma-separated tracker specs (default: every available tracker; with --train, compared besides the trained model, kalman, persistence and static)."),
        egomotion: str = typer.Option(None, help="For a recording SOURCE: egomotion for `trackcmp grids`: " + _EGOMOTION_HELP + " (default auto)."),
        odom_topic: str = typer.Option(None, help="For a recording SOURCE: the bag's nav_msgs/Odometry topic (default: found automatically)."),
        on_failure: str = typer.Option("mark", help="For a recording SOURCE: a failed registration is marked and the prior used (mark), or stops the conversion (stop)."),
        deskew: bool = _DESKEW,
        min_z: float = _MIN_Z,
        max_elevation: float = _MAX_ELEVATION,
        voxel_size: float = _VOXEL_SIZE,
        extent: float = typer.Option(None, help="For a recording SOURCE: grid side in metres for `trackcmp grids`."),
        split: str = typer.Option("all", help="all, train or test split (by time) of the sequence."),
        shown: int = typer.Option(None, help="Frames shown per window (default by sensor motion)."),
        hidden: int = typer.Option(None, help="Blanked frames per window (default by sensor motion)."),
        max_windows: int = typer.Option(None, help="Evaluate at most this many windows."),
        bootstrap: int = typer.Option(1000, help="Bootstrap resamples."),
        gif: bool = typer.Option(True, help="Render the animated window GIF."),
        embed_figures: bool = typer.Option(True, "--embed-figures/--link-figures", help="Embed the figures in report.html "
                                           "(one file to send), or link figures/ (a lean page for reports kept in git)."),
        cache: Path = typer.Option(None, help="Cache for simulated/converted sequences (default $TRACKCMP_CACHE or ~/.cache/trackcmp)."),
        progress: bool = typer.Option(True, help="Show progress bars."),
        list_trackers: bool = typer.Option(False, "--list-trackers", help="List the trackers that can be built, and why others cannot, then exit."),
        refresh: bool = typer.Option(False, "--refresh", help="Rebuild the cached simulation or converted recording."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier report (results.json, report.md, report.html, figures/) in --out."),
        train: bool = typer.Option(False, "--train", help="Train a learned tracker on part of SOURCE (by time, or by file for a folder) and compare on the rest."),
        train_budget: str = typer.Option("10m", "--train-budget", help="With --train: training time budget (e.g. 10m, 1h)."),
        train_steps: int = typer.Option(100_000, "--train-steps", help="With --train: at most this many optimiser steps."),
        init: Path = typer.Option(None, "--init", help="With --train: fine-tune from this checkpoint (same architecture and grid)."),
        arch: str = typer.Option("gru3dilconv_48", "--arch", help="With --train: the architecture trained."),
        test_fraction: float = typer.Option(0.3, "--test-fraction", help="With --train: share of the frames (or files) tested on."),
        seq_len: int = typer.Option(40, "--seq-len", help="With --train: frames per training window."),
        batch: int = typer.Option(4, "--batch", help="With --train: windows per mini-batch."),
        train_seed: int = typer.Option(0, "--train-seed", help="With --train: seed of the weights and of the window sampler."),
        train_lr: float = typer.Option(None, "--train-lr", help="With --train: learning rate (default the trainer's, 1e-3 Adam); "
                                       "e.g. half of it to continue a converged fine-tune (--init its model)."),
        train_dynamic_weight: float = typer.Option(1.0, "--train-dynamic-weight", help="With --train: loss weight of occupied "
                                                   "cells off the static structure, i.e. moving things (as train --dynamic-weight; 1: off)."),
        train_f1_weight: float = typer.Option(0.0, "--train-f1-weight", help="With --train: add this times (1 - soft F1) of the "
                                              "blanked frames to the loss (as train --f1-weight; 0: off)."),
        train_f1_cells: str = typer.Option("visible", "--train-f1-cells", help="With --train: the cells --train-f1-weight scores, "
                                           "visible or dynamic (off the static structure: what moves; static sensor only)."),
        train_f1_pool: str = typer.Option("window", "--train-f1-pool", help="With --train: how --train-f1-weight pools the "
                                          "blanked frames, window or frame (as train --f1-pool)."),
        train_val_every: int = typer.Option(50, "--train-val-every", help="With --train: validate every N steps (the convergence "
                                            "verdict needs 5 validations: a short budget wants a smaller N)."),
    ) -> None:
        """Simulate (or take) a sequence, evaluate every available tracker on it and write a report."""
        if list_trackers:
            from ..evaluation.registry import available_trackers

            entries, notes = available_trackers()
            for e in entries:
                typer.echo(f"{e.name:<24} {e.family:<10} {e.description}")
            for n in notes:
                typer.echo(f"note: {n}")
            typer.echo("also: deeptracking=CHECKPOINT.pt, or module:Class[=ARG] for any Tracker class")
            return
        opts = grids_args(egomotion=egomotion, odom_topic=odom_topic, on_failure=on_failure, deskew=deskew, min_z=min_z,
                          max_elevation=max_elevation, voxel_size=voxel_size) + (["--extent", str(extent)] if extent else [])
        if train:
            from .selftrain_cli import compare_train

            # compare's --train-* options, by the TrainConfig field each sets
            training = dict(arch=arch, steps=train_steps, seq_len=seq_len, batch=batch, seed=train_seed, lr=train_lr,
                            dynamic_weight=train_dynamic_weight, f1_weight=train_f1_weight, f1_cells=train_f1_cells,
                            f1_pool=train_f1_pool, val_every=train_val_every)
            compare_train(source=source, out=out, overwrite=overwrite, cache=cache or cache_dir(), grids_options=opts,
                          trackers=trackers, shown=shown, hidden=hidden, max_windows=max_windows, bootstrap=bootstrap,
                          gif=gif, embed_figures=embed_figures, progress=progress, train_budget=train_budget, init=init,
                          test_fraction=test_fraction, split=split, frames=frames, training=training)
            return
        import time

        from ..evaluation import EvaluationConfig
        from ..evaluation.registry import TrackerUnavailable, learned_entries
        from ..evaluation.session import evaluate_to_file
        from ..report import write_report
        from .evaluate import print_summary

        t0 = time.perf_counter()
        cache_path = cache or cache_dir()
        # Without --out the report goes to its default folder, reports/<name>/, whose earlier *generated*
        # report it replaces (the main job, re-run, regenerates it); anything else there is still refused.
        out_dir = out or default_out(source, scenario, opts)
        _check_outputs(out_dir, source, trackers, overwrite or out is None)  # before simulating or converting
        try:
            if source is None:
                if scenario not in SCENARIOS:
                    fail(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
                n = frames or SCENARIOS[scenario]
                seq_path = simulate_cached(scenario, n, seed, cache_path / "sim", progress=progress, refresh=refresh)
                name = scenario
            else:
                if frames is not None:
                    fail("--frames applies to simulation only; it cannot be combined with a SOURCE")
                seq_path = sequence_from_source(source, cache_path / "grids", opts, progress=progress, refresh=refresh)
                name = _source_name(source, _name_options(opts))
            specs = [s.strip() for s in trackers.split(",") if s.strip()] if trackers else None
            if specs is None:
                # The note also goes into the results (and the report) through the tracker build notes.
                _, learned_note = learned_entries()
                if learned_note:
                    typer.echo(f"note: {learned_note}; comparing the classical and reference trackers only")
            config = EvaluationConfig(shown=shown, hidden=hidden, split=split, max_windows=max_windows, bootstrap=bootstrap)
            path, results = evaluate_to_file(
                seq_path, specs, out_dir / "results.json", config, progress=progress, skip_incompatible=specs is None
            )
            typer.echo(f"evaluated {', '.join(results['trackers'])} on {results['protocol']['windows']} windows of {seq_path}")
            print_summary(results)
            paths = write_report([path], out_dir, title=f"trackcmp compare: {name}", gif=gif, embed_figures=embed_figures)
        except (OSError, ValueError, TypeError, RuntimeError, TrackerUnavailable) as e:
            fail(str(e))
        typer.echo(f"report: {paths['html']}\n        {paths['markdown']}\nresults: {path}")
        typer.echo(f"compare finished in {time.perf_counter() - t0:.1f} s")
