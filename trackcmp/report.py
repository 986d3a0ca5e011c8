"""Comparison reports from results files: ``report.md`` and a self-contained ``report.html``.

One section per results file (one evaluated sequence): its provenance and protocol, F1 against
horizon for every tracker with confidence bands, a table of the numbers behind every figure, the
ground-truth scores and per-class occlusion recall where the sequence has truth, calibration,
qualitative strips and an animated window, the odometry trajectory where the results carry one,
and the timing.  Figures are PNG files under ``DIR/figures/``; the HTML embeds them as base64 so it
can be mailed or attached alone, or (``embed_figures=False``, for reports kept in git, where every
re-made report would add its figures twice) links them.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from . import __version__, atomic
from .evaluation.results import (TARGET_TITLES, check_results, headline_target, load_examples, load_results,
                                 paired_difference, predicts_nothing, verdict_groups)


@dataclass
class _Block:
    kind: str  # "h2", "h3", "p", "list", "table", "image", "pre", "details" (its summary in text) ... "enddetails"
    text: str = ""
    items: list = field(default_factory=list)
    header: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    path: Path | None = None


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.{digits}f}"


def _mean(values, keep) -> float | None:
    a = np.array([np.nan if v is None else v for v in values], float)[keep]
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else None


#: Gridding options that only apply to 3D clouds (left out of the provenance of a 2D scan).
CLOUD_ONLY_OPTIONS = frozenset({"sensor_height_m", "n_bins", "cloud_max_range_m", "band_m", "deskew", "min_z_m",
                                "max_elevation_deg", "rings", "azimuths"})


def _is_2d_scan(seq: dict) -> bool:
    sensor = seq.get("sensor") or {}
    prov = seq.get("provenance") or {}
    src = prov.get("source") if isinstance(prov.get("source"), dict) else {}
    return sensor.get("kind") == "scan" or src.get("kind") == "scan" or "fov_deg" in (prov.get("config") or {})


def _provenance_text(prov: dict, two_d: bool = False) -> str:
    """key=value of the provenance's plain fields; nested settings (e.g. a simulator config) in short.

    Unset (None) values are left out, and so are the 3D-cloud options for a 2D laser scan.
    """
    if not prov:
        return "not recorded"
    skip = CLOUD_ONLY_OPTIONS if two_d else frozenset()
    parts = []
    for k, v in prov.items():
        if v is None or k in skip:
            continue
        if isinstance(v, dict):
            text = ", ".join(f"{a}={b}" for a, b in v.items() if not isinstance(b, (dict, list)) and b is not None and a not in skip)
            parts.append(f"{k}: {{{text[:240] + ('...' if len(text) > 240 else '')}}}")
        else:
            parts.append(f"{k}={v}")
    return ", ".join(parts)


def _save(fig, path: Path) -> Path:
    return atomic.save_figure(fig, path, format="png")


def _headline_text(res: dict, headline: str, static: dict) -> str:
    """The overview's line saying what the headline score is."""
    if headline == "moving":
        return (f"headline score: F1 on the **moving objects**: the cells of objects moving at least "
                f"{res['config'].get('moving_speed_mps', 0.5):g} m/s (seen or hidden) against the observed-free cells off the "
                "static structure and off the standing objects, so that neither walls nor parked cars decide it; "
                "the dynamic cells and 'all visible' beside it")
    if headline == "dynamic":
        return ("headline score: F1 on the **dynamic cells**, the visible cells that are not static structure "
                f"({static.get('rule', 'not recorded')}), so that predicting walls does not win; 'all visible' beside it")
    return "headline score: F1 on all visible cells (results written before dynamic-cell scores)"


#: The F1 tables' headings, by target.
_F1_HEADINGS = {"moving": "F1 against horizon: moving objects", "dynamic": "F1 against horizon: dynamic cells",
                "visible": "F1 against horizon: all visible cells"}


def _f1_table(res: dict, target: str, headline: str, figure, fig_path: Path) -> list[_Block]:
    """One target's F1 figure and table: shown mean, last shown, each blanked frame, the interval at the
    last, AP and Brier."""
    names = list(res["trackers"])
    horizons = np.asarray(res["trackers"][names[0]]["metrics"]["visible"]["horizon"])
    blank, shown = horizons >= 1, horizons <= 0
    heading = _F1_HEADINGS[target] + (" (the headline)" if target == headline else "")
    if target == "visible" and headline == "visible":
        heading = "F1 against horizon (self-supervised, visible cells)"
    hdr = ["tracker", "shown (mean)", "0"] + [f"+{int(h)}" for h in horizons[blank]] + [f"CI at +{int(horizons[-1])}", "AP (blanked mean)", "Brier (blanked)"]
    rows = []
    for n in names:
        m = res["trackers"][n]["metrics"][target]
        f1 = m["f1_mean"]
        rows.append(
            [n, _fmt(_mean(f1, shown)), _fmt(f1[int(np.flatnonzero(horizons == 0)[0])])]
            + [_fmt(f1[i]) for i in np.flatnonzero(blank)]
            + [f"{_fmt(m['f1_ci_low'][-1])}–{_fmt(m['f1_ci_high'][-1])}", _fmt(_mean(m["average_precision"], blank)), _fmt(_mean(m["brier"], blank), 4)]
        )
    return [_Block("h3", heading), _Block("image", text=heading, path=_save(figure, fig_path)), _Block("table", header=hdr, rows=rows)]


