"""Streaming accumulation of scores over windows, and the summaries computed from them.

Every window contributes, for each of its L steps (shown frames then blanked ones), the confusion
counts of that one frame (:func:`trackcmp.metrics.batch_confusion`), histograms of the predicted
probabilities of positive and negative target cells (for threshold-free average precision and the
reliability curve), and the summed squared error (Brier score).  Nothing grows with the grid size
beyond one window's arrays, so long sequences stream.

Summaries follow the paper: F1 (and precision, recall) is computed **per frame** and then averaged
over windows, frames where it is undefined (no positive cell in prediction or target) left out; the
confidence interval is a percentile bootstrap over windows with a fixed seed, so every tracker of one
evaluation is resampled with the same window indices (the intervals are paired).
"""

from __future__ import annotations

import numpy as np

from ..metrics import batch_confusion, f1_from_counts

#: Probability histogram resolution used for average precision and calibration (bins of 0.001).
PROBABILITY_BINS = 1000
#: Bins of the reliability curve reported in the results (aggregated from the fine histogram).
RELIABILITY_BINS = 10


class PredictionCodes:
    """One window's prediction, binned once and shared by every target it is scored against.

    code of a cell = ``step * 4 * bins + positive * bins + bin`` where ``positive`` = p >= threshold
    and ``bin`` = floor(p * bins); each target adds ``2 * bins`` on its positive cells, so one
    ``bincount`` gives a window's confusion counts per step *and* the probability histograms.
    """

    def __init__(self, prediction: np.ndarray, threshold: float, bins: int = PROBABILITY_BINS):
        p = np.asarray(prediction)
        self.prediction = p
        self.steps, self.bins = p.shape[0], int(bins)
        q = np.minimum((p * self.bins).astype(np.int32), self.bins - 1)
        q += (p >= threshold).astype(np.int32) * self.bins
        q += (np.arange(self.steps, dtype=np.int32) * (4 * self.bins))[:, None, None]
        self.base = q


