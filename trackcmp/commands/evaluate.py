"""``trackcmp evaluate``: score trackers on the same windows of one sequence, write results JSON."""

from __future__ import annotations

from pathlib import Path

import typer


def config_from_options(**kw):
    from ..evaluation import EvaluationConfig

    return EvaluationConfig(**{k: v for k, v in kw.items() if v is not None})


def _row(values, idx) -> str:
    return " ".join(f"{'-' if values[i] is None else format(values[i], '.3f'):>6}" for i in idx)


def print_summary(results: dict) -> None:
    """A short table on stdout: the headline F1 (moving objects where the truth knows velocities, else
    dynamic cells: visible cells that are not static structure) at the last shown frame and each
    blanked frame, then the dynamic cells and "all visible" beside it, and
    the hidden-object episode recall where the sequence has visible-surface truth, and the recall of
    what moves at the last blanked frame by ground speed where it has objects."""
    names = list(results["trackers"])
    metrics0 = results["trackers"][names[0]]["metrics"]
    h = metrics0["visible"]["horizon"]
    idx = [i for i, x in enumerate(h) if x >= 0]
    width = max(max(len(n) for n in names) + 2, 14)
    head = " " * width + " ".join(f"{('+' if h[i] > 0 else '') + str(h[i]):>6}" for i in idx)
    from ..evaluation.results import headline_target, predicts_nothing, speed_recall_lines, verdict

    headline = headline_target(results)
    speed = results.get("config", {}).get("moving_speed_mps")
    target_titles = [("moving", f"F1, moving objects (cells of objects at >= {speed:g} m/s; standing ones not scored) by frames ahead"
                                if speed else "F1, moving objects by frames ahead"),
                     ("dynamic", "F1, dynamic cells (visible, not static structure) by frames ahead"),
                     ("visible", "F1, all visible cells")]
    if "occluded" in metrics0:
        kind = results.get("truth_kind") or "footprint"
        target_titles.append(("occluded", f"F1, occluded cells against the {kind} truth"))
    empty = set(predicts_nothing(results))
    for target, title in target_titles:
        if target not in metrics0:
            continue
        typer.echo(title + (" -- the headline:" if target == headline else ":"))
        typer.echo(head)
        for n in names:
            typer.echo(f"{n:<{width}}" + _row(results["trackers"][n]["metrics"][target]["f1_mean"], idx)
                       + ("   (predicts nothing)" if n in empty else ""))

    for line in verdict(results):
        typer.echo(line)
    static = results.get("static_structure")
    if static:
        typer.echo(f"static structure: {static.get('rule')}")
    eps = {n: results["trackers"][n].get("hidden_episodes") for n in names}
    if any(e and e["all"]["episodes"] for e in eps.values()):
        bins = list(next(e for e in eps.values() if e)["by_duration"])
        near = next(e for e in eps.values() if e)["near_m"]
        typer.echo(f"hidden-object episodes: recall of their visible-surface cells (share of frames with a prediction "
                   f"within {near:g} m) by frames hidden:")
        typer.echo(" " * width + " ".join(f"{b:>14}" for b in bins))
        for n in names:
            e = eps[n]
            cells = []
            for b in bins:
                d = e["by_duration"][b] if e else None
                cells.append(f"{'-':>14}" if not d or d["recall"] is None else f"{d['recall']:>6.3f} ({d['near']:.2f})")
            typer.echo(f"{n:<{width}}" + " ".join(f"{c:>14}" for c in cells))
    for line in speed_recall_lines(results, width):
        typer.echo(line)
    for note in results.get("notes", []):
        typer.echo(f"note: {note}")


def register(app: typer.Typer) -> None:
    from ..cli import fail

    @app.command()
    def evaluate(
        sequence: Path = typer.Argument(..., help="A sequence directory (NAME.tcseq)."),
        tracker: list[str] = typer.Option(..., "--tracker", "-t", help="NAME[=ARG] or module:Class[=ARG]; repeat for several."),
        out: Path = typer.Option(..., "--out", "-o", help="Results JSON to write (examples go to RESULTS.examples.npz)."),
        shown: int = typer.Option(None, help="Frames shown per window (default 10 static / 5 moving sensor)."),
        hidden: int = typer.Option(None, help="Blanked frames per window (default 10 static / 5 moving)."),
        stride: int = typer.Option(None, help="Frames between window starts (default shown + hidden)."),
        split: str = typer.Option("all", help="all, train or test (test = last --test-fraction of the duration)."),
        test_fraction: float = typer.Option(0.2, help="Fraction of the duration at the end that forms the test split."),
        threshold: float = typer.Option(0.5, help="Probability counted as occupied."),
        predictable: str = typer.Option("auto", help="Predictable-space mask for blanked frames: auto (moving sensor), on, off."),
        bootstrap: int = typer.Option(1000, help="Bootstrap resamples for confidence intervals."),
        seed: int = typer.Option(0, help="Seed of the bootstrap."),
        examples: int = typer.Option(3, help="Windows whose predictions are kept for figures."),
        max_windows: int = typer.Option(None, help="Evaluate at most this many windows, spread evenly."),
        batched: str = typer.Option("auto", help="Use a tracker's batched predict_windows: auto, on, off."),
        moving_speed: float = typer.Option(0.5, "--moving-speed", help="Objects at least this fast (m/s) are moving: the positives "
                                           "of the moving-object F1, the headline where the truth knows velocities."),
        static_share: float = typer.Option(0.5, help="Real data: a cell occupied in more than this share of the frames in which "
                                           "it is visible is static structure, left out of the headline dynamic score."),
        egomotion: Path = typer.Option(None, help="Tell the trackers this egomotion instead of the sequence's: `trackcmp odometry`'s "
                                       "egomotion.txt or a KITTI/TUM pose file, one line per frame (scores still use the sequence's)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing results file."),
        progress: bool = typer.Option(True, help="Show a progress bar."),
    ) -> None:
        """Evaluate trackers on the same test windows of a sequence; write versioned results JSON."""
        from ..evaluation.registry import TrackerUnavailable
        from ..evaluation.session import evaluate_to_file
        from ..outputs import check_results_output

        check_results_output(out, inputs=[sequence, egomotion, *tracker], overwrite=overwrite)

        try:
            config = config_from_options(
                shown=shown, hidden=hidden, stride=stride, split=split, test_fraction=test_fraction, threshold=threshold,
                predictable_mask=predictable, bootstrap=bootstrap, seed=seed, examples=examples, max_windows=max_windows,
                batched=batched, static_share=static_share, moving_speed_mps=moving_speed,
            )
            path, results = evaluate_to_file(sequence, list(tracker), out, config, progress=progress, egomotion_file=egomotion)
        except (OSError, ValueError, TypeError, RuntimeError, TrackerUnavailable) as e:
            fail(str(e))
        print_summary(results)
        typer.echo(f"results: {path}")