@dataclass
class _Context:
    """What every part of one results file's section needs: its trackers, horizons, figure names and headline."""

    names: list[str]
    horizons: np.ndarray
    blank: np.ndarray
    slug: str
    fig_dir: Path
    headline: str
    metrics0: dict
    truth_kind: str | None
    gif: bool


def _section(res: dict, label: str, fig_dir: Path, gif: bool) -> list[_Block]:
    """One results file's part of the report: its overview, then each part in the order a reader asks."""
    out: list[_Block] = [_Block("h2", f"{label}")]
    seq = res["sequence"]
    names = list(res["trackers"])
    metrics0 = res["trackers"][names[0]]["metrics"]
    headline = headline_target(res)
    truth_kind = res.get("truth_kind") or ("footprint" if seq["has_truth"] else None)
    horizons = np.asarray(res["trackers"][names[0]]["metrics"]["visible"]["horizon"])
    slug = "".join(ch if ch.isalnum() else "-" for ch in label).strip("-").lower()

    c = _Context(names, horizons, horizons >= 1, slug, fig_dir, headline, metrics0, truth_kind, gif)
    for step in (_glance_blocks, _f1_blocks, _paired_blocks, _precision_blocks, _truth_blocks, _speed_blocks,
                 _calibration_blocks, _odometry_blocks, _examples_blocks, _timing_blocks, _provenance_blocks):
        out += step(res, c)
    return out


def _provenance_blocks(res: dict, c: "_Context") -> list[_Block]:
    """The collapsed block at the end of a section: where the data came from, the protocol, the notes
    (e.g. the trackers left out) and how the learned trackers were trained."""
    seq, proto, names = res["sequence"], res["protocol"], c.names
    period = 1.0 / float(seq["frame_rate_hz"])
    prov = seq.get("provenance") or {}
    headline, truth_kind = c.headline, c.truth_kind
    static = res.get("static_structure") or {}
    out = [_Block("details", "Provenance, protocol and notes"), _Block(
            "list",
            items=[
                f"sequence: `{seq['path']}` ({seq['frames']} frames at {seq['frame_rate_hz']:g} Hz, "
                f"{seq['geometry']['rows']} x {seq['geometry']['cols']} cells of {seq['geometry']['resolution_m']:g} m)",
                f"provenance: {_provenance_text(prov, _is_2d_scan(seq))}",
                f"sensor: {'moving' if proto['moving_sensor'] else 'static'}; windows of {proto['shown']} shown + "
                f"{proto['hidden']} blanked frames ({proto['hidden'] * period:.2f} s ahead), every {proto['stride']} frames, "
                f"split `{proto['split']}` (frames {proto['split_frames'][0]}..{proto['split_frames'][1] - 1}): {proto['windows']} windows, "
                f"the same for every tracker",
                "self-supervised score: F1 at 0.5 on the visible cells of the observed future frame"
                + (" and on the predictable space (cells visible in the last shown frame)" if proto["predictable_mask"] else "")
                + f"; mean over windows with a {int(100 * res['config']['confidence'])}% bootstrap interval "
                f"({res['config']['bootstrap']} resamples, seed {res['config']['seed']})",
                _headline_text(res, headline, static),
                "ground truth: " + ({"visible-surface": "visible-surface truth (each object ray-traced alone: what a perfect tracker "
                                    "through occlusion could reach)" + (", full footprints (secondary)" if seq["has_truth"] else ""),
                                    "footprint": "full-footprint occupancy (interiors included: no tracker reaches 1)"}.get(truth_kind, "none (self-supervised scores only)"))
                + (" and objects" if seq.get("has_objects") and truth_kind else ""),
                "trackers: " + ", ".join(f"{n} ({res['trackers'][n].get('family', 'custom')})" for n in names),
                f"results written by trackcmp {res['trackcmp_version']} on {res['created_utc']}",
            ],
        )]
    for note in res.get("notes", []):
        out.append(_Block("p", f"**Note:** {note}"))
    out += _training_blocks(res, names)
    out.append(_Block("enddetails"))
    return out



def _f1_blocks(res: dict, c: _Context) -> list[_Block]:
    """The F1 figure and table of each of the moving, dynamic and visible targets, and what they are."""
    from . import plots

    slug, fig_dir, headline, metrics0 = c.slug, c.fig_dir, c.headline, c.metrics0
    out: list[_Block] = []
    for target in [t for t in ("moving", "dynamic", "visible") if t in metrics0]:
        out += _f1_table(res, target, headline, plots.f1_vs_horizon(res, target), fig_dir / f"{slug}-f1-{target}.png")
    out.append(_Block("p", "F1 per frame averaged over windows (frames with no occupied cell in prediction and target left out); "
                      "'shown' averages the filtering frames, 0 is the last shown frame, +h the h-th blanked frame."
                      + (" Moving objects: the cells of objects that move, against the observed-free cells off the static "
                         "structure and off standing objects." if "moving" in metrics0 else "")
                      + (" Dynamic cells: visible cells off the static structure; all visible: every visible cell, walls included."
                         if "dynamic" in metrics0 else "")))
    return out


