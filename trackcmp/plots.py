"""Figures of evaluation results (matplotlib, Agg backend: no display needed).

Every function returns a matplotlib Figure (or writes a GIF) from a loaded results document and its
example arrays (see :mod:`trackcmp.evaluation.results`); :mod:`trackcmp.report` saves and embeds them.

Qualitative strips colour each cell as the paper does against the *visible* observation of that
frame: true positive green, false positive blue, false negative red, true negative white; cells the
sensor did not see are grey.  Where the sequence has ground truth, unseen cells of objects are
gold when the tracker predicts them occupied (an object tracked through occlusion) and pale
blue-grey when it does not.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLOURS = {
    "tn": (1.0, 1.0, 1.0),
    "unseen": (0.86, 0.86, 0.86),
    "tp": (0.10, 0.65, 0.15),
    "fp": (0.15, 0.35, 0.90),
    "fn": (0.90, 0.15, 0.10),
    "occluded_tracked": (1.0, 0.78, 0.0),
    "occluded_missed": (0.62, 0.62, 0.70),
    "unseen_predicted": (0.70, 0.85, 0.70),
    "observed_occupied": (0.0, 0.0, 0.0),
}
TARGET_TITLES = {
    "moving": "F1 on the moving objects (their cells against observed-free cells off static structure and standing objects)",
    "dynamic": "F1 on dynamic cells (visible, not static structure) of the observed future frame",
    "visible": "F1 on all visible cells of the observed future frame",
    "truth": "F1 against the full-footprint truth (whole grid)",
    "occluded": "F1 against the truth on occluded cells only",
}


#: The strips' panel size, pixels on its longer side.
STRIP_PANEL_PX = 320


def visible_region(grids: np.ndarray, margin: int = 2) -> tuple[slice, slice]:
    """Rows and columns of the cells the sensor saw in any frame of a window (grids (L, 2, rows, cols)),
    grown by ``margin`` cells: the strips crop to it so that unseen space does not shrink the view."""
    seen = np.asarray(grids)[:, 0].any(axis=0)
    if not seen.any():
        return slice(None), slice(None)
    r = np.flatnonzero(seen.any(axis=1))
    c = np.flatnonzero(seen.any(axis=0))
    H, W = seen.shape
    return slice(max(int(r[0]) - margin, 0), min(int(r[-1]) + margin + 1, H)), slice(max(int(c[0]) - margin, 0), min(int(c[-1]) + margin + 1, W))


def moving_region(grids: np.ndarray, truth=None, labels=None, margin: int = 4, min_cells: int = 30) -> tuple[slice, slice]:
    """Rows and columns around what moves in a window (grids (L, 2, rows, cols)), for the strips to zoom
    on: the cells that objects cover in some of its frames but not all (``labels`` >= 0, else ``truth``;
    a standing object covers the same cells throughout), else the cells observed occupied in under half
    the frames that see them (walls are occupied in most); grown by
    ``margin`` cells and to at least ``min_cells`` a side, inside :func:`visible_region`.  The visible
    region itself where nothing moves."""
    g = np.asarray(grids)
    rs, cs = visible_region(g)
    obj = (np.asarray(labels) >= 0) if labels is not None else ((np.asarray(truth) > 0) if truth is not None else None)
    if obj is not None and (obj.any(axis=0) & ~obj.all(axis=0)).any():
        m = obj.any(axis=0) & ~obj.all(axis=0)  # object cells in some frames, not all: an object that moves
    else:
        seen, occ = (g[:, 0] > 0).sum(axis=0), (g[:, 1] > 0).sum(axis=0)
        m = (occ > 0) & (occ < 0.5 * seen)
    inside = np.zeros_like(m)
    inside[rs, cs] = m[rs, cs]
    if not inside.any():
        return rs, cs
    bounds = []
    for axis, sl in ((1, rs), (0, cs)):
        idx = np.flatnonzero(inside.any(axis=axis))
        lo, hi = int(idx[0]) - margin, int(idx[-1]) + margin + 1
        grow = max(0, min_cells - (hi - lo))
        lo, hi = lo - grow // 2, hi + grow - grow // 2
        start, stop = sl.start or 0, sl.stop if sl.stop is not None else m.shape[1 - axis]
        if lo < start:
            lo, hi = start, min(stop, hi + start - lo)
        if hi > stop:
            lo, hi = max(start, lo - (hi - stop)), stop
        bounds.append(slice(lo, hi))
    return bounds[0], bounds[1]


def _series(results: dict, target: str, key: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    m = results["trackers"][name]["metrics"][target]
    h = np.asarray(m["horizon"])
    v = np.array([np.nan if x is None else x for x in m[key]], dtype=float)
    return h, v


#: The colour (a tab20 index) of the trackers every report meets; any other tracker takes one of the
#: remaining colours by a hash of its name, so that a tracker keeps its colour in every report
#: whatever else is compared.
FIXED_COLOURS = {"kalman": 0, "kalman-imm": 1, "dogma": 2, "persistence": 14, "static": 15,
                 "worlds_gru3dilconv_48": 6, "drives_stm_gru3dilconv_48": 8, "drives_baselinedt_gru3dilconv_48": 9}
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def tracker_style(name: str) -> tuple[tuple, str]:
    """(colour, marker) of a tracker, the same in every figure of every report: fixed for the usual
    trackers (:data:`FIXED_COLOURS`), else chosen by a stable hash of the name (not by its place in
    the report, which moves when the set of trackers changes)."""
    import zlib

    cmap = plt.get_cmap("tab20")
    h = zlib.crc32(name.encode())
    if name in FIXED_COLOURS:
        idx = FIXED_COLOURS[name]
    else:
        free = [i for i in range(20) if i not in FIXED_COLOURS.values()]
        idx = free[h % len(free)]
    return cmap(idx), MARKERS[(h // 7) % len(MARKERS)]


def _tracker_colours(names: list[str]) -> dict[str, tuple]:
    return {n: tracker_style(n)[0] for n in names}


def _title(ax, text: str, width: int = 64) -> None:
    """A title wrapped to the axes: with the legend outside, the axes are narrower than the figure, and a long
    one-line title centred over them runs off the figure's left edge."""
    import textwrap

    ax.set_title(textwrap.fill(text, width), fontsize=10)