class TargetAccumulator:
    """Scores of one tracker against one kind of target (e.g. visible observations), per step."""

    def __init__(self, steps: int, threshold: float = 0.5, bins: int = PROBABILITY_BINS):
        self.steps, self.threshold, self.bins = int(steps), float(threshold), int(bins)
        self.window_counts: list[np.ndarray] = []  # each (steps, 4): tp, fp, fn, tn
        self.pos_hist = np.zeros((steps, bins), np.int64)
        self.neg_hist = np.zeros((steps, bins), np.int64)
        self.prob_sum = np.zeros((steps, bins), np.float64)
        self.sq_err = np.zeros(steps, np.float64)
        self.cells = np.zeros(steps, np.int64)

    def add(self, prediction, target: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Add one window: (steps, rows, cols) probabilities (or their :class:`PredictionCodes`),
        binary target and boolean mask.  Returns this window's (steps, 4) counts.
        """
        return self.add_with_subset(prediction, target, mask)

    def add_with_subset(self, prediction, target: np.ndarray, mask: np.ndarray, subset: np.ndarray | None = None,
                        subset_acc: "TargetAccumulator | None" = None) -> np.ndarray:
        """:meth:`add`, and in the same pass add the cells of ``mask & subset`` to ``subset_acc``
        (e.g. the dynamic cells among the visible ones: one gather and one bincount for both)."""
        codes = prediction if isinstance(prediction, PredictionCodes) else PredictionCodes(prediction, self.threshold, self.bins)
        L, B = self.steps, self.bins
        sel = np.asarray(mask, dtype=bool)
        code = codes.base[sel]
        code += (np.asarray(target)[sel] > 0).astype(np.int32) * (2 * B)
        halves = 1
        if subset is not None:
            code += np.asarray(subset)[sel].astype(np.int32) * (4 * L * B)
            halves = 2
        p = codes.prediction[sel]
        n = halves * 4 * L * B
        hist = np.bincount(code, minlength=n).reshape(halves, L, 2, 2, B)  # subset, step, target, predicted, bin
        psum = np.bincount(code, weights=p, minlength=n).reshape(halves, L, 2, 2, B)
        pf = p.astype(np.float64)
        p2 = np.bincount(code // (4 * B), weights=pf * pf, minlength=halves * L).reshape(halves, L)
        counts = self._accumulate(hist.sum(axis=0), psum.sum(axis=0), p2.sum(axis=0))
        if subset is not None:
            subset_acc._accumulate(hist[1], psum[1], p2[1])
        return counts

    def _accumulate(self, hist: np.ndarray, psum: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """Fold one window's (L, target, predicted, bins) histograms and sums into the totals."""
        per = hist.sum(axis=-1)  # (L, target, predicted)
        counts = np.stack([per[:, 1, 1], per[:, 0, 1], per[:, 1, 0], per[:, 0, 0]], axis=-1).astype(np.int64)
        self.window_counts.append(counts)
        self.pos_hist += hist[:, 1].sum(axis=1)
        self.neg_hist += hist[:, 0].sum(axis=1)
        self.prob_sum += psum.sum(axis=(1, 2))
        # Brier: sum (p - t)^2 = sum p^2 - 2 sum_{t=1} p + #(t=1)
        self.sq_err += p2 - 2.0 * psum[:, 1].sum(axis=(1, 2)) + per[:, 1].sum(axis=1)
        self.cells += per.sum(axis=(1, 2))
        return counts

    # ----------------------------------------------------------------------------------------
    def counts(self) -> np.ndarray:
        """(windows, steps, 4) counts of every window added."""
        if not self.window_counts:
            return np.zeros((0, self.steps, 4), np.int64)
        return np.stack(self.window_counts)

    def summary(self, horizons: np.ndarray, bootstrap_index: np.ndarray, confidence: float, blanked: np.ndarray) -> dict:
        """Per-step means, bootstrap interval, pooled counts, AP, Brier and the reliability curve.

        horizons: (steps,) label of each step (<= 0 shown frames, 1..n blanked).
        bootstrap_index: (resamples, windows) window indices drawn with replacement.
        blanked: (steps,) bool, the steps pooled into the reliability curve.
        """
        c = self.counts()
        f1 = f1_from_counts(c)  # (W, L)
        cf = c.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            precision = np.where(cf[..., 0] + cf[..., 1] > 0, cf[..., 0] / (cf[..., 0] + cf[..., 1]), np.nan)
            recall = np.where(cf[..., 0] + cf[..., 2] > 0, cf[..., 0] / (cf[..., 0] + cf[..., 2]), np.nan)
        lo, hi = bootstrap_interval(f1, bootstrap_index, confidence)
        pooled = c.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            brier = np.where(self.cells > 0, self.sq_err / np.maximum(self.cells, 1), np.nan)
        return {
            "horizon": horizons.tolist(),
            "f1_mean": _nan_list(_nanmean(f1)),
            "f1_ci_low": _nan_list(lo),
            "f1_ci_high": _nan_list(hi),
            "precision_mean": _nan_list(_nanmean(precision)),
            "recall_mean": _nan_list(_nanmean(recall)),
            "frames_scored": np.isfinite(f1).sum(axis=0).tolist(),
            "pooled": {k: pooled[:, i].tolist() for i, k in enumerate(("tp", "fp", "fn", "tn"))},
            "pooled_f1": _nan_list(f1_from_counts(pooled)),
            "average_precision": _nan_list(average_precision(self.pos_hist, self.neg_hist)),
            "brier": _nan_list(brier),
            "cells_scored": self.cells.tolist(),
            "reliability": reliability_curve(
                self.pos_hist[blanked].sum(0), self.neg_hist[blanked].sum(0), self.prob_sum[blanked].sum(0)
            ),
        }


def _nanmean(a: np.ndarray) -> np.ndarray:
    finite = np.isfinite(a)
    n = finite.sum(axis=0)
    s = np.where(finite, a, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def _nan_list(a) -> list:
    """JSON has no NaN: undefined values are stored as null."""
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def bootstrap_indices(windows: int, resamples: int, seed: int) -> np.ndarray:
    """(resamples, windows) indices drawn with replacement, the same for every tracker of a run."""
    rng = np.random.default_rng(seed)
    if windows == 0 or resamples == 0:
        return np.zeros((0, windows), np.int64)
    return rng.integers(0, windows, size=(resamples, windows))


def bootstrap_interval(per_window: np.ndarray, index: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of the NaN-ignoring mean over windows, per column.

    per_window: (windows, steps) values (NaN = undefined frame).
    """
    steps = per_window.shape[1]
    if len(index) == 0 or per_window.shape[0] < 2:
        nan = np.full(steps, np.nan)
        return nan, nan
    finite = np.isfinite(per_window)
    vals = np.where(finite, per_window, 0.0)
    means = np.empty((len(index), steps))
    chunk = max(1, 2_000_000 // max(1, per_window.size))  # bound memory: resamples per block
    for a in range(0, len(index), chunk):
        idx = index[a : a + chunk]
        s = vals[idx].sum(axis=1)
        n = finite[idx].sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            means[a : a + chunk] = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    alpha = (1.0 - confidence) / 2.0
    lo = np.full(steps, np.nan)
    hi = np.full(steps, np.nan)
    defined = np.isfinite(means).any(axis=0)  # columns never defined (no positives anywhere) stay NaN
    if defined.any():
        lo[defined] = np.nanquantile(means[:, defined], alpha, axis=0)
        hi[defined] = np.nanquantile(means[:, defined], 1.0 - alpha, axis=0)
    return lo, hi


def average_precision(pos_hist: np.ndarray, neg_hist: np.ndarray) -> np.ndarray:
    """Area under the precision-recall curve swept over thresholds, from probability histograms.

    pos_hist, neg_hist: (..., bins) counts of positive / negative cells per probability bin.
    AP = sum_k (R_k - R_{k-1}) P_k with thresholds at the bin edges from high to low (the step-wise
    definition scikit-learn uses); exact up to ties within one bin of width 1/bins.  NaN where a
    step has no positive cell.
    """
    pos = np.cumsum(pos_hist[..., ::-1], axis=-1).astype(np.float64)
    neg = np.cumsum(neg_hist[..., ::-1], axis=-1).astype(np.float64)
    total = pos[..., -1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(pos + neg > 0, pos / (pos + neg), 1.0)
        recall = pos / total
        d_recall = np.diff(np.concatenate([np.zeros_like(recall[..., :1]), recall], axis=-1), axis=-1)
        ap = np.sum(d_recall * precision, axis=-1)
    return np.where(total[..., 0] > 0, ap, np.nan)


def reliability_curve(pos: np.ndarray, neg: np.ndarray, prob_sum: np.ndarray, bins: int = RELIABILITY_BINS) -> dict:
    """Reliability diagram from fine histograms: per coarse bin, mean predicted vs observed frequency.

    Also the expected calibration error (count-weighted |observed - predicted|).
    """
    fine = len(pos)
    group = fine // bins
    p = pos[: group * bins].reshape(bins, group).sum(1).astype(np.float64)
    n = neg[: group * bins].reshape(bins, group).sum(1).astype(np.float64)
    s = prob_sum[: group * bins].reshape(bins, group).sum(1)
    count = p + n
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_pred = np.where(count > 0, s / count, np.nan)
        observed = np.where(count > 0, p / count, np.nan)
    total = count.sum()
    ece = float(np.nansum(count * np.abs(observed - mean_pred)) / total) if total > 0 else float("nan")
    return {
        "bin_edges": np.linspace(0.0, 1.0, bins + 1).tolist(),
        "count": count.astype(np.int64).tolist(),
        "mean_predicted": _nan_list(mean_pred),
        "observed_frequency": _nan_list(observed),
        "expected_calibration_error": None if not np.isfinite(ece) else ece,
    }


class ClassRecallAccumulator:
    """Recall of truth cells per label (an object class, or a speed bin): of the cells a window marks
    positive (e.g. a class's footprint cells that are truly occupied but not visible in the
    observation), how many the tracker predicts occupied.

    ``cells_name`` names the positive cells in the summary (``occluded_cells``, ``visible_cells``).
    """

    def __init__(self, steps: int, classes: tuple[str, ...], threshold: float = 0.5, cells_name: str = "occluded_cells"):
        self.steps, self.classes, self.threshold = steps, tuple(classes), threshold
        self.cells_name = cells_name
        self.hit = np.zeros((steps, len(classes)), np.int64)
        self.total = np.zeros((steps, len(classes)), np.int64)
        self._offsets: np.ndarray | None = None

    def add(self, prediction: np.ndarray, labels: np.ndarray, positive: np.ndarray) -> None:
        """prediction (L, rows, cols); labels (L, rows, cols) label index or -1; positive: the cells scored."""
        C = len(self.classes)
        sel = positive & (labels >= 0) & (labels < C)
        if self._offsets is None or self._offsets.shape != labels.shape:
            self._offsets = np.broadcast_to((np.arange(self.steps) * C)[:, None, None], labels.shape)
        idx = labels[sel].astype(np.int64) + self._offsets[sel]
        hit = prediction[sel] >= self.threshold
        n = self.steps * C
        self.total += np.bincount(idx, minlength=n).reshape(self.steps, C)
        self.hit += np.bincount(idx[hit], minlength=n).reshape(self.steps, C)

    def summary(self, blanked: np.ndarray) -> dict:
        out = {}
        for i, name in enumerate(self.classes):
            tot = self.total[:, i]
            hit = self.hit[:, i]
            with np.errstate(invalid="ignore", divide="ignore"):
                per_step = np.where(tot > 0, hit / np.maximum(tot, 1), np.nan)
            tb, hb = int(tot[blanked].sum()), int(hit[blanked].sum())
            out[name] = {
                "recall": _nan_list(per_step),
                self.cells_name: tot.tolist(),
                "recall_blanked": (hb / tb) if tb else None,
                f"{self.cells_name}_blanked": tb,
            }
        return out


def paired_differences(per_window: dict[str, np.ndarray], index: np.ndarray, confidence: float) -> dict:
    """Paired per-window F1 differences between every two trackers, with bootstrap intervals.

    per_window: name -> (windows, steps) per-frame F1 (NaN undefined) of the same windows.
    Returns ``{"A|B": {"mean": [...], "ci_low": [...], "ci_high": [...]}}`` of F1_A - F1_B over the
    windows where both are defined, resampled with the same window indices as the per-tracker
    intervals.  An interval that excludes 0 says the difference is not an accident of which windows
    were drawn.
    """
    names = list(per_window)
    out = {}
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d = per_window[a] - per_window[b]  # NaN where either is undefined
            lo, hi = bootstrap_interval(d, index, confidence)
            out[f"{a}|{b}"] = {"mean": _nan_list(_nanmean(d)), "ci_low": _nan_list(lo), "ci_high": _nan_list(hi)}
    return out