def _glance_blocks(res: dict, c: _Context) -> list[_Block]:
    """The section's first screen: the summary table (the headline F1 at +1, a middle and the last
    blanked frame, leader and ties marked), warnings on the learned trackers, the verdict, and one
    sentence per tracker on where it fails."""
    from .glance import LEADER, TIE, failure_sentences, glance_rows

    header, rows, target = glance_rows(res)
    level = int(100 * res["config"].get("confidence", 0.95))
    out = [_Block("h3", f"At a glance: F1 on the {TARGET_TITLES.get(target, target)}"),
           _Block("table", header=header, rows=rows),
           _Block("p", f"Mean F1 over {res['protocol']['windows']} windows with its {level}% bootstrap interval; {LEADER} the best "
                  f"at that horizon, {TIE} within the noise of it (their paired interval holds 0).")]
    if target != c.headline:
        out.append(_Block("p", f"(The headline, the {TARGET_TITLES.get(c.headline, c.headline)}, has no F1 at any blanked "
                          "frame here: no such cell to score.)"))
    for w in (res.get("self_training") or {}).get("warnings") or []:
        out.append(_Block("p", f"**Warning:** {w}"))
    groups = verdict_groups(res, target)
    if groups:
        out.append(_Block("p", f"**Verdict** on the {TARGET_TITLES.get(target, target)}: the leader at the first and the "
                          "last blanked frame, against the best of each other family."))
        out.append(_Block("list", items=["; ".join([head, *parts]) for head, parts in groups]))
    empty = predicts_nothing(res)
    if empty:
        out.append(_Block("p", f"**Predicts nothing:** {', '.join(empty)} predicted no occupied cell at any blanked frame; "
                          "it is shown in the tables but never ranked in the verdict."))
    fails = failure_sentences(res)
    if fails:
        out.append(_Block("p", "**Where each fails:**"))
        out.append(_Block("list", items=fails))
    return out


def _paired_blocks(res: dict, c: _Context) -> list[_Block]:
    """The paired differences of the headline F1 at the last blanked frame, every pair."""
    names, horizons, headline = c.names, c.horizons, c.headline
    out: list[_Block] = []
    paired = (res.get("paired_f1") or {}).get(headline)
    if paired and len(names) > 1:
        last = len(horizons) - 1
        rows = []
        for a in names:
            row = [a]
            for b in names:
                if a == b:
                    row.append("")
                    continue
                diff = paired_difference(paired, a, b, last)
                if diff is None:
                    row.append("–")
                    continue
                m, lo, hi = diff
                sure = np.isfinite(lo) and (lo > 0 or hi < 0)
                cell = f"{m:+.3f} [{lo:+.3f}, {hi:+.3f}]" if np.isfinite(lo) else f"{m:+.3f}"
                row.append(f"**{cell}**" if sure else cell)
            rows.append(row)
        out.append(_Block("p", f"Paired difference of {headline} F1 at +{int(horizons[last])} (row minus column) over the same windows, "
                          "with its bootstrap interval; **bold** where the interval excludes 0."))
        out.append(_Block("table", header=["F1 row - column"] + names, rows=rows))
    return out


def _precision_blocks(res: dict, c: _Context) -> list[_Block]:
    """Precision, recall and average precision on the headline cells."""
    from . import plots

    names, horizons, blank, slug, fig_dir, headline = c.names, c.horizons, c.blank, c.slug, c.fig_dir, c.headline
    out: list[_Block] = []
    out.append(_Block("h3", "Precision, recall and average precision"))
    out.append(_Block("image", text="average precision", path=_save(plots.metric_vs_horizon(res, "average_precision", "average precision", headline), fig_dir / f"{slug}-ap.png")))
    out.append(_Block("p", f"On the {TARGET_TITLES.get(headline, headline)}."))
    hdr = ["tracker"] + [f"P/R +{int(h)}" for h in horizons[blank]]
    rows = []
    for n in names:
        m = res["trackers"][n]["metrics"][headline]
        rows.append([n] + [f"{_fmt(m['precision_mean'][i], 2)}/{_fmt(m['recall_mean'][i], 2)}" for i in np.flatnonzero(blank)])
    out.append(_Block("table", header=hdr, rows=rows))
    hdr = ["tracker"] + [f"AP +{int(h)}" for h in horizons[blank]]
    rows = [[n] + [_fmt(res["trackers"][n]["metrics"][headline]["average_precision"][i]) for i in np.flatnonzero(blank)] for n in names]
    out.append(_Block("table", header=hdr, rows=rows))
    return out


