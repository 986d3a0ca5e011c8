"""``trackcmp train``: self-supervised training of a DeepTracking model (:func:`trackcmp.workflows.training.train_run`).

Works alone (CPU, or CUDA with ``--device auto``) and under ``torchrun`` (one process per GPU or
CPU worker; DistributedDataParallel, the global batch split over the processes)::

    torchrun --nproc_per_node 4 -m trackcmp.cli train run.tcseq --arch gru3dilconv_48 --out runs/a
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional

import typer

from ..errors import fail
from .options import BF16, PROGRESS


def train(
    sequence: Optional[List[Path]] = typer.Argument(None, help="Training sequences or recordings (files or folders); the last --val-fraction of each is held out."),
    arch: str = typer.Option("gru3dilconvbias_48", help="Architecture: rnn16, rnn48, gru3_16_a, gru3dilconv_16/_48, gru3dilconvbias_16/_48, gru3dilconvfb_48."),
    stm: bool = typer.Option(False, "--stm/--no-stm", help="Warp the hidden state with the egomotion (Spatial Transformer)."),
    out: Path = typer.Option(..., "--out", "-o", help="Run directory: last.pt, best.pt, metrics.csv, curves.png (and train.lock: one run at a time in it)."),
    steps: int = typer.Option(1000, help="Optimiser steps (mini-batches) in total."),
    batch: int = typer.Option(4, help="Windows per mini-batch (global, over all processes)."),
    lr: float = typer.Option(None, help="Learning rate (default 1e-3 Adam, 1e-2 Adagrad)."),
    optimizer: str = typer.Option("adam", help="adam or adagrad."),
    shown: int = typer.Option(None, help="Frames shown per cycle (default 10 static sensor, 5 moving)."),
    hidden: int = typer.Option(None, help="Frames blanked per cycle (default 10 static, 5 moving)."),
    seq_len: int = typer.Option(40, "--seq-len", help="Frames per training window."),
    val_fraction: float = typer.Option(0.2, "--val-fraction", help="Last fraction of the sequence held out for validation."),
    val_every: int = typer.Option(50, "--val-every", help="Validate every N steps."),
    checkpoint_every: int = typer.Option(50, "--checkpoint-every", help="Save last.pt every N steps."),
    grad_clip: float = typer.Option(1.0, "--grad-clip", help="Maximum gradient norm (0: no clipping)."),
    predictable_mask: str = typer.Option("auto", "--predictable-mask", help="auto (with --stm), on or off."),
    predictable_space: str = typer.Option("visible", "--predictable-space", help="visible (cells seen in the last shown frame) or grid."),
    loss_on_shown: bool = typer.Option(True, "--loss-on-shown/--loss-on-blanked-only", help="Score the shown frames too, as the original does (filtering), or only the blanked ones (prediction)."),
    dynamic_weight: float = typer.Option(1.0, "--dynamic-weight", help="Loss weight of occupied cells off the window's static structure (moving things) against 1 for walls and free space (1: off)."),
    f1_weight: float = typer.Option(0.0, "--f1-weight", help="Add this times (1 - soft F1) of the blanked frames to the BCE: commit to moving objects at the evaluator's 0.5 threshold (0: off; see deeptracking/README.md)."),
    f1_cells: str = typer.Option("visible", "--f1-cells", help="The cells the --f1-weight term scores: visible (all) or dynamic (off the window's own static structure: what moves; static sensor)."),
    f1_pool: str = typer.Option("window", "--f1-pool", help="How the --f1-weight term pools the blanked frames: window (one soft F1 over them all) or frame (the mean of each frame's, as the evaluator scores each horizon)."),
    prior_init: bool = typer.Option(True, "--prior-init/--no-prior-init", help="Start a fresh model's output at the occupied share of the first batch's visible cells (not 0.5); see deeptracking/README.md."),
    device: str = typer.Option("auto", help="auto, cpu or cuda."),
    seed: int = typer.Option(0, help="Seed of the initial weights and of the window sampler."),
    threads: int = typer.Option(None, help="torch CPU threads."),
    bf16: str = BF16,
    compile_step: bool = typer.Option(False, "--compile", help="Compile the model's step with torch.compile (elementwise work fused; ~20 s to compile; falls back with a message)."),
    crop: int = typer.Option(None, "--crop", help="Train on random CROP x CROP-cell windows of the grid (not the bias-map models or --stm)."),
    crop_margin: int = typer.Option(8, "--crop-margin", help="Cells inside a crop's inner edges left out of the loss."),
    fused: bool = typer.Option(None, "--fused/--reference", help="Fused ConvGRU training step (hand-written backward; in bf16 one node per frame with C kernels), or the reference autograd one (default: fused with --bf16, else reference)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last.pt."),
    time_budget: str = typer.Option(None, "--time-budget", help="Stop cleanly at a checkpoint before this much time (90m, 2h, 1h30m, 3600)."),
    init: Path = typer.Option(None, "--init", help="Fine-tune from this checkpoint (same architecture and grid)."),
    weight: Optional[List[float]] = typer.Option(None, "--weight", help="Sampling weight of each SEQUENCE in order (default 1 each)."),
    worlds: bool = typer.Option(False, "--worlds", help="Also (or only) train on a stream of freshly generated varied worlds."),
    world_kind: str = typer.Option("static", "--world-kind", help="static (a static laser, 101 x 101) or driving (a lidar car, 91 x 91)."),
    worlds_weight: float = typer.Option(1.0, "--worlds-weight", help="Sampling weight of the world stream beside SEQUENCEs."),
    world_frames: int = typer.Option(120, "--world-frames", help="Frames simulated per generated world."),
    world_pool: int = typer.Option(4, "--world-pool", help="Worlds live at once (a batch mixes them)."),
    world_uses: int = typer.Option(4, "--world-uses", help="Windows drawn from each world before it is replaced (1: a new world every window)."),
    val_worlds: int = typer.Option(16, "--val-worlds", help="Validation worlds (seed range never trained on)."),
    world_ranges: str = typer.Option(None, "--world-ranges", help="The distributions the training worlds are drawn from: a JSON object of the WorldRanges fields to change, or a file holding one (e.g. '{\"car_rate_hz\": [0.06, 0.45]}'; see trackcmp.simulate.worlds)."),
    val_world_ranges: str = typer.Option(None, "--val-world-ranges", help="The same for the validation worlds (default: as --world-ranges; '{}' for the defaults)."),
    data_workers: int = typer.Option(0, "--data-workers", help="Processes generating worlds ahead (0: the prefetch thread)."),
    prefetch: int = typer.Option(2, "--prefetch", help="Batches built ahead in a background thread."),
    egomotion: str = typer.Option(None, "--egomotion", help="For recordings: egomotion for `trackcmp grids` (none for a static sensor)."),
    extent: float = typer.Option(None, "--extent", help="For recordings: grid side in metres for `trackcmp grids`."),
    cache: Path = typer.Option(None, help="Where converted recordings are kept (default $TRACKCMP_CACHE or ~/.cache/trackcmp)."),
    progress: bool = PROGRESS,
) -> None:
    """Train a learned tracker: shown frames in, blanked frames predicted, BCE on visible cells."""
    from ..outputs import check_run_output

    # Before any training: a run directory is never, nor lies inside, its training sequence; a user's
    # metrics.csv or curves.png there is refused; a read-only --out fails now, not at the first checkpoint.
    check_run_output(out, inputs=list(sequence or []) + [init], resume=resume)
    from deeptracking.config import TrainConfig
    from deeptracking.runcontrol import RunInUse

    from ..validate import duration
    from ..workflows.training import finish_run, train_run

    try:
        cfg = TrainConfig(
            arch=arch, stm=stm, seq_len=seq_len, shown=shown, hidden=hidden, batch=batch, steps=steps, lr=lr,
            optimizer=optimizer, grad_clip=grad_clip, val_fraction=val_fraction, val_every=val_every,
            checkpoint_every=checkpoint_every, seed=seed, device=device, bf16=bf16, crop=crop, crop_margin=crop_margin, fused=fused,
            compile=compile_step, predictable_mask=predictable_mask, predictable_space=predictable_space, threads=threads, progress=progress,
            time_budget_s=duration(time_budget, "time_budget_s") if time_budget else None, prefetch=prefetch,
            dynamic_weight=dynamic_weight, f1_weight=f1_weight, f1_cells=f1_cells, f1_pool=f1_pool, loss_on_shown=loss_on_shown, prior_init=prior_init,
        ).validate()
        stream = dict(world_frames=world_frames, pool=world_pool, uses_per_world=world_uses, val_worlds=val_worlds, workers=data_workers,
                      weight=worlds_weight, kind=world_kind) if worlds else None
        result = train_run(sequence, out, cfg, weights=weight, world_stream=stream, world_ranges=world_ranges,
                           val_world_ranges=val_world_ranges, egomotion=egomotion, extent=extent, cache=cache, resume=resume,
                           init=init, progress=progress, echo=typer.echo)
    except (ValueError, TypeError, FileNotFoundError, FileExistsError, RunInUse, RuntimeError) as e:  # a bug keeps its traceback
        fail(e, "train")
    if int(os.environ.get("RANK", "0")) == 0:
        for line in finish_run(result, out, arch, stm):
            typer.echo(line)
    if result.stopped == "signal":  # stopped cleanly, but before its steps were done: a script must see it
        raise typer.Exit(code=128 + (result.signal or 15))
