"""What a report shows first: which tracker to trust, and where each one fails.

:func:`glance_rows` is the summary table of one results file (trackers by three horizons of the
headline F1, with its interval, the leader marked and the trackers within the noise of the leader
marked); :func:`pooled_rows` the same over several results files; :func:`failure_sentences` one
sentence per tracker on where it fails, from the recall by speed, the hidden-object episodes or,
without ground truth, the F1 curve itself.  Plain data in, strings out: :mod:`trackcmp.report`
lays them out.
"""

from __future__ import annotations

import numpy as np

from .evaluation.results import headline_target, paired_difference

#: How the summary table marks the leader at a horizon, and a tracker whose paired difference from the
#: leader has an interval that holds 0 (a tie within the noise).
LEADER, TIE = "★", "≈"

#: Recall under which a tracker is said to lose the objects of a speed, and the fewest cells at a horizon
#: that may say so.
LOST_BELOW, MIN_CELLS = 0.5, 20


def glance_horizons(res: dict) -> list[int]:
    """Indices into the horizon axis of the summary's columns: +1, a middle blanked frame and the last."""
    h = np.asarray(next(iter(res["trackers"].values()))["metrics"]["visible"]["horizon"])
    blank = [int(i) for i in np.flatnonzero(h >= 1)]
    if not blank:
        return []
    return list(dict.fromkeys([blank[0], blank[(len(blank) - 1) // 2], blank[-1]]))


def _value(x) -> float:
    return float("nan") if x is None else float(x)


def glance_target(res: dict) -> str:
    """The target the summary shows: the headline, or where no tracker has a headline F1 at any blanked
    frame (no object moved fast enough, say), the first of dynamic and visible that has one."""
    trackers = res["trackers"]
    m0 = next(iter(trackers.values()))["metrics"]
    blank = glance_horizons(res)
    for t in dict.fromkeys([headline_target(res), "dynamic", "visible"]):
        if t in m0 and any(np.isfinite(_value(tr["metrics"][t]["f1_mean"][i])) for tr in trackers.values() for i in blank):
            return t
    return headline_target(res)


def _leaders(f1: dict[str, float], ranked: list[str]) -> str | None:
    scored = [n for n in ranked if np.isfinite(f1[n])]
    return max(scored, key=lambda n: f1[n]) if scored else None


def glance_rows(res: dict) -> tuple[list[str], list[list[str]], str]:
    """(header, rows, headline target) of the summary table of one results file.

    One row per tracker: its name and family, then at each horizon of :func:`glance_horizons` the mean
    headline F1 with its bootstrap interval; the best tracker at a horizon gets :data:`LEADER`, one whose
    paired interval against it holds 0 gets :data:`TIE`.  A tracker that predicts nothing is never marked.
    """
    target = glance_target(res)
    trackers = res["trackers"]
    names = list(trackers)
    cols = glance_horizons(res)
    h = trackers[names[0]]["metrics"]["visible"]["horizon"]
    ranked = [n for n in names if not trackers[n].get("predicts_nothing")]
    paired = (res.get("paired_f1") or {}).get(target) or {}
    marks = {n: [""] * len(cols) for n in names}
    for j, i in enumerate(cols):
        f1 = {n: _value(trackers[n]["metrics"][target]["f1_mean"][i]) for n in names}
        best = _leaders(f1, ranked)
        if best is None:
            continue
        marks[best][j] = LEADER
        for n in ranked:
            diff = paired_difference(paired, best, n, i) if n != best else None
            if diff is not None and np.isfinite(diff[1]) and diff[1] <= 0 <= diff[2]:
                marks[n][j] = TIE
    rows = []
    for n in names:
        m = trackers[n]["metrics"][target]
        cells = []
        for j, i in enumerate(cols):
            v, lo, hi = (_value(m[k][i]) for k in ("f1_mean", "f1_ci_low", "f1_ci_high"))
            text = "–" if not np.isfinite(v) else f"{v:.3f}" + (f" [{lo:.2f}–{hi:.2f}]" if np.isfinite(lo) and np.isfinite(hi) else "")
            cells.append(f"**{text} {LEADER}**" if marks[n][j] == LEADER else (f"{text} {TIE}" if marks[n][j] else text))
        label = n + (" (predicts nothing)" if trackers[n].get("predicts_nothing") else "")
        rows.append([label, trackers[n].get("family", "custom"), *cells])
    header = ["tracker", "family"] + [f"F1 +{int(h[i])}" for i in cols]
    return header, rows, target


def pooled_rows(docs: list[dict], labels: list[str]) -> tuple[list[str], list[list[str]]]:
    """The summary over several results files: for each, its trackers' headline F1 at +1, the middle and
    the last blanked frame (leader marked), then ``pooled``: each tracker's mean over the files that have
    it, weighted by their windows (no interval: the files' windows are not paired)."""
    rows: list[list[str]] = []
    header: list[str] = []
    sums: dict[str, np.ndarray] = {}
    weights: dict[str, np.ndarray] = {}
    families: dict[str, str] = {}
    for lab, d in zip(labels, docs):
        hdr, part, target = glance_rows(d)
        header = ["results", "target", *hdr]
        rows += [[lab, target, *r] for r in part]
        cols = glance_horizons(d)
        w = float(d["protocol"].get("windows") or 1)
        for n, t in d["trackers"].items():
            if t.get("predicts_nothing"):
                continue
            v = np.array([_value(t["metrics"][target]["f1_mean"][i]) for i in cols])
            if n in sums and sums[n].shape != v.shape:
                continue  # another protocol: not pooled
            sums[n] = sums.get(n, np.zeros_like(v)) + w * np.nan_to_num(v)
            weights[n] = weights.get(n, np.zeros_like(v)) + w * np.isfinite(v)  # a file without a score there adds nothing
            families[n] = t.get("family", "custom")
    if len(docs) > 1 and sums:
        with np.errstate(invalid="ignore", divide="ignore"):
            means = {n: np.where(weights[n] > 0, sums[n] / np.maximum(weights[n], 1e-300), np.nan) for n in sums}
        k = len(next(iter(means.values())))
        best = [max(means, key=lambda n: -1.0 if not np.isfinite(means[n][j]) else means[n][j]) for j in range(k)]
        for n, v in means.items():
            cells = ["–" if not np.isfinite(x) else (f"**{x:.3f} {LEADER}**" if best[j] == n else f"{x:.3f}") for j, x in enumerate(v)]
            rows.append(["pooled", "", n, families[n], *cells])
    return header, rows


def _speed_failure(t: dict, h: list) -> str | None:
    """'loses what moves at 1-2 m/s by +3 (recall 0.42)', from the recall by ground speed; None without it."""
    speed = t.get("visible_recall_by_speed")
    if not speed:
        return None
    blank = [i for i, x in enumerate(h) if x >= 1]
    moving = [b for b in speed if not b.startswith("0-") and speed[b].get("visible_cells_blanked")]
    for b in moving:  # slowest first: the slowest speed it loses says most
        for i in blank:
            r = speed[b]["recall"][i]
            if speed[b]["visible_cells"][i] >= MIN_CELLS and r is not None and r < LOST_BELOW:
                return f"loses what moves at {b} by +{h[i]} (recall {r:.2f})"
    return f"keeps over half of what moves, at every speed, through +{h[blank[-1]]}" if moving and blank else None


def _episode_failure(t: dict) -> str | None:
    """'hidden pedestrians: 0.39 of their cells kept over 263 episodes', the class it keeps least of."""
    eps = t.get("hidden_episodes")
    if not eps or not eps.get("all", {}).get("episodes"):
        return None
    classes = [(d["recall"], c, d["episodes"]) for c, d in (eps.get("by_class") or {}).items()
               if d.get("episodes") and d.get("recall") is not None]
    if not classes:
        return None
    r, c, n = min(classes)
    return f"carries the fewest hidden {c}s through occlusion ({r:.2f} of their cells, {n} episodes)"


def _curve_failure(t: dict, target: str, h: list) -> str | None:
    """Without ground truth: where the headline F1 falls below half its value at +1."""
    f1 = [_value(x) for x in t["metrics"][target]["f1_mean"]]
    blank = [i for i, x in enumerate(h) if x >= 1 and np.isfinite(f1[i])]
    if not blank:
        return None
    first, last = blank[0], blank[-1]
    half = next((i for i in blank if f1[i] < 0.5 * f1[first]), None)
    if half is None:
        return f"{target} F1 holds from {f1[first]:.3f} at +{h[first]} to {f1[last]:.3f} at +{h[last]}"
    return f"{target} F1 falls below half its +{h[first]} value ({f1[first]:.3f}) by +{h[half]} ({f1[half]:.3f})"


def failure_sentences(res: dict) -> list[str]:
    """One sentence per tracker on where it fails (see the module docstring)."""
    target = glance_target(res)
    out = []
    for n, t in res["trackers"].items():
        h = t["metrics"]["visible"]["horizon"]
        if t.get("predicts_nothing"):
            out.append(f"**{n}** predicts nothing: no occupied cell at any blanked frame.")
            continue
        parts = [p for p in (_speed_failure(t, h), _episode_failure(t)) if p] or [_curve_failure(t, target, h)]
        parts = [p for p in parts if p]
        if parts:
            out.append(f"**{n}** " + "; ".join(parts) + ".")
    return out
