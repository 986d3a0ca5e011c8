"""Results files: one JSON document per evaluation, plus an ``.npz`` of example windows beside it.

The JSON holds the configuration, the resolved window plan, the data provenance, the versions and,
for every tracker, the per-horizon summaries (see :mod:`trackcmp.evaluation.scoring`).  Undefined
numbers are ``null``.  The ``.npz`` (``RESULTS.examples.npz``) keeps a few windows' inputs, truth
and every tracker's predictions for qualitative figures, and every window's per-frame counts for
paired statistics.  Both are written to a temporary file and renamed into place.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import UserError

SCHEMA_NAME = "trackcmp-results"
SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = (1,)


class ResultsFormatError(UserError):
    """A results file that this trackcmp cannot read (foreign, corrupt, or another schema version)."""


def examples_path(results_path) -> Path:
    p = Path(results_path)
    return p.with_name(p.stem + ".examples.npz")


#: Example predictions (kept for the report's strips and GIF only) are stored as round(p * 255) in
#: uint8: a quarter of the size before compression, far less after, and p >= 0.5 exactly where the
#: stored value >= 128, so every true/false positive/negative a figure colours is unchanged.
PREDICTION_LEVELS = 255


def quantise_predictions(examples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = dict(examples)
    for k, v in examples.items():
        if k.startswith("pred_") and np.asarray(v).dtype.kind == "f":
            out[k] = np.round(np.clip(v, 0.0, 1.0) * PREDICTION_LEVELS).astype(np.uint8)
    out["prediction_levels"] = np.array(PREDICTION_LEVELS)
    return out


def save_results(path, results: dict, examples: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``results`` (and the example arrays) atomically; returns the JSON path."""
    path = Path(path)
    if examples is not None:
        results = dict(results, examples_file=examples_path(path).name)
    try:  # serialised before anything is written: a result that cannot be stored leaves no orphan .npz
        text = json.dumps(results, indent=1, default=atomic.json_default, allow_nan=False)
    except ValueError as e:
        raise ValueError(f"cannot store the results in {path}: they hold NaN or infinite numbers ({e})") from None
    if examples is not None:
        buf = io.BytesIO()
        np.savez_compressed(buf, **quantise_predictions(examples))
        atomic.write_bytes(examples_path(path), buf.getvalue())
    atomic.write_bytes(path, text.encode())
    return path


