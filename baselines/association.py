"""Association of detections to tracks: Mahalanobis distance, chi-square gate, Hungarian or greedy.

The squared Mahalanobis distance of detection j from track i is ``d2 = v^T S_i^-1 v`` with the
innovation ``v = z_j - H x_i`` and the filter's innovation covariance ``S_i = H P_i H^T + R``.  For a
correct filter ``d2`` is chi-square distributed with ``dim z`` degrees of freedom, so the gate
``d2 <= chi2.ppf(gate_probability, dim)`` keeps the true detection with that probability.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

_BLOCKED = 1e12  # cost of a pair outside the gate: never chosen while a gated pair is possible


def gate_threshold(probability: float, dof: int = 2) -> float:
    """Squared-Mahalanobis gate that keeps a true detection with ``probability``."""
    if not (0 < probability < 1):
        raise ValueError(f"gate probability must lie in (0, 1); got {probability}")
    return float(chi2.ppf(probability, dof))


def mahalanobis_sq(predicted: np.ndarray, S: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """(N, M) squared Mahalanobis distances of M measurements (M, d) from N predictions (N, d) with (N, d, d) S."""
    predicted = np.asarray(predicted, float)
    measured = np.asarray(measured, float)
    if len(predicted) == 0 or len(measured) == 0:
        return np.zeros((len(predicted), len(measured)))
    v = measured[None, :, :] - predicted[:, None, :]  # (N, M, d)
    if v.shape[-1] == 2:  # the common planar case, without a general inverse
        a, b, c = S[:, 0, 0, None], S[:, 0, 1, None], S[:, 1, 1, None]
        x, y = v[..., 0], v[..., 1]
        return (c * x * x - 2 * b * x * y + a * y * y) / (a * c - b * b)
    S_inv = np.linalg.inv(S)
    return np.einsum("nmi,nij,nmj->nm", v, S_inv, v)


@dataclass
class Assignment:
    """Pairs (track index, detection index) and the indices left unpaired."""

    matches: np.ndarray  # (K, 2) int
    unmatched_tracks: np.ndarray  # (N - K,) int
    unmatched_detections: np.ndarray  # (M - K,) int


def associate(d2: np.ndarray, gate: float, method: str = "hungarian") -> Assignment:
    """One-to-one pairs of minimum total ``d2`` (Hungarian) or nearest-first (greedy), all within ``gate``."""
    d2 = np.asarray(d2, float)
    n, m = d2.shape
    if n == 0 or m == 0:
        return Assignment(np.zeros((0, 2), np.int64), np.arange(n), np.arange(m))
    allowed = d2 <= gate
    if method == "hungarian":
        # Only rows and columns with any allowed pair take part: keeps the problem small.
        rows = np.flatnonzero(allowed.any(axis=1))
        cols = np.flatnonzero(allowed.any(axis=0))
        if len(rows) and len(cols):
            sub = np.where(allowed[np.ix_(rows, cols)], d2[np.ix_(rows, cols)], _BLOCKED)
            r, c = linear_sum_assignment(sub)
            ok = sub[r, c] < _BLOCKED
            pairs = np.stack([rows[r[ok]], cols[c[ok]]], axis=-1)
        else:
            pairs = np.zeros((0, 2), np.int64)
    elif method == "greedy":
        ii, jj = np.nonzero(allowed)
        order = np.argsort(d2[ii, jj], kind="stable")
        used_r, used_c, chosen = set(), set(), []
        for k in order:
            i, j = int(ii[k]), int(jj[k])
            if i not in used_r and j not in used_c:
                used_r.add(i)
                used_c.add(j)
                chosen.append((i, j))
        pairs = np.array(chosen, np.int64).reshape(-1, 2)
    else:
        raise ValueError(f"association method must be 'hungarian' or 'greedy'; got {method!r}")
    free_t = np.ones(n, bool)
    free_t[pairs[:, 0]] = False
    free_d = np.ones(m, bool)
    free_d[pairs[:, 1]] = False
    return Assignment(pairs.astype(np.int64), np.flatnonzero(free_t), np.flatnonzero(free_d))