def _truth_blocks(res: dict, c: _Context) -> list[_Block]:
    """Against the ground truth: occluded and footprint F1, per-class and hidden-object recall, the episodes."""
    from . import plots

    names, horizons, blank, slug, fig_dir = c.names, c.horizons, c.blank, c.slug, c.fig_dir
    metrics0, truth_kind = c.metrics0, c.truth_kind
    out: list[_Block] = []
    truth_targets = [t for t in ("occluded", "truth") if t in metrics0]
    if truth_targets:
        out.append(_Block("h3", "Against the ground truth"))
        for target in truth_targets:
            out.append(_Block("image", text=f"F1 {target}", path=_save(plots.f1_vs_horizon(res, target), fig_dir / f"{slug}-f1-{target}.png")))
        hdr = ["tracker", "target", "0"] + [f"+{int(h)}" for h in horizons[blank]] + ["Brier (blanked)"]
        rows = []
        for n in names:
            for target in truth_targets:
                m = res["trackers"][n]["metrics"][target]
                rows.append([n, target, _fmt(m["f1_mean"][int(np.flatnonzero(horizons == 0)[0])])] + [_fmt(m["f1_mean"][i]) for i in np.flatnonzero(blank)] + [_fmt(_mean(m["brier"], blank), 4)])
        out.append(_Block("table", header=hdr, rows=rows))
        if truth_kind == "visible-surface":
            out.append(_Block("p", "`occluded`: the visible-surface truth of the objects (the cells the sensor would see on each object "
                              "were no other object in the way) on the cells not visible in that frame's observation and off the static "
                              "structure, where only tracking through occlusion can be right: a perfect tracker reaches 1. `truth`: the full footprints on every cell "
                              "(secondary: building and car interiors no sensor sees cap it well below 1)."))
        else:
            out.append(_Block("p", "`truth`: every cell of the grid; `occluded`: only cells not visible in that frame's observation "
                              "(behind occluders or out of view), against full footprints, which no tracker can reach entirely."))
        surf = truth_kind == "visible-surface"
        for key, heading, fname, explain in (
            ("occlusion_recall_by_class", "Tracking through occlusion, per object class", "class-recall",
             ("Recall over blanked frames of objects' visible-surface cells that are not visible in that frame's observation; "
              "n = such cells.") if surf else
             ("Recall over blanked frames of the cells inside an object's footprint that are truly occupied but not visible "
              "in that frame's observation (this includes the unseen far side and interior of objects the sensor does see); n = such cells.")),
            ("hidden_object_recall_by_class", "Objects hidden entirely, per object class", "hidden-recall",
             ("Recall over blanked frames of the visible-surface cells of objects none of whose surface cells is visible in that frame: "
              "objects only a tracker that carried them through the occlusion can predict; n = such cells.") if surf else
             ("Recall over blanked frames of the footprint cells of objects of which no cell is visible in that frame's observation: "
              "objects only a tracker that carried them through the occlusion can predict; n = such cells.")),
        ):
            if key not in res["trackers"][names[0]]:
                continue
            fig = plots.class_recall(res, key, heading.lower() + " (blanked frames)")
            if fig is None:
                continue
            out.append(_Block("h3", heading))
            out.append(_Block("image", text=heading, path=_save(fig, fig_dir / f"{slug}-{fname}.png")))
            classes = plots.shown_categories(res, key)  # no column for a class with nothing to score
            hdr = ["tracker"] + [f"{c} (n={res['trackers'][names[0]][key][c]['occluded_cells_blanked']})" for c in classes]
            rows = [[n] + [_fmt(res["trackers"][n][key][c]["recall_blanked"]) for c in classes] for n in names]
            out.append(_Block("table", header=hdr, rows=rows))
            out.append(_Block("p", explain))
        eps = {n: res["trackers"][n].get("hidden_episodes") for n in names}
        e0 = eps[names[0]]
        if e0 and e0["all"]["episodes"]:
            out.append(_Block("h3", "Hidden-object episodes: tracking through occlusion"))
            bins = [b for b in e0["by_duration"] if e0["by_duration"][b]["episodes"]]  # empty bins and classes left out
            ep_classes = [c for c in e0["by_class"] if e0["by_class"][c]["episodes"]]
            hdr = ["tracker", "all"] + [f"{b} frames (n={e0['by_duration'][b]['episodes']})" for b in bins] \
                + [f"{c} (n={e0['by_class'][c]['episodes']})" for c in ep_classes]

            def cell(d):
                return "–" if not d or d["recall"] is None else f"{d['recall']:.3f} ({d['near']:.2f})"

            rows = [[n, cell(eps[n]["all"])] + [cell(eps[n]["by_duration"][b]) for b in bins]
                    + [cell(eps[n]["by_class"].get(c)) for c in ep_classes] for n in names]
            out.append(_Block("table", header=hdr, rows=rows))
            out.append(_Block("p", f"An episode: an object the sensor saw becomes wholly invisible (none of its visible-surface cells "
                              f"observed) for k frames in a row ({res.get('episodes_found', '?')} in the sequence). Scored in each window "
                              "whose shown frames include the frame before it and its first hidden frame, over its frames in the window: "
                              f"mean over episodes of the recall of its visible-surface cells, and in brackets the share of its frames with "
                              f"a cell predicted occupied within {e0['near_m']:g} m of them; by duration k and by class."))
    return out