def load_results(path) -> dict:
    """Read and check a results file; clear errors for missing, foreign or other-version files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such results file (run `trackcmp evaluate ... --out {path}` first)")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsFormatError(f"{path} is not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA_NAME:
        raise ResultsFormatError(f"{path} is not a trackcmp results file (schema is {doc.get('schema') if isinstance(doc, dict) else None!r})")
    v = doc.get("schema_version")
    if v not in SUPPORTED_SCHEMA_VERSIONS:
        raise ResultsFormatError(
            f"{path} has results schema version {v!r} (written by trackcmp {doc.get('trackcmp_version')}); "
            f"this trackcmp reads version(s) {SUPPORTED_SCHEMA_VERSIONS}: re-run `trackcmp evaluate`"
        )
    if not isinstance(doc.get("trackers"), dict) or not doc["trackers"]:
        raise ResultsFormatError(f"{path} holds no tracker results")
    doc["_path"] = str(path)
    return doc


#: Per-horizon summaries that are shares in [0, 1] (null where undefined).
UNIT_METRICS = ("f1_mean", "f1_ci_low", "f1_ci_high", "precision_mean", "recall_mean", "average_precision", "brier", "pooled_f1")


def check_metrics(doc: dict, where: str) -> None:
    """Refuse results whose metrics are missing, of the wrong length, or out of range, naming the first bad value."""
    for name, t in doc["trackers"].items():
        metrics = t.get("metrics") if isinstance(t, dict) else None
        if not isinstance(metrics, dict) or not isinstance(metrics.get("visible"), dict):
            raise ResultsFormatError(f"{where}: tracker {name!r} has no metrics (visible cells): the file is incomplete or corrupt")
        horizon = metrics["visible"].get("horizon")
        if not isinstance(horizon, list) or not horizon:
            raise ResultsFormatError(f"{where}: tracker {name!r}: metrics visible.horizon is missing")
        for target, m in metrics.items():
            if not isinstance(m, dict):
                raise ResultsFormatError(f"{where}: tracker {name!r}: metrics {target!r} is not a table of summaries")
            for key in UNIT_METRICS:
                if key not in m:
                    if key in ("f1_mean",):
                        raise ResultsFormatError(f"{where}: tracker {name!r}: metrics {target}.{key} is missing")
                    continue
                values = m[key]
                if not isinstance(values, list) or len(values) != len(horizon):
                    raise ResultsFormatError(f"{where}: tracker {name!r}: metrics {target}.{key} should hold {len(horizon)} "
                                             f"values, one per horizon")
                for i, v in enumerate(values):
                    if v is None:
                        continue
                    if not isinstance(v, (int, float)) or isinstance(v, bool) or not (0.0 <= v <= 1.0):
                        raise ResultsFormatError(f"{where}: tracker {name!r}: metrics {target}.{key}[{i}] = {v!r} "
                                                 "lies outside [0, 1]: the file is corrupt")


#: What a report reads of every results file (top-level sections, and per tracker's visible metrics).
REQUIRED_SECTIONS = ("sequence", "protocol", "config", "trackers")
REQUIRED_SEQUENCE = ("path", "frames", "frame_rate_hz", "geometry", "has_truth")
REQUIRED_PROTOCOL = ("moving_sensor", "shown", "hidden", "stride", "split", "split_frames", "windows", "predictable_mask")
REQUIRED_PER_HORIZON = ("f1_mean", "f1_ci_low", "f1_ci_high")


def check_results(doc: dict, path) -> None:
    """Check a results document holds what a report reads, before anything is written from it.

    One place for the checks of a results file's content (sections, per-tracker metrics and their
    lengths); raises :class:`ResultsFormatError` naming the file and the first thing missing.
    """
    def need(cond: bool, what: str) -> None:
        if not cond:
            raise ResultsFormatError(f"{path}: {what}; re-run `trackcmp evaluate` to write a complete results file")

    for key in REQUIRED_SECTIONS:
        need(isinstance(doc.get(key), dict), f"no {key!r} section")
    for key in REQUIRED_SEQUENCE:
        need(key in doc["sequence"], f"the sequence section lacks {key!r}")
    for key in REQUIRED_PROTOCOL:
        need(key in doc["protocol"], f"the protocol section lacks {key!r}")
    check_metrics(doc, str(path))  # every tracker's summaries present, one per horizon, in range
    horizons = None
    for name, tr in doc["trackers"].items():
        h = tr["metrics"]["visible"]["horizon"]
        for key in REQUIRED_PER_HORIZON:
            need(isinstance(tr["metrics"]["visible"].get(key), list), f"tracker {name!r}: metrics.visible.{key} is missing")
        need(horizons is None or h == horizons, f"tracker {name!r} is scored on other horizons than the others")
        horizons = h


def load_examples(results: dict) -> dict[str, np.ndarray] | None:
    """The example windows saved beside a loaded results file, or None when there are none."""
    name = results.get("examples_file")
    if not name or "_path" not in results:
        return None
    where = results["_path"]
    # A plain file name beside the results file: a path ("../../../etc/passwd") is never followed.
    if not isinstance(name, str) or name in (".", "..") or Path(name).name != name or "\\" in name or "\0" in name:
        raise ResultsFormatError(f"{where}: its examples_file {name!r} is not a file name beside it")
    p = Path(where).with_name(name)
    if not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            ex = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:  # truncated, overwritten, not an npz
        raise ResultsFormatError(f"{p}: the examples file of {where} is damaged ({type(e).__name__}: {e}); "
                                 "evaluate again to rewrite it") from None
    levels = ex.pop("prediction_levels", None)
    if levels is not None:  # quantised predictions (older files hold float32)
        for k in [k for k in ex if k.startswith("pred_")]:
            ex[k] = ex[k].astype(np.float32) / float(levels)
    return ex


def paired_difference(paired: dict, a: str, b: str, i: int) -> tuple[float, float, float] | None:
    """F1_a - F1_b at step ``i`` from a results' paired differences (stored once per pair, in either
    order), with its interval (low, high): NaN where no interval was drawn; None where the pair has no
    difference at that step."""
    p, sign = (paired.get(f"{a}|{b}"), 1.0) if f"{a}|{b}" in paired else (paired.get(f"{b}|{a}"), -1.0)
    if p is None or p["mean"][i] is None:
        return None
    lo, hi = (float("nan") if p[k][i] is None else p[k][i] for k in ("ci_low", "ci_high"))
    lo, hi = sorted((sign * lo, sign * hi)) if lo == lo and hi == hi else (float("nan"), float("nan"))
    return sign * p["mean"][i], lo, hi


#: Short names of the targets, as the terminal and the report head their tables.
TARGET_TITLES = {
    "moving": "moving objects",
    "dynamic": "dynamic cells",
    "visible": "all visible cells",
    "occluded": "occluded cells",
    "truth": "full-footprint truth",
}


def headline_target(results: dict) -> str:
    """The target a results file leads with: its ``headline`` (``moving`` where the truth knows the
    objects' velocities, else ``dynamic``), or, for files written before a target existed, the first
    of dynamic and visible that every tracker has."""
    metrics0 = next(iter(results["trackers"].values()))["metrics"]
    for t in (results.get("headline"), "dynamic", "visible"):
        if t and t in metrics0:
            return t
    return "visible"


def predicts_nothing(results: dict) -> list[str]:
    """Trackers that predicted no occupied cell at any blanked frame (``predicts_nothing``)."""
    return [n for n, t in results["trackers"].items() if t.get("predicts_nothing")]


def verdict_groups(results: dict, target: str | None = None) -> list[tuple[str, list[str]]]:
    """For the first and the last blanked frame: the tracker with the best mean F1 on ``target``
    (default: the headline), and its paired difference from the best tracker of each other family
    (learned, classical, reference), with the bootstrap interval that says whether the lead holds
    (it excludes 0).  A tracker that predicts nothing is never the leader or the best of its family.
    Each group is (the leader, [one phrase per family]); empty where fewer than two trackers have a score."""
    target = target or headline_target(results)
    trackers = results["trackers"]
    empty = set(predicts_nothing(results))
    names = [n for n in trackers if n not in empty]
    if not names:
        return []
    m0 = trackers[names[0]]["metrics"].get(target)
    if m0 is None or len(names) < 2:
        return []
    horizons = m0["horizon"]
    blanked = [i for i, h in enumerate(horizons) if h >= 1]
    paired = results.get("paired_f1", {}).get(target, {})
    level = 100 * results.get("config", {}).get("confidence", 0.95)
    groups = []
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
            diff = paired_difference(paired, best, rival, i)
            if diff is None or diff[1] != diff[1]:
                parts.append(f"vs the best {fam}, {rival} at {f1[rival]:.3f}: no paired interval (--bootstrap 0)")
                continue
            d, lo, hi = diff
            if max(abs(lo), abs(hi)) < 1e-12:
                held = "equal F1 on every window"
            else:
                held = "the lead holds" if lo > 0 else "within the noise"
            parts.append(f"vs the best {fam}, {rival} at {f1[rival]:.3f}: paired difference {d:+.3f}, "
                         f"{level:.0f}% interval {lo:+.3f}..{hi:+.3f}: {held}")
        what = TARGET_TITLES.get(target, f"{target} cells")
        groups.append((f"at +{horizons[i]}, {what}: {best} ({family[best]}) is first at {f1[best]:.3f}", parts))
    return groups


def verdict(results: dict, target: str | None = None) -> list[str]:
    """:func:`verdict_groups` as terminal lines: ``verdict <leader>``, then each family's phrase indented,
    then a line naming the trackers left out because they predict nothing."""
    lines = [line for head, parts in verdict_groups(results, target) for line in [f"verdict {head}"] + [f"  {p}" for p in parts]]
    empty = predicts_nothing(results)
    if empty:
        lines.append(f"predicts nothing (no occupied cell at any blanked frame; not ranked): {', '.join(empty)}")
    return lines


def speed_recall_lines(results: dict, width: int | None = None) -> list[str]:
    """The recall of what moves at the last blanked frame, by the object's ground speed
    (``visible_recall_by_speed``), as terminal lines: a heading, the bins with cells there, one row
    per tracker.  Empty where a tracker has no such score (no objects) or nothing is blanked."""
    trackers = results["trackers"]
    names = list(trackers)
    speed = {n: trackers[n].get("visible_recall_by_speed") for n in names}
    if not names or not all(speed.values()):
        return []
    h = trackers[names[0]]["metrics"]["visible"]["horizon"]
    last = max(range(len(h)), key=lambda i: h[i])
    first = speed[names[0]]
    bins = [b for b in first if first[b]["visible_cells"][last]]
    if not bins or h[last] < 1:
        return []
    width = width or max(len(n) for n in names) + 2
    lines = [f"what moves at +{h[last]}: recall of the visible cells of objects, by ground speed:",
             " " * width + " ".join(f"{b:>11}" for b in bins)]
    lines += [f"{n:<{width}}" + " ".join(f"{speed[n][b]['recall'][last]:>11.3f}" for b in bins) for n in names]
    return lines