def _legend_outside(ax, fontsize: int = 8, title: str | None = None) -> None:
    """The legend to the right of the axes, so that it never covers a curve."""
    ax.legend(fontsize=fontsize, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False, title=title)


def _zoomed_ylim(ax, values, top: float = 1.02) -> None:
    """The y axis from just below 0 (a line at 0 stays visible above the axis) to a little above the
    largest value, at most ``top``: curves that all lie in 0-0.3 fill the plot."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    hi = float(v.max()) if v.size else 1.0
    ax.set_ylim(-0.02, min(top, max(0.1, np.ceil((hi + 0.03) * 20) / 20)))


def f1_vs_horizon(results: dict, target: str = "visible", include_shown: bool = False):
    """F1 per horizon for every tracker with its bootstrap band (the paper's Figures 3 and 5)."""
    names = list(results["trackers"])
    colours = _tracker_colours(names)
    proto = results["protocol"]
    fig, ax = plt.subplots(figsize=(8.6, 4.2), dpi=110)
    period = 1.0 / float(results["sequence"]["frame_rate_hz"])
    series = {n: [_series(results, target, k, n) for k in ("f1_mean", "f1_ci_low", "f1_ci_high")] for n in names}
    h = series[names[0]][0][0]
    blanked = np.concatenate([v[h >= 1] for n in names for _, v in (series[n][0], series[n][2])])
    at0 = np.concatenate([v[h == 0] for n in names for _, v in (series[n][0], series[n][2])])
    fin = blanked[np.isfinite(blanked)]
    # Zoomed to the blanked frames: where the last shown frame (F1 near 1) would squash them, it is left out.
    start = 1 if not include_shown and fin.size and np.nanmax(at0, initial=0) > max(1.6 * fin.max(), fin.max() + 0.2) else 0
    for n in names:
        (_, f1), (_, lo), (_, hi) = series[n]
        keep = h >= (-(proto["shown"] - 1) if include_shown else start)
        ax.plot(h[keep], f1[keep], marker=tracker_style(n)[1], ms=3.5, lw=1.6, color=colours[n], label=n)
        ax.fill_between(h[keep], lo[keep], hi[keep], color=colours[n], alpha=0.18, lw=0)
    if start == 0:
        ax.axvline(0.5, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel(f"frames ahead (blanked input; 1 frame = {period:.3g} s; "
                  + ("0 = last shown frame)" if start == 0 else "the last shown frame, F1 near 1, is in the table)"))
    ax.set_ylabel("F1 at 0.5")
    _zoomed_ylim(ax, np.concatenate([blanked] + ([at0] if start == 0 else [])))
    _title(ax, TARGET_TITLES.get(target, target))
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    fig.tight_layout()
    return fig


def metric_vs_horizon(results: dict, key: str, label: str, target: str = "visible"):
    """Any per-horizon summary (average precision, Brier, precision, recall) over the blanked frames."""
    names = list(results["trackers"])
    colours = _tracker_colours(names)
    fig, ax = plt.subplots(figsize=(8.6, 3.6), dpi=110)
    for n in names:
        h, v = _series(results, target, key, n)
        keep = h >= 0
        ax.plot(h[keep], v[keep], marker=tracker_style(n)[1], ms=3.5, lw=1.5, color=colours[n], label=n)
    ax.set_xlabel("frames ahead (0 = last shown frame)")
    ax.set_ylabel(label)
    ax.set_title(f"{label} ({target} target)", fontsize=10)
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    fig.tight_layout()
    return fig


def reliability(results: dict, target: str):
    """Reliability curves over the blanked frames: observed frequency against mean predicted probability."""
    names = list(results["trackers"])
    colours = _tracker_colours(names)
    fig, ax = plt.subplots(figsize=(7.4, 4.4), dpi=110)
    ax.plot([0, 1], [0, 1], color="0.5", lw=0.8, ls="--", label="perfectly calibrated")
    for n in names:
        r = results["trackers"][n]["metrics"][target]["reliability"]
        x = np.array([np.nan if v is None else v for v in r["mean_predicted"]], float)
        y = np.array([np.nan if v is None else v for v in r["observed_frequency"]], float)
        ok = np.isfinite(x) & np.isfinite(y)
        ece = r.get("expected_calibration_error")
        ax.plot(x[ok], y[ok], marker=tracker_style(n)[1], ms=3.5, color=colours[n], label=f"{n} (ECE {ece:.3f})" if ece is not None else n)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("mean predicted probability")
    ax.set_ylabel("observed frequency of occupancy")
    ax.set_title(f"calibration over blanked frames ({target})", fontsize=10)
    _legend_outside(ax, fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def shown_categories(results: dict, key: str, bars: bool = False) -> list[str]:
    """The categories (classes, speed bins) of ``key`` worth a column: those with cells to score (n > 0)
    where some tracker has a recall, so that a class the data lacks ("static (n=0)") is left out; with
    ``bars``, those worth a bar group: some tracker's recall above 0 (a group with no bar at all is
    named in the figure's axis label instead)."""
    names = [n for n in results["trackers"] if key in results["trackers"][n]]
    if not names:
        return []
    first = results["trackers"][names[0]][key]
    cells = next((k for k in next(iter(first.values()), {}) if k.endswith("_cells_blanked")), None)

    def recalls(c):
        return [results["trackers"][n][key].get(c, {}).get("recall_blanked") for n in names]

    return [c for c in first if cells and (first[c].get(cells) or 0) > 0
            and any(r is not None and (r > 0 or not bars) for r in recalls(c))]


def class_recall(results: dict, key: str = "occlusion_recall_by_class", title: str = "tracking through occlusion, per class (blanked frames)",
                 ylabel: str = "recall of occluded object cells"):
    """Recall of object cells per label over the blanked frames, one bar group per label.

    key: ``occlusion_recall_by_class`` (every unseen object cell), ``hidden_object_recall_by_class``
    (cells of objects entirely unseen in that frame) or ``visible_recall_by_speed`` (object cells in
    the visible space, by the object's speed).
    """
    names = [n for n in results["trackers"] if key in results["trackers"][n]]
    if not names:
        return None
    first = results["trackers"][names[0]][key]
    cells = next((k for k in next(iter(first.values()), {}) if k.endswith("_cells_blanked")), None)
    classes = shown_categories(results, key, bars=True)
    if not classes:
        return None
    barless = [c for c in shown_categories(results, key) if c not in classes]
    colours = _tracker_colours(list(results["trackers"]))
    fig, ax = plt.subplots(figsize=(8.6, 3.6), dpi=110)
    width = 0.8 / len(names)
    for i, n in enumerate(names):
        rec = results["trackers"][n][key]
        vals = [rec[c]["recall_blanked"] if rec[c]["recall_blanked"] is not None else 0.0 for c in classes]
        ax.bar(np.arange(len(classes)) + i * width - 0.4 + width / 2, vals, width, color=colours[n], label=n)
    ax.set_xticks(np.arange(len(classes)), [f"{c}\nn={first[c][cells]:,}" for c in classes])
    if barless:
        ax.set_xlabel("recall 0 for every tracker, not drawn: " + ", ".join(f"{c} (n={first[c][cells]:,})" for c in barless), fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_ylabel(ylabel)
    _title(ax, title)
    _legend_outside(ax, fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def odometry(section: dict):
    """Trajectory (estimated against reference) and its error, from a results ``odometry`` section.

    Expected keys: ``estimated`` (N, 2 or 3) positions, optionally ``reference`` (N, 2 or 3),
    ``error`` (N,) metres or ``errors`` {name: value}, ``label``.
    """
    est = np.asarray(section.get("estimated", section.get("trajectory", [])), float)
    if est.ndim != 2 or est.shape[0] < 2:
        return None
    ref = np.asarray(section["reference"], float) if section.get("reference") is not None else None
    err = np.asarray(section["error"], float) if section.get("error") is not None else None
    if err is None and ref is not None and ref.shape[:1] == est.shape[:1]:
        err = np.hypot(est[:, 0] - ref[:, 0], est[:, 1] - ref[:, 1])
    fig, axes = plt.subplots(1, 2 if err is not None else 1, figsize=(9.0 if err is not None else 5.0, 4.0), dpi=110, squeeze=False)
    ax = axes[0, 0]
    if ref is not None:
        ax.plot(ref[:, 0], ref[:, 1], color="0.3", lw=1.5, label="reference")
    ax.plot(est[:, 0], est[:, 1], color="tab:orange", lw=1.2, label=section.get("label", "estimated"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("trajectory", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if err is not None:
        ax = axes[0, 1]
        frames = np.asarray(section.get("frames", np.arange(len(err))))
        ax.plot(frames if len(frames) == len(err) else np.arange(len(err)), err, color="tab:red", lw=1.0)
        ax.set_xlabel("frame")
        ax.set_ylabel("position error (m)")
        ax.set_title("error against the reference", fontsize=10)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def colour_cells(prediction, observation, score_mask, threshold=0.5, truth=None, labels=None) -> np.ndarray:
    """(rows, cols, 3) RGB image of one frame's prediction against its visible observation.

    observation: (2, rows, cols) visibility, occupancy of that frame; score_mask: the cells scored.
    """
    pred = np.asarray(prediction, float) >= threshold
    occ = observation[1] > 0
    m = np.asarray(score_mask, bool)
    img = np.empty(pred.shape + (3,))
    img[:] = COLOURS["unseen"]
    img[m & ~pred & ~occ] = COLOURS["tn"]
    img[m & pred & occ] = COLOURS["tp"]
    img[m & pred & ~occ] = COLOURS["fp"]
    img[m & ~pred & occ] = COLOURS["fn"]
    unseen = observation[0] == 0
    if truth is None:
        img[~m & pred] = COLOURS["unseen_predicted"]
    else:
        obj = (truth > 0) & unseen
        if labels is not None:
            obj &= labels >= 0
        img[obj & pred] = COLOURS["occluded_tracked"]
        img[obj & ~pred] = COLOURS["occluded_missed"]
    return img


def observation_image(observation) -> np.ndarray:
    img = np.empty(observation.shape[1:] + (3,))
    img[:] = COLOURS["unseen"]
    img[observation[0] > 0] = COLOURS["tn"]
    img[observation[1] > 0] = COLOURS["observed_occupied"]
    return img


def _strip_steps(horizons: np.ndarray, max_columns: int = 4) -> np.ndarray:
    """Steps shown in a strip: the last shown frame and the blanked ones, subsampled to the first, the
    last and evenly between (few columns, so that each panel is large enough to see a person in)."""
    shown = np.flatnonzero(horizons <= 0)[-1:]
    blank = np.flatnonzero(horizons >= 1)
    room = max_columns - len(shown)
    if len(blank) > room:
        blank = blank[np.unique(np.linspace(0, len(blank) - 1, room).round().astype(int))]
    return np.concatenate([shown, blank])


def strip(results: dict, examples: dict, example: int = 0, threshold: float = 0.5):
    """Qualitative strip of one example window: observation row, then one row per tracker."""
    names = [str(n) for n in examples["tracker_names"]]
    horizons = np.asarray(examples["horizon"])
    steps = _strip_steps(horizons)
    grids = examples["grids"][example]
    truth = examples["truth"][example] if "truth" in examples else None
    labels = examples["labels"][example] if "labels" in examples else None
    mask = examples["score_mask"][example]
    rows = 1 + len(names)
    rs, cs = moving_region(grids, truth, labels)  # zoomed on what moves, not the whole visible space
    h_cells, w_cells = observation_image(grids[0])[rs, cs].shape[:2]
    # Panels of STRIP_PANEL_PX (about 300 px) on the longer side, keeping the crop's aspect.
    panel = STRIP_PANEL_PX / 110
    panel_w, panel_h = (panel, panel * h_cells / max(w_cells, 1)) if w_cells >= h_cells else (panel * w_cells / h_cells, panel)
    fig, axes = plt.subplots(rows, len(steps), figsize=(panel_w * len(steps) + 1.8, panel_h * rows + 1.1), dpi=110, squeeze=False)
    for j, s in enumerate(steps):
        h = int(horizons[s])
        ax = axes[0, j]
        ax.imshow(observation_image(grids[s])[rs, cs], origin="lower", interpolation="nearest")
        ax.set_title("shown" if h <= 0 else f"+{h} blanked", fontsize=7, color="black" if h <= 0 else "darkred")
        for i, n in enumerate(names):
            pred = examples[f"pred_{i}"][example, s].astype(np.float32)
            axes[i + 1, j].imshow(
                colour_cells(pred, grids[s], mask[s], threshold, None if truth is None else truth[s], None if labels is None else labels[s])[rs, cs],
                origin="lower",
                interpolation="nearest",
            )
        for i in range(rows):
            a = axes[i, j]
            a.set_xticks([])
            a.set_yticks([])
            if h >= 1:
                for sp in a.spines.values():
                    sp.set_edgecolor("darkred")
                    sp.set_linewidth(1.6)
    axes[0, 0].set_ylabel("observed", fontsize=7)
    for i, n in enumerate(names):
        axes[i + 1, 0].set_ylabel(n, fontsize=7, rotation=0, ha="right", va="center")
    start = int(examples["window_start"][example])
    fig.suptitle(f"window from frame {start} (rows {rs.start}-{rs.stop - 1}, columns {cs.start}-{cs.stop - 1}: around what moves)", fontsize=8)
    from matplotlib.patches import Patch

    key = [("tp", "true positive"), ("fp", "false positive"), ("fn", "false negative"), ("tn", "free, predicted free"),
           ("unseen", "unseen"), ("observed_occupied", "observed occupied")]
    key += [("occluded_tracked", "unseen object cell, predicted"), ("occluded_missed", "unseen object cell, missed")] \
        if truth is not None else [("unseen_predicted", "unseen cell predicted occupied")]
    fig.legend(handles=[Patch(facecolor=COLOURS[k], edgecolor="0.4", label=t) for k, t in key], loc="lower center",
               ncol=4, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 0.96))
    return fig


def window_gif(results: dict, examples: dict, path, example: int = 0, threshold: float = 0.5, fps: float = 3.0) -> Path:
    """Animated GIF of one example window: observation and every tracker side by side, frame by frame."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    names = [str(n) for n in examples["tracker_names"]]
    horizons = np.asarray(examples["horizon"])
    grids = examples["grids"][example]
    truth = examples["truth"][example] if "truth" in examples else None
    labels = examples["labels"][example] if "labels" in examples else None
    mask = examples["score_mask"][example]
    cols = 1 + len(names)
    rs, cs = visible_region(grids)
    fig, axes = plt.subplots(1, cols, figsize=(1.7 * cols, 2.1), dpi=80, squeeze=False)
    axes = axes[0]
    ims = [axes[0].imshow(observation_image(grids[0])[rs, cs], origin="lower", interpolation="nearest")]
    axes[0].set_title("observed", fontsize=7)
    for i, n in enumerate(names):
        pred = examples[f"pred_{i}"][example, 0].astype(np.float32)
        ims.append(axes[i + 1].imshow(colour_cells(pred, grids[0], mask[0], threshold, None if truth is None else truth[0], None if labels is None else labels[0])[rs, cs], origin="lower", interpolation="nearest"))
        axes[i + 1].set_title(n, fontsize=7)
    for a in axes:
        a.set_xticks([])
        a.set_yticks([])
    label = fig.suptitle("", fontsize=8)

    def update(s):
        h = int(horizons[s])
        ims[0].set_data(observation_image(grids[s])[rs, cs])
        for i in range(len(names)):
            pred = examples[f"pred_{i}"][example, s].astype(np.float32)
            ims[i + 1].set_data(colour_cells(pred, grids[s], mask[s], threshold, None if truth is None else truth[s], None if labels is None else labels[s])[rs, cs])
        label.set_text("shown frame" if h <= 0 else f"input blanked: +{h} frames ahead")
        label.set_color("black" if h <= 0 else "darkred")
        return ims + [label]

    anim = FuncAnimation(fig, update, frames=len(horizons), blit=False)
    from .atomic import atomic_path

    path = Path(path)
    try:
        with atomic_path(path) as tmp:  # a unique temporary name: concurrent reports never collide
            anim.save(tmp, writer=PillowWriter(fps=fps))
    finally:
        plt.close(fig)
    return path