def _speed_blocks(res: dict, c: _Context) -> list[_Block]:
    """What moves, by speed: the recall of objects' visible cells by ground speed."""
    from . import plots

    names, horizons, blank, slug, fig_dir = c.names, c.horizons, c.blank, c.slug, c.fig_dir
    out: list[_Block] = []
    speed = {n: res["trackers"][n].get("visible_recall_by_speed") for n in names}
    s0 = speed[names[0]]
    if s0 and all(speed.values()):
        bins = [b for b in s0 if s0[b]["visible_cells_blanked"] > 0]
        last = int(np.flatnonzero(blank)[-1]) if blank.any() else None
        if bins and last is not None:
            h_last = int(horizons[last])
            out.append(_Block("h3", "What moves, by speed"))
            fig = plots.class_recall(res, "visible_recall_by_speed", "recall of objects' visible cells, by ground speed (blanked frames)",
                                     ylabel="recall of visible object cells")
            if fig is not None:
                out.append(_Block("image", text="recall by speed", path=_save(fig, fig_dir / f"{slug}-speed-recall.png")))

            def rec(n, b):
                d = speed[n][b]
                r = d["recall"][last] if d["visible_cells"][last] else None
                return f"{_fmt(d['recall_blanked'])} ({_fmt(r)})"

            hdr = ["tracker"] + [f"{b} (n={s0[b]['visible_cells_blanked']}; {s0[b]['visible_cells'][last]} at +{h_last})" for b in bins]
            out.append(_Block("table", header=hdr, rows=[[n] + [rec(n, b) for b in bins] for n in names]))
            out.append(_Block("p", "Recall of the cells of objects that lie in the scored visible space off the static structure, by "
                              f"the object's ground speed: over all blanked frames, and in brackets at +{h_last}; n = such cells. "
                              "Standing objects need only be kept; the faster an object, the further a tracker must carry it."))
    return out


def _calibration_blocks(res: dict, c: _Context) -> list[_Block]:
    """The reliability diagram and the Brier score of the truth target (or the headline)."""
    from . import plots

    names, blank, slug, fig_dir = c.names, c.blank, c.slug, c.fig_dir
    headline, metrics0, truth_kind = c.headline, c.metrics0, c.truth_kind
    out: list[_Block] = []
    out.append(_Block("h3", "Calibration"))
    cal_target = "occluded" if "occluded" in metrics0 and truth_kind == "visible-surface" else ("truth" if "truth" in metrics0 else headline)
    out.append(_Block("image", text="reliability", path=_save(plots.reliability(res, cal_target), fig_dir / f"{slug}-reliability.png")))
    rows = [[n, _fmt(_mean(res["trackers"][n]["metrics"][cal_target]["brier"], blank), 4), _fmt(res["trackers"][n]["metrics"][cal_target]["reliability"]["expected_calibration_error"], 4)] for n in names]
    out.append(_Block("table", header=["tracker", f"Brier ({cal_target}, blanked)", "expected calibration error"], rows=rows))
    return out


def _odometry_blocks(res: dict, c: _Context) -> list[_Block]:
    """The odometry figure and its errors, where the results hold them."""
    from . import plots

    slug, fig_dir = c.slug, c.fig_dir
    out: list[_Block] = []
    if res.get("odometry"):
        fig = plots.odometry(res["odometry"])
        if fig is not None:
            out.append(_Block("h3", "Odometry"))
            out.append(_Block("image", text="odometry", path=_save(fig, fig_dir / f"{slug}-odometry.png")))
            errs = res["odometry"].get("errors") or {}
            if errs:
                out.append(_Block("table", header=["metric", "value"], rows=[[k, _fmt(v, 4) if isinstance(v, (int, float)) else str(v)] for k, v in errs.items()]))
    return out


def _examples_blocks(res: dict, c: _Context) -> list[_Block]:
    """The qualitative strips and the animated window."""
    from . import plots

    slug, fig_dir, gif = c.slug, c.fig_dir, c.gif
    out: list[_Block] = []
    ex = load_examples(res)
    if ex is not None and len(ex.get("window_start", [])):
        out.append(_Block("h3", "Qualitative examples"))
        for e in range(len(ex["window_start"])):
            out.append(_Block("image", text=f"example window {e}", path=_save(plots.strip(res, ex, e, res["config"]["threshold"]), fig_dir / f"{slug}-strip-{e}.png")))
        if gif:
            import importlib.util

            if importlib.util.find_spec("PIL") is None:  # matplotlib's PillowWriter needs pillow
                out.append(_Block("p", "The animated window was skipped: the pillow package is not installed."))
            else:
                p = plots.window_gif(res, ex, fig_dir / f"{slug}-window.gif", 0, res["config"]["threshold"])
                out.append(_Block("image", text="animated example window", path=p))
    else:
        out.append(_Block("p", "No example windows were saved with these results (no qualitative figures)."))
    return out


