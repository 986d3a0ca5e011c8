"""Relation-based pose error, as in Kuemmerle et al. 2009, "On measuring the accuracy of SLAM algorithms".

A relation file holds one known relative motion per line::

    timestamp1 timestamp2 x y z roll pitch yaw

(seconds; metres; radians): the pose at ``timestamp2`` expressed in the frame of the pose at
``timestamp1``.  The error of an estimate on one relation is ``e = inv(d_ref) @ d_est`` with
``d_est = inv(T_est(t1)) @ T_est(t2)``; it is scored as a translational error ``|e_xy|`` (metres) and
a rotational error ``|e_yaw|`` (degrees), averaged (mean, standard deviation) over all relations
and split by the relation's length in time (the benchmark's short relations, <= 2 s, isolate the
local accuracy that matters to a tracker's egomotion).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_text
from .poses import number_lines

#: Relation-length buckets, seconds: (label, lower exclusive, upper inclusive).
DEFAULT_BUCKETS = (("<= 2 s", 0.0, 2.0), ("2-10 s", 2.0, 10.0), ("> 10 s", 10.0, np.inf))


def read_relations(path) -> np.ndarray:
    """(R, 5) float: t1, t2, dx, dy, dyaw of a relation file (z, roll and pitch are ignored: planar)."""
    path = Path(path)
    rows = []
    for k, v in number_lines(path):
        if len(v) != 8:
            raise ValueError(f"{path}, line {k}: a relation has 8 numbers (t1 t2 x y z roll pitch yaw); got {len(v)}")
        rows.append([v[0], v[1], v[2], v[3], v[7]])
    if not rows:
        raise ValueError(f"{path}: no relations")
    a = np.asarray(rows)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{path}: relations hold NaN or infinite values")
    return a


def write_relations(path, relations) -> Path:
    """Write (R, 5) t1 t2 dx dy dyaw relations in the benchmark's 8-column format (atomically)."""
    r = np.asarray(relations, float)
    write_text(path, "".join(f"{a:.6f} {b:.6f} {x:.6f} {y:.6f} 0.000000 0.000000 0.000000 {th:.6f}\n" for a, b, x, y, th in r))
    return Path(path)


def _se2(poses) -> np.ndarray:
    P = np.asarray(poses, float)
    if P.ndim == 3:  # (N, 4, 4)
        return np.column_stack([P[:, 0, 3], P[:, 1, 3], np.arctan2(P[:, 1, 0], P[:, 0, 0])])
    if P.ndim == 2 and P.shape[1] == 3:
        return P
    raise ValueError(f"poses must be (N, 4, 4) or (N, 3); got {P.shape}")


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """inv(a) @ b for (R, 3) planar poses."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, np.angle(np.exp(1j * (b[:, 2] - a[:, 2])))])


def relations_from_poses(times_s, poses, *, steps=(1, 2, 3, 5, 10, 20, 50), valid=None) -> np.ndarray:
    """Relations between frame i and frame i + k for every k in ``steps`` (from reference poses).

    Returns (R, 5) t1 t2 dx dy dyaw.  Frames where ``valid`` is False are left out.
    """
    t = np.asarray(times_s, float)
    p = _se2(poses)
    ok = np.ones(len(t), bool) if valid is None else np.asarray(valid, bool)
    out = []
    for k in steps:
        if k >= len(t):
            continue
        i = np.arange(len(t) - k)
        i = i[ok[i] & ok[i + k]]
        out.append(np.column_stack([t[i], t[i + k], _relative(p[i], p[i + k])]))
    return np.concatenate(out) if out else np.zeros((0, 5))


def match_times(frame_times_s, stamps_s, tolerance_s: float) -> np.ndarray:
    """Index of the frame nearest each stamp, -1 where none lies within ``tolerance_s``."""
    ft = np.asarray(frame_times_s, float)
    st = np.asarray(stamps_s, float)
    j = np.clip(np.searchsorted(ft, st), 1, max(len(ft) - 1, 1))
    left = np.clip(j - 1, 0, len(ft) - 1)
    right = np.clip(j, 0, len(ft) - 1)
    pick = np.where(np.abs(ft[left] - st) <= np.abs(ft[right] - st), left, right)
    return np.where(np.abs(ft[pick] - st) <= tolerance_s, pick, -1)


def relation_errors(times_s, poses, relations, *, tolerance_s: float = 0.05, valid=None) -> dict:
    """Score estimated poses on relations.

    times_s, poses: the estimate, (N,) seconds and (N, 4, 4) or (N, 3).  relations: (R, 5) from
    :func:`read_relations` / :func:`relations_from_poses`.  A relation counts where both its stamps
    match a frame within ``tolerance_s`` (and both frames are valid, if ``valid`` is given).

    Returns {"relations": used, "unmatched": count, "translation_m": {mean, std}, "rotation_deg":
    {mean, std}, "by_length": {label: {relations, translation_m, rotation_deg}}}.
    """
    rel = np.asarray(relations, float)
    t = np.asarray(times_s, float)
    if len(t) == 0:
        raise ValueError("no poses to score")
    if np.any(np.diff(t) < 0):
        raise ValueError("pose times must be non-decreasing")
    p = _se2(poses)
    i = match_times(t, rel[:, 0], tolerance_s)
    j = match_times(t, rel[:, 1], tolerance_s)
    use = (i >= 0) & (j >= 0)
    if valid is not None:
        v = np.asarray(valid, bool)
        use &= v[np.maximum(i, 0)] & v[np.maximum(j, 0)]
    if not use.any():
        raise ValueError(f"none of the {len(rel)} relations' stamps ({rel[:, :2].min():.3f}-{rel[:, :2].max():.3f} s) "
                         f"match a frame within {tolerance_s:g} s (frames {t[0]:.3f}-{t[-1]:.3f} s)")
    d_est = _relative(p[i[use]], p[j[use]])
    e = _relative(rel[use, 2:5], d_est)  # inv(d_ref) @ d_est, both expressed from t1
    et = np.hypot(e[:, 0], e[:, 1])
    er = np.degrees(np.abs(e[:, 2]))
    length = np.abs(rel[use, 1] - rel[use, 0])

    def stats(mask) -> dict:
        if not mask.any():
            return {"relations": 0, "translation_m": {"mean": float("nan"), "std": float("nan")},
                    "rotation_deg": {"mean": float("nan"), "std": float("nan")}}
        return {"relations": int(mask.sum()),
                "translation_m": {"mean": float(et[mask].mean()), "std": float(et[mask].std())},
                "rotation_deg": {"mean": float(er[mask].mean()), "std": float(er[mask].std())}}

    out = {**stats(np.ones(len(et), bool)), "unmatched": int((~use).sum())}
    out["by_length"] = {label: stats((length > lo) & (length <= hi)) for label, lo, hi in DEFAULT_BUCKETS}
    return out


def format_relation_errors(r: dict, label: str = "") -> str:
    """One line per relation-length bucket: translational and rotational error, mean +- std."""
    lines = []
    head = f"{label}: " if label else ""
    for name, s in [("all", r), *r["by_length"].items()]:
        if s["relations"] == 0:
            continue
        lines.append(f"{head}{name:>7}: {s['relations']:6d} relations, translation {s['translation_m']['mean']:.3f} "
                     f"+- {s['translation_m']['std']:.3f} m, rotation {s['rotation_deg']['mean']:.2f} +- {s['rotation_deg']['std']:.2f} deg")
    return "\n".join(lines)
