"""Per-frame occupancy scores, as the paper computes them.

A prediction (probabilities) is thresholded (default 0.5) and compared with a binary target on
the cells of a mask only (for self-supervised scoring: the visible cells of the observed frame,
and for a moving sensor also the predictable-space mask).  Cells outside the mask never count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Counts:
    tp: int
    fp: int
    fn: int
    tn: int

    @property
    def precision(self) -> float:
        d = self.tp + self.fp
        return self.tp / d if d else float("nan")

    @property
    def recall(self) -> float:
        d = self.tp + self.fn
        return self.tp / d if d else float("nan")

    @property
    def f1(self) -> float:
        """2TP / (2TP + FP + FN); NaN where the frame has no positives in prediction or target."""
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else float("nan")


def confusion(prediction, target, mask=None, threshold: float = 0.5) -> Counts:
    """Counts of one frame: prediction >= threshold against target > 0, on cells where mask > 0."""
    p = np.asarray(prediction)
    t = np.asarray(target)
    if p.shape != t.shape:
        raise ValueError(f"prediction has shape {p.shape} but target has {t.shape}")
    if mask is None:
        m = np.ones(p.shape, dtype=bool)
    else:
        m = np.asarray(mask) > 0
        if m.shape != p.shape:
            raise ValueError(f"mask has shape {m.shape} but prediction has {p.shape}")
    if np.isnan(p).any():
        raise ValueError("prediction holds NaN")
    pos = p >= threshold
    tru = t > 0
    tp = int(np.count_nonzero(pos & tru & m))
    fp = int(np.count_nonzero(pos & ~tru & m))
    fn = int(np.count_nonzero(~pos & tru & m))
    tn = int(np.count_nonzero(m)) - tp - fp - fn
    return Counts(tp, fp, fn, tn)


def f1_score(prediction, target, mask=None, threshold: float = 0.5) -> float:
    return confusion(prediction, target, mask, threshold).f1


def batch_confusion(prediction, target, mask=None, threshold: float = 0.5) -> np.ndarray:
    """Vectorised counts over leading axes: arrays (..., rows, cols) -> int64 (..., 4) of tp, fp, fn, tn."""
    p = np.asarray(prediction) >= threshold
    t = np.asarray(target) > 0
    m = np.ones(p.shape, dtype=bool) if mask is None else (np.asarray(mask) > 0)
    if not (p.shape == t.shape == m.shape):
        raise ValueError(f"shapes differ: prediction {p.shape}, target {t.shape}, mask {m.shape}")
    axes = (-2, -1)
    tp = np.count_nonzero(p & t & m, axis=axes)
    fp = np.count_nonzero(p & ~t & m, axis=axes)
    fn = np.count_nonzero(~p & t & m, axis=axes)
    tn = np.count_nonzero(m, axis=axes) - tp - fp - fn
    return np.stack([tp, fp, fn, tn], axis=-1).astype(np.int64)


def f1_from_counts(counts) -> np.ndarray:
    """F1 per row of (..., 4) counts; NaN where undefined."""
    c = np.asarray(counts, dtype=np.float64)
    d = 2 * c[..., 0] + c[..., 1] + c[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 0, 2 * c[..., 0] / d, np.nan)