def _timing_blocks(res: dict, c: _Context) -> list[_Block]:
    """Per-tracker timing and the evaluation's wall time."""
    names = c.names
    out: list[_Block] = []
    out.append(_Block("h3", "Timing"))
    rows = []
    for n in names:
        t = res["trackers"][n]["timing"]
        rows.append([n, _fmt(t["ms_per_step"], 3), _fmt(t["tracker_seconds"], 2), _fmt(t["scoring_seconds"], 2)])
    out.append(_Block("table", header=["tracker", "ms per step", "tracker s", "scoring s"], rows=rows))
    tm = res["timing"]
    out.append(_Block("p", f"evaluation wall time {tm['wall_seconds']:.1f} s (reading {tm['read_seconds']:.1f} s, preparing targets {tm['prepare_seconds']:.1f} s"
                      + (f", static structure and episodes {tm['background_seconds']:.1f} s" if "background_seconds" in tm else "") + ")."))
    return out




def _frames(n) -> str:
    return "?" if n is None else f"{int(n):,}"


def _training_blocks(res: dict, names: list[str]) -> list[_Block]:
    """A table of how much each learned tracker was trained, and whether its run converged."""
    learned = [n for n in names if isinstance(res["trackers"][n].get("training"), dict)]
    if not learned:
        return []
    rows = []
    for n in learned:
        t = res["trackers"][n]["training"]
        frames = _frames(t.get("frames_seen"))
        if t.get("init"):
            frames += f" (after {_frames(t['init_frames_seen'])} of `{t['init']}`)" if t.get("init_frames_seen") else f" (fine-tuned from `{t['init']}`)"
        step, run_steps = t.get("step"), t.get("run_steps")
        steps = "?" if step is None else (f"{step} of {run_steps}" if run_steps not in (None, step) else f"{step}")
        conv = {True: "yes", False: "no", None: "not recorded"}[t.get("converged")]
        if t.get("convergence"):
            conv += f" ({t['convergence']})"
        rows.append([n, f"{t.get('architecture')}{' + STM' if t.get('stm') else ''}", t.get("trained_on") or "?", frames, steps, conv])
    return [
        _Block("h3", "Training of the learned trackers"),
        _Block("table", header=["tracker", "architecture", "trained on", "training frames", "model's step (of the run's)", "run converged"], rows=rows),
        _Block("p", "Training frames: windows x frames per window up to the model's step (the checkpoint kept is the run's best on its "
                    "validation data). Converged: validation F1 at the last blanked frame gained under 0.005 over the last 20 % "
                    "of the run's steps (`deeptracking.runcontrol.convergence`); checkpoints exported before this was recorded carry "
                    "the verdict at their own step."),
    ]


def _overview(docs: list[dict], labels: list[str]) -> list[_Block]:
    """One table over every results file: the moving-object F1 (where the truth knows velocities) and the
    dynamic-cell F1 at the first and last blanked frame, with all-visible and occluded F1 beside them."""
    rows = []
    with_moving = any("moving" in t["metrics"] for d in docs for t in d["trackers"].values())
    for lab, d in zip(labels, docs):
        for n, t in d["trackers"].items():
            m = t["metrics"]["visible"]
            dyn = t["metrics"].get("dynamic")
            mov = t["metrics"].get("moving")
            h = np.asarray(m["horizon"])
            first, last = int(np.flatnonzero(h == 1)[0]), len(h) - 1
            occl = t["metrics"].get("occluded")
            lead = [_fmt(mov["f1_mean"][first]) if mov else "–", _fmt(mov["f1_mean"][last]) if mov else "–"] if with_moving else []
            rows.append([lab, n + (" (predicts nothing)" if t.get("predicts_nothing") else ""), t.get("family", "custom"), *lead,
                         _fmt(dyn["f1_mean"][first]) if dyn else "–",
                         _fmt(dyn["f1_mean"][last]) if dyn else "–", _fmt(m["f1_mean"][first]), _fmt(m["f1_mean"][last]),
                         f"+{int(h[last])}", _fmt(occl["f1_mean"][last]) if occl else "–"])
    from .glance import LEADER, TIE, pooled_rows

    header, pooled = pooled_rows(docs, labels)
    return [
        _Block("h2", "Overview"),
        _Block("table", header=header, rows=pooled),
        _Block("p", f"Each results file's headline F1 with its interval ({LEADER} the best at that horizon, {TIE} within the noise "
                    "of it), then `pooled`: each tracker's mean over the files, weighted by their windows."),
        _Block("details", "Every target at +1 and the last blanked frame"),
        _Block("table", header=["results", "tracker", "family", *(["moving F1 +1", "moving F1 last"] if with_moving else []),
                                "dynamic F1 +1", "dynamic F1 last", "all visible F1 +1",
                                "all visible F1 last", "last horizon", "occluded F1 last"], rows=rows),
        _Block("enddetails"),
    ]


