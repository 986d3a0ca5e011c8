"""``trackcmp evaluate``: score trackers on the same windows of one sequence, write results JSON."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import fail
from ..workflows import print_summary
from .options import BF16


def evaluate(
    sequence: Path = typer.Argument(..., help="A sequence directory (NAME.tcseq)."),
    tracker: list[str] = typer.Option(..., "--tracker", "-t", help="NAME[=ARG] or module:Class[=ARG]; repeat for several."),
    out: Path = typer.Option(..., "--out", "-o", help="Results JSON to write (examples go to RESULTS.examples.npz)."),
    shown: int = typer.Option(None, help="Frames shown per window (default 10 static / 5 moving sensor)."),
    hidden: int = typer.Option(None, help="Blanked frames per window (default 10 static / 5 moving)."),
    stride: int = typer.Option(None, help="Frames between window starts (default shown + hidden)."),
    split: str = typer.Option("all", help="all, train or test (test = last --test-fraction of the duration)."),
    test_fraction: float = typer.Option(0.2, help="Fraction of the duration at the end that forms the test split (compare --split test takes the same 0.2; compare --train holds out 0.3 by default)."),
    threshold: float = typer.Option(0.5, help="Probability counted as occupied."),
    predictable: str = typer.Option("auto", help="Predictable-space mask for blanked frames: auto (moving sensor), on, off."),
    bootstrap: int = typer.Option(1000, help="Bootstrap resamples for confidence intervals."),
    seed: int = typer.Option(0, help="Seed of the bootstrap."),
    examples: int = typer.Option(3, help="Windows whose predictions are kept for figures."),
    max_windows: int = typer.Option(None, help="Evaluate at most this many windows, spread evenly."),
    batched: str = typer.Option("auto", help="Use a tracker's batched predict_windows: auto, on, off."),
    bf16: str = BF16,
    moving_speed: float = typer.Option(0.5, "--moving-speed", help="Objects at least this fast (m/s) are moving: the positives of the moving-object F1, the headline where the truth knows velocities."),
    static_share: float = typer.Option(0.5, help="Real data: a cell occupied in more than this share of the frames in which it is visible is static structure, left out of the headline dynamic score."),
    egomotion: Path = typer.Option(None, help="Tell the trackers this egomotion instead of the sequence's: `trackcmp odometry`'s egomotion.txt or a KITTI/TUM pose file, one line per frame (scores still use the sequence's)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing results file."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Evaluate trackers on the same test windows of a sequence; write versioned results JSON."""
    from ..evaluation import EvaluationConfig
    from ..evaluation.registry import TrackerUnavailable
    from ..evaluation.session import evaluate_to_file
    from ..outputs import check_results_output

    check_results_output(out, inputs=[sequence, egomotion, *tracker], overwrite=overwrite)
    options = dict(shown=shown, hidden=hidden, stride=stride, split=split, test_fraction=test_fraction, threshold=threshold,
                   predictable_mask=predictable, bootstrap=bootstrap, seed=seed, examples=examples, max_windows=max_windows,
                   batched=batched, static_share=static_share, moving_speed_mps=moving_speed, bf16=bf16)
    try:
        config = EvaluationConfig(**{k: v for k, v in options.items() if v is not None})
        path, results = evaluate_to_file(sequence, list(tracker), out, config, progress=progress, egomotion_file=egomotion)
    except (OSError, ValueError, TypeError, RuntimeError, TrackerUnavailable) as e:
        fail(e, "evaluate")
    print_summary(results)
    typer.echo(f"results: {path}")
