"""``trackcmp compare``: the main job (:func:`trackcmp.workflows.compare`), and with ``--train``
:func:`trackcmp.workflows.self_train`."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from ..errors import fail
from ..odometry.egomotion import HELP as EGOMOTION_HELP
from ..workflows import check_train_options, compare as run_compare, print_summary, self_train, tracker_listing, training_config
from ..workflows.sources import DEFAULT_SEED, cache_dir, grids_args
from .options import BF16, DESKEW, EMBED_FIGURES, MAX_ELEVATION, MIN_Z, VOXEL_SIZE

TRAIN = "With --train: "


def _failures() -> tuple:
    """What a comparison reports as a one-line error (anything else is a bug, with its traceback)."""
    from ..evaluation.registry import TrackerUnavailable

    return (OSError, ValueError, TypeError, RuntimeError, TrackerUnavailable)


def compare(
    source: Path = typer.Argument(None, help="A sequence (NAME.tcseq) or a recording; default: simulate --scenario."),
    scenario: str = typer.Option("intersection", help="Scenario simulated when no SOURCE is given: intersection or driving."),
    frames: int = typer.Option(None, help="Frames to simulate (default 1440 for intersection = 3 min at 8 Hz, 1200 for driving)."),
    seed: int = typer.Option(DEFAULT_SEED, help="Seed of the simulation."),
    out: Path = typer.Option(None, help="Report directory (default reports/<scenario or sequence name>, whose earlier generated report is replaced; an explicit --out needs --overwrite for that)."),
    trackers: str = typer.Option(None, help="Comma-separated tracker specs (default: every available tracker; with --train, compared besides the trained model, kalman, persistence and static)."),
    egomotion: str = typer.Option(None, help="For a recording SOURCE: egomotion for `trackcmp grids`: " + EGOMOTION_HELP + " (default auto)."),
    odom_topic: str = typer.Option(None, help="For a recording SOURCE: the bag's nav_msgs/Odometry topic (default: found automatically)."),
    on_failure: str = typer.Option("mark", help="For a recording SOURCE: a failed registration is marked and the prior used (mark), or stops the conversion (stop)."),
    deskew: bool = DESKEW,
    min_z: float = MIN_Z,
    max_elevation: float = MAX_ELEVATION,
    voxel_size: float = VOXEL_SIZE,
    extent: float = typer.Option(None, help="For a recording SOURCE: grid side in metres for `trackcmp grids`."),
    split: str = typer.Option("all", help="all, train or test split (by time) of the sequence; test is the last 20% of the frames, as evaluate's default --test-fraction 0.2."),
    shown: int = typer.Option(None, help="Frames shown per window (default by sensor motion)."),
    hidden: int = typer.Option(None, help="Blanked frames per window (default by sensor motion)."),
    max_windows: int = typer.Option(None, help="Evaluate at most this many windows."),
    bootstrap: int = typer.Option(1000, help="Bootstrap resamples."),
    bf16: str = BF16,
    gif: bool = typer.Option(True, help="Render the animated window GIF."),
    embed_figures: bool = EMBED_FIGURES,
    cache: Path = typer.Option(None, help="Cache for simulated/converted sequences (default $TRACKCMP_CACHE or ~/.cache/trackcmp)."),
    progress: bool = typer.Option(True, help="Show progress bars."),
    list_trackers: bool = typer.Option(False, "--list-trackers", help="List the trackers that can be built, and why others cannot, then exit."),
    refresh: bool = typer.Option(False, "--refresh", help="Rebuild the cached simulation or converted recording."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier report (results.json, report.md, report.html, figures/) in --out."),
    train: bool = typer.Option(False, "--train", help="Train a learned tracker on part of SOURCE (by time, or by file for a folder) and compare on the rest."),
    time_budget: str = typer.Option("10m", "--time-budget", help=TRAIN + "training time budget (e.g. 10m, 1h), as train --time-budget."),
    train_budget: str = typer.Option(None, "--train-budget", hidden=True, help="The old name of --time-budget."),
    train_steps: int = typer.Option(100_000, "--train-steps", help=TRAIN + "at most this many optimiser steps (the time budget ends most runs first)."),
    init: Path = typer.Option(None, "--init", help=TRAIN + "fine-tune from this checkpoint (same architecture and grid; default: the shipped model of --arch on the recording's grid, where there is one)."),
    from_scratch: bool = typer.Option(False, "--from-scratch", help=TRAIN + "start from random weights, not the shipped model."),
    arch: str = typer.Option("gru3dilconv_48", "--arch", help=TRAIN + "the architecture trained."),
    test_fraction: float = typer.Option(0.3, "--test-fraction", help=TRAIN + "share of the frames (or files) tested on (0.3 here, so that a short recording keeps a test part worth scoring; --split test and evaluate hold out 0.2)."),
    seq_len: int = typer.Option(40, "--seq-len", help=TRAIN + "frames per training window."),
    batch: int = typer.Option(4, "--batch", help=TRAIN + "windows per mini-batch."),
    train_seed: int = typer.Option(0, "--train-seed", help=TRAIN + "seed of the weights and of the window sampler."),
    train_lr: float = typer.Option(None, "--train-lr", help=TRAIN + "learning rate (default the trainer's, 1e-3 Adam); e.g. half of it to continue a converged fine-tune (--init its model)."),
    train_dynamic_weight: float = typer.Option(1.0, "--train-dynamic-weight", help=TRAIN + "loss weight of occupied cells off the static structure, i.e. moving things (as train --dynamic-weight; 1: off)."),
    train_f1_weight: float = typer.Option(0.0, "--train-f1-weight", help=TRAIN + "add this times (1 - soft F1) of the blanked frames to the loss (as train --f1-weight; 0: off)."),
    train_f1_cells: str = typer.Option("visible", "--train-f1-cells", help=TRAIN + "the cells --train-f1-weight scores, visible or dynamic (off the static structure: what moves; static sensor only)."),
    train_f1_pool: str = typer.Option("window", "--train-f1-pool", help=TRAIN + "how --train-f1-weight pools the blanked frames, window or frame (as train --f1-pool)."),
    train_val_every: int = typer.Option(50, "--train-val-every", help=TRAIN + "validate every N steps (the convergence verdict needs 5 validations: a short budget wants a smaller N)."),
) -> None:
    """Simulate (or take) a sequence, evaluate every available tracker on it and write a report."""
    if list_trackers:
        return typer.echo("\n".join(tracker_listing()))
    t0 = time.perf_counter()
    opts = grids_args(egomotion=egomotion, odom_topic=odom_topic, on_failure=on_failure, deskew=deskew, min_z=min_z,
                      max_elevation=max_elevation, voxel_size=voxel_size) + (["--extent", str(extent)] if extent else [])
    common = dict(out=out, overwrite=overwrite, cache=cache or cache_dir(), grids_options=opts, trackers=trackers, shown=shown,
                  hidden=hidden, max_windows=max_windows, bootstrap=bootstrap, bf16=bf16, gif=gif, embed_figures=embed_figures,
                  progress=progress, echo=typer.echo)
    if train:
        # compare's --train-* options, by the TrainConfig field each sets
        training = dict(arch=arch, steps=train_steps, seq_len=seq_len, batch=batch, seed=train_seed, lr=train_lr,
                        dynamic_weight=train_dynamic_weight, f1_weight=train_f1_weight, f1_cells=train_f1_cells,
                        f1_pool=train_f1_pool, val_every=train_val_every, bf16=bf16)
        if init is not None and from_scratch:
            fail("--init and --from-scratch contradict each other; give one")
        return _compare_train(source, split, frames, training, train_budget or time_budget, (init, from_scratch), test_fraction, common, t0)
    try:
        done = run_compare(source, scenario=scenario, frames=frames, seed=seed, split=split, refresh=refresh, **common)
    except _failures() as e:
        fail(e, "compare")
    print_summary(done.results)
    typer.echo(f"report: {done.report['html']}\n        {done.report['markdown']}\nresults: {done.results_path}\ncompare finished in {time.perf_counter() - t0:.1f} s")


def _compare_train(source, split, frames, training: dict, budget: str, start: tuple, test_fraction, common: dict, t0) -> None:
    """``compare --train``: its own checks of compare's options, then :func:`self_train`."""
    try:
        check_train_options(source, split=split, frames=frames)
        # The schedule is the evaluation's too (--shown / --hidden); the rest is the user's --train-* options.
        cfg = training_config(training, shown=common["shown"], hidden=common["hidden"], budget=budget, progress=common["progress"])
        done = self_train(source, cfg, init=start[0], from_scratch=start[1], test_fraction=test_fraction, **common)
    except _failures() as e:
        fail(e, "compare --train")
    from ..evaluation.results import load_results

    for p in done.results:
        print_summary(load_results(p))
    typer.echo(f"report: {done.report['html']}\n        {done.report['markdown']}\nmodel: {done.checkpoint}")
    typer.echo(f"compare --train finished in {time.perf_counter() - t0:.1f} s")