def _markdown(title: str, blocks: list[_Block], root: Path) -> str:
    lines = [f"# {title}", ""]
    for b in blocks:
        if b.kind == "h2":
            lines += [f"## {b.text}", ""]
        elif b.kind == "h3":
            lines += [f"### {b.text}", ""]
        elif b.kind == "p":
            lines += [b.text, ""]
        elif b.kind == "list":
            lines += [f"- {i}" for i in b.items] + [""]
        elif b.kind == "table":
            lines.append("| " + " | ".join(b.header) + " |")
            lines.append("|" + "|".join("---" for _ in b.header) + "|")
            lines += ["| " + " | ".join(r) + " |" for r in b.rows]
            lines.append("")
        elif b.kind == "details":
            lines += [f"<details><summary>{html.escape(b.text)}</summary>", ""]
        elif b.kind == "enddetails":
            lines += ["</details>", ""]
        elif b.kind == "image":
            lines += [f"![{b.text}]({b.path.relative_to(root).as_posix()})", ""]
    return "\n".join(lines)


def _inline_md(text: str) -> str:
    """The little Markdown used in paragraphs (`code`, **bold**) as HTML."""
    import re

    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)


def _html(title: str, blocks: list[_Block], link_root: Path | None = None) -> str:
    """The page; figures embedded as base64, or, with ``link_root`` (the report's folder), linked by their
    path relative to it."""
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;margin:0.6em 0;font-size:0.85em;display:block;max-width:100%;overflow-x:auto}td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}"
        "td:first-child,th:first-child{text-align:left}th{background:#f2f2f2}img{max-width:100%;display:block;margin:0.6em 0}"
        "code{background:#f4f4f4;padding:0 3px}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for b in blocks:
        if b.kind in ("h2", "h3"):
            parts.append(f"<{b.kind}>{html.escape(b.text)}</{b.kind}>")
        elif b.kind == "p":
            parts.append(f"<p>{_inline_md(b.text)}</p>")
        elif b.kind == "list":
            parts.append("<ul>" + "".join(f"<li>{_inline_md(i)}</li>" for i in b.items) + "</ul>")
        elif b.kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in b.header)
            body = "".join("<tr>" + "".join(f"<td>{_inline_md(c)}</td>" for c in r) + "</tr>" for r in b.rows)
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif b.kind == "details":
            parts.append(f"<details><summary>{html.escape(b.text)}</summary>")
        elif b.kind == "enddetails":
            parts.append("</details>")
        elif b.kind == "image":
            if link_root is not None:
                src = html.escape(b.path.relative_to(link_root).as_posix())
            else:
                mime = "image/gif" if b.path.suffix == ".gif" else "image/png"
                src = f"data:{mime};base64,{base64.b64encode(b.path.read_bytes()).decode()}"
            parts.append(f"<img alt='{html.escape(b.text)}' src='{src}'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _sequence_label(doc: dict) -> str:
    """The heading of a results file's section: the name its writer gave the data (``sequence_name``,
    e.g. the recording a cached, hash-keyed conversion came from), else the sequence's (``NAME`` of
    ``NAME.tcseq``)."""
    if isinstance(doc.get("sequence_name"), str) and doc["sequence_name"]:
        return doc["sequence_name"]
    name = Path(str(doc["sequence"].get("path", "sequence"))).name
    return name[: -len(".tcseq")] if name.endswith(".tcseq") else name


def write_report(results_paths, out_dir, *, title: str | None = None, gif: bool = True,
                 embed_figures: bool = True) -> dict[str, Path]:
    """Render one report from one or more results files; returns the paths written.

    ``embed_figures``: the HTML holds its figures (base64), or else links ``figures/`` beside it.

    Raises FileNotFoundError / ResultsFormatError naming a missing or unreadable results file
    before anything is written.
    """
    _checked_results([Path(p) for p in results_paths])  # all checked before writing anything
    out = Path(out_dir)
    # Built whole beside ``out`` and swapped in only when complete: a failed report leaves the old
    # one (or nothing, not an empty figures/) behind.
    with staged_report(out) as stage:
        return render_report(results_paths, out, stage, title=title, gif=gif, embed_figures=embed_figures)


@contextmanager
def staged_report(out_dir) -> Iterator[Path]:
    """Yield the folder to render a new report of ``out_dir`` into (:func:`render_report`, and
    compare's results files beside it); when the block succeeds the new report replaces the old
    one whole, the user's files in ``out_dir`` (those the earlier report did not write, in
    ``figures/`` too) kept: a reader, or a run killed at any instant, finds the complete old report
    or the complete new one (:func:`trackcmp.swap.swapped_folder`).  Where the folder cannot be
    swapped whole (a link, a mount point, a parent that is not writable, ...) the report's entries
    are moved in one by one, figures first and report.md last (:func:`trackcmp.outputs.staged_files`)."""
    from . import swap
    from .atomic import _remove
    from .outputs import move_entries, staged_files

    out = Path(out_dir)
    try:
        swap.check_swappable(out)
    except swap.CannotSwap:
        with staged_files(out, last="report.md") as stage:
            yield stage
            _carry_users_figures(out, stage / "figures")
        return
    build = None
    try:
        with swap.swapped_folder(out, _old_report_entries) as build:
            yield build
    except swap.CannotSwap:  # a user entry that cannot be carried: the complete report moved entry by entry
        try:
            (build / swap.MARKER).unlink()
            _carry_users_figures(out, build / "figures")
            move_entries(build, out, last="report.md")
        finally:
            _remove(build)


def _old_report_entries(old: Path):
    """The paths of the report folder ``old`` that its report wrote and a new one replaces: the
    figures its report.md shows (its report.md, report.html and results files are those the new
    report writes again)."""
    ours = {f"figures/{name}" for name in report_figures(old)}
    return ours.__contains__


def render_report(results_paths, out_dir, stage, *, shown_as=None, title: str | None = None, gif: bool = True,
                  embed_figures: bool = True) -> dict[str, Path]:
    """Render the report of ``results_paths`` into ``stage``, the new folder of ``out_dir``
    (:func:`staged_report`), and return the paths it will have in ``out_dir``.

    ``shown_as``: the paths the report names the results files by (default ``results_paths``), for
    results written into the same stage and moved with the report (``compare``).  The files a user
    put in ``out_dir`` and its ``figures/`` (those the earlier report's ``report.md`` does not show)
    are carried into the new folder by :func:`staged_report`: only the earlier report's own figures
    are ever removed.
    """
    paths = [Path(p) for p in results_paths]
    docs = _checked_results(paths)
    out, stage = Path(out_dir), Path(stage)
    _write_into(stage, [Path(p) for p in shown_as] if shown_as else paths, docs, title, gif, embed_figures)
    return {"markdown": out / "report.md", "html": out / "report.html", "figures": out / "figures"}


def _checked_results(paths: list[Path]) -> list[dict]:
    if not paths:
        raise ValueError("no results files given")
    docs = [load_results(p) for p in paths]
    for p, d in zip(paths, docs):
        check_results(d, p)
    return docs


def report_figures(report_dir) -> set[str]:
    """The figures an earlier report in ``report_dir`` wrote: the ``figures/NAME`` its report.md shows."""
    import re

    try:
        text = (Path(report_dir) / "report.md").read_text(errors="replace")
    except OSError:
        return set()
    return set(re.findall(r"\]\(figures/([^)/]+)\)", text))


def _carry_users_figures(out: Path, new_figures: Path) -> None:
    """Link (or copy) into ``new_figures`` each entry of ``out/figures`` that the earlier report did not write."""
    import os
    import shutil

    old = out / "figures"
    if not old.is_dir() or old.is_symlink():
        return
    ours = report_figures(out)
    new_figures.mkdir(parents=True, exist_ok=True)
    for entry in old.iterdir():
        target = new_figures / entry.name
        if entry.name in ours or target.exists() or target.is_symlink():
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.copytree(entry, target, symlinks=True)
        elif entry.is_symlink():
            os.symlink(os.readlink(entry), target)
        else:
            try:
                os.link(entry, target)  # the same bytes, no copy (one file system)
            except OSError:
                shutil.copy2(entry, target)


def _write_into(out: Path, paths: list[Path], docs: list[dict], title: str | None, gif: bool, embed_figures: bool = True) -> None:
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    names = [_sequence_label(d) for d in docs]
    labels = list(names)
    for i, p in enumerate(paths):
        if names.count(names[i]) > 1:  # the same sequence twice (e.g. two egomotions): name the results file too
            run = p.parent.resolve().name if p.stem == "results" else p.stem
            labels[i] = f"{names[i]} ({run})"
    for i in range(len(labels)):
        if labels.count(labels[i]) > 1:
            labels[i] = f"{labels[i]}-{i}"
    blocks: list[_Block] = []
    if len(docs) > 1:
        blocks += _overview(docs, labels)
    for lab, d in zip(labels, docs):
        blocks += _section(d, lab, fig_dir, gif)
    title = title or "trackcmp comparison report"
    stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    made = f"Generated by trackcmp {__version__} on {stamp} from: " + ", ".join(f"`{p}`" for p in paths) + "."
    blocks.append(_Block("p", made))  # last: the first screen is the answer, not where it came from
    md = out / "report.md"
    page = out / "report.html"
    # ... and once, unseen, right under the title, where outputs.py looks for it (a report it may replace)
    text = _markdown(title, blocks, out).replace("\n", f"\n<!-- {made.replace('--', '- -')} -->\n", 1)
    # A path that is not UTF-8 (an --out of Latin-1 bytes) is shown with a replacement character: the
    # report names paths for a reader; it must not fail over one after the evaluation is done.
    atomic.write_text(md, text, errors="replace")
    atomic.write_text(page, _html(title, blocks, None if embed_figures else out), errors="replace")
