"""The results' summary on the terminal: the headline F1 table by frames ahead, the verdict, the
hidden-object episodes and the recall by ground speed, as ``evaluate`` and ``compare`` print it."""

from __future__ import annotations

import typer

from ..evaluation.results import headline_target, predicts_nothing, speed_recall_lines, verdict


def _row(values, idx) -> str:
    return " ".join(f"{'-' if values[i] is None else format(values[i], '.3f'):>6}" for i in idx)


def print_summary(results: dict) -> None:
    """A short table on stdout: the headline F1 (moving objects where the truth knows velocities, else
    dynamic cells: visible cells that are not static structure) at the last shown frame and each
    blanked frame, then the dynamic cells and "all visible" beside it, and the hidden-object episode
    recall where the sequence has visible-surface truth, and the recall of what moves at the last
    blanked frame by ground speed where it has objects."""
    names = list(results["trackers"])
    metrics0 = results["trackers"][names[0]]["metrics"]
    h = metrics0["visible"]["horizon"]
    idx = [i for i, x in enumerate(h) if x >= 0]
    width = max(max(len(n) for n in names) + 2, 14)
    head = " " * width + " ".join(f"{('+' if h[i] > 0 else '') + str(h[i]):>6}" for i in idx)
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
