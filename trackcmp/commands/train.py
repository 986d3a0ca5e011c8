"""``trackcmp train``: self-supervised training of a DeepTracking model on one sequence.

Works alone (CPU, or CUDA with ``--device auto``) and under ``torchrun`` (one process per GPU or
CPU worker; DistributedDataParallel, the global batch split over the processes)::

    torchrun --nproc_per_node 4 -m trackcmp.cli train run.tcseq --arch gru3dilconv_48 --out runs/a
"""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    from ..cli import fail

    @app.command()
    def train(
        sequence: Path = typer.Argument(..., help="The training sequence (NAME.tcseq); its last --val-fraction is held out."),
        arch: str = typer.Option("gru3dilconvbias_48", help="Architecture: rnn16, rnn48, gru3_16_a, gru3dilconv_16/_48, gru3dilconvbias_16/_48."),
        stm: bool = typer.Option(False, "--stm/--no-stm", help="Warp the hidden state with the egomotion (Spatial Transformer)."),
        out: Path = typer.Option(..., "--out", "-o", help="Run directory: last.pt, best.pt, metrics.csv, curves.png."),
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
        device: str = typer.Option("auto", help="auto, cpu or cuda."),
        seed: int = typer.Option(0, help="Seed of the initial weights and of the window sampler."),
        threads: int = typer.Option(None, help="torch CPU threads."),
        bf16: bool = typer.Option(False, "--bf16", help="bfloat16 convolutions, inputs and state in training (float32 weights and loss)."),
        crop: int = typer.Option(None, "--crop", help="Train on random CROP x CROP-cell windows of the grid (not the bias-map models or --stm)."),
        crop_margin: int = typer.Option(8, "--crop-margin", help="Cells inside a crop's inner edges left out of the loss."),
        fused: bool = typer.Option(False, "--fused/--reference", help="Fused ConvGRU training step (one autograd node per cell), or the reference autograd one."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last.pt."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ) -> None:
        """Train a learned tracker: shown frames in, blanked frames predicted, BCE on visible cells."""
        from ..outputs import check_inputs, check_writable

        check_inputs(out, [sequence], allow_inputs_inside=True)  # a run directory is never, nor lies inside, its training sequence
        check_writable(out / "last.pt")  # before any training: a read-only --out fails now, not at the first checkpoint
        from deeptracking.checkpoint import CheckpointError
        from deeptracking.train import TrainConfig, TrainingDiverged, plot_curves
        from deeptracking.train import train as run_training
        from trackcmp.sequence import SequenceFormatError

        try:
            cfg = TrainConfig(
                arch=arch, stm=stm, seq_len=seq_len, shown=shown, hidden=hidden, batch=batch, steps=steps, lr=lr,
                optimizer=optimizer, grad_clip=grad_clip, val_fraction=val_fraction, val_every=val_every,
                checkpoint_every=checkpoint_every, seed=seed, device=device, bf16=bf16, crop=crop, crop_margin=crop_margin, fused=fused,
                predictable_mask=predictable_mask, predictable_space=predictable_space, threads=threads, progress=progress,
            ).validate()
            result = run_training(sequence, out, cfg, resume=resume)
        except TrainingDiverged as e:
            fail(str(e))
        except (ValueError, TypeError, FileNotFoundError, FileExistsError, CheckpointError, SequenceFormatError) as e:
            fail(str(e))
        import os

        if int(os.environ.get("RANK", "0")) == 0:
            if (out / "metrics.csv").is_file():
                try:
                    plot_curves(out / "metrics.csv", out / "curves.png")
                except ValueError:
                    pass
            last = next((h for h in reversed(result.history) if "val_f1" in h), None)
            msg = f"trained {arch}{' + STM' if stm else ''} for {result.step} steps; checkpoint {result.checkpoint}"
            if last:
                msg += f"; validation F1 {last['val_f1']:.3f} (last blanked frame {last['val_f1_last']:.3f})"
            typer.echo(msg)
