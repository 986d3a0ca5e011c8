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
    """A short table on stdout: the headline F1 (dynamic cells: visible cells that are not static
    structure) at the last shown frame and each blanked frame, with "all visible" beside it, and
    the hidden-object episode recall where the sequence has visible-surface truth."""
    names = list(results["trackers"])
    metrics0 = results["trackers"][names[0]]["metrics"]
    h = metrics0["visible"]["horizon"]
    idx = [i for i, x in enumerate(h) if x >= 0]
    width = max(max(len(n) for n in names) + 2, 14)
    head = " " * width + " ".join(f"{('+' if h[i] > 0 else '') + str(h[i]):>6}" for i in idx)
    target_titles = [("dynamic", "F1, dynamic cells (visible, not static structure) by frames ahead -- the headline:"),
                     ("visible", "F1, all visible cells:")]
    if "occluded" in metrics0:
        kind = results.get("truth_kind") or "footprint"
        target_titles.append(("occluded", f"F1, occluded cells against the {kind} truth:"))
    for target, title in target_titles:
        if target not in metrics0:
            continue
        typer.echo(title)
        typer.echo(head)
        for n in names:
            typer.echo(f"{n:<{width}}" + _row(results["trackers"][n]["metrics"][target]["f1_mean"], idx))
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
    for note in results.get("notes", []):
        typer.echo(f"note: {note}")


def verdict(results: dict, target: str = "dynamic") -> list[str]:
    """For the first and the last blanked frame, one line: the tracker with the best mean F1 on ``target``,
    and its paired difference from the best tracker of each other family (learned, classical,
    reference), with the bootstrap interval that says whether the lead holds (it excludes 0).
    Empty where fewer than two trackers have a score."""
    trackers = results["trackers"]
    names = list(trackers)
    m0 = trackers[names[0]]["metrics"].get(target)
    if m0 is None or len(names) < 2:
        return []
    horizons = m0["horizon"]
    blanked = [i for i, h in enumerate(horizons) if h >= 1]
    paired = results.get("paired_f1", {}).get(target, {})
    level = 100 * results.get("config", {}).get("confidence", 0.95)
    lines = []
    for i in sorted({blanked[0], blanked[-1]}) if blanked else []:
        f1 = {n: trackers[n]["metrics"][target]["f1_mean"][i] for n in names}
        scored = [n for n in names if f1[n] is not None and f1[n] == f1[n]]
        if len(scored) < 2:
            continue
        best = max(scored, key=lambda n: f1[n])
        family = {n: trackers[n].get("family") or "other" for n in scored}
        parts = []
        for fam in dict.fromkeys(family[n] for n in scored):
            rivals = [n for n in scored if family[n] == fam and n != best]
            if not rivals:
                continue
            rival = max(rivals, key=lambda n: f1[n])
            p, sign = (paired[f"{best}|{rival}"], 1.0) if f"{best}|{rival}" in paired else (paired.get(f"{rival}|{best}", {}), -1.0)
            d, lo, hi = (p.get(k, [None] * len(horizons))[i] for k in ("mean", "ci_low", "ci_high"))
            if d is None or lo is None or hi is None or lo != lo or hi != hi:
                parts.append(f"  vs the best {fam}, {rival} at {f1[rival]:.3f}: no paired interval (--bootstrap 0)")
                continue
            lo, hi = sorted((sign * lo, sign * hi))
            if max(abs(lo), abs(hi)) < 1e-12:
                held = "equal F1 on every window"
            else:
                held = "the lead holds" if lo > 0 else "within the noise"
            parts.append(f"  vs the best {fam}, {rival} at {f1[rival]:.3f}: paired difference {sign * d:+.3f}, "
                         f"{level:.0f}% interval {lo:+.3f}..{hi:+.3f}: {held}")
        lines.append(f"verdict at +{horizons[i]}, {target} cells: {best} ({family[best]}) is first at {f1[best]:.3f}")
        lines.extend(parts)
    return lines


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
                batched=batched, static_share=static_share,
            )
            path, results = evaluate_to_file(sequence, list(tracker), out, config, progress=progress, egomotion_file=egomotion)
        except (OSError, ValueError, TypeError, RuntimeError, TrackerUnavailable) as e:
            fail(str(e))
        print_summary(results)
        typer.echo(f"results: {path}")
