"""Is a run's trajectory to be trusted?  Per-frame registration quality and the rule that calls a run
unreliable, so that no wrong trajectory passes silently (``trackcmp odometry`` warns, and exits non-zero
under ``--on-failure stop``).

Per frame (``quality.txt`` of ``trackcmp odometry``): whether it is trusted (a marked frame: failed,
degenerate or held by a prior), the share of its points that landed on the map (``inlier_fraction``,
within 3 sigma), and its points.  A frame is **bad** when it is marked, or when fewer than
:data:`MIN_INLIERS` of its points land on the map.

A run is **unreliable** when any of:

* at least :data:`MAX_BAD_SHARE` of its frames are bad;
* it registered scans alone on a sparse keyframe log: a median step of more than
  :data:`KEYFRAME_STEP_S` between scans (the CARMEN corrected logs keep a scan every 0.5-1 m or so,
  2-3 s apart; the constant-velocity prediction then means nothing, and each scan is matched
  from a search over guesses, which picks a wrong one often enough to ruin the trajectory);
* its poses lie more than :data:`MAX_ATE_M` from the recording's reference poses (ATE), where it has them.

The thresholds were set on the shared data (2026-12-25): the aces and intel corrected logs (ATE 36 m and
15 m) are sparse keyframe logs with 5-12 % bad frames; the static laser bags have none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: A frame with fewer of its points on the map than this is bad.
MIN_INLIERS = 0.7
#: A run with at least this share of bad frames is unreliable.
MAX_BAD_SHARE = 0.10
#: Registration alone on scans with a median step longer than this (seconds) is unreliable (keyframe logs).
KEYFRAME_STEP_S = 0.5
#: A run farther than this from the reference (ATE, metres) is unreliable.
MAX_ATE_M = 1.0


@dataclass
class Quality:
    """The verdict on a run: per-frame ``bad`` flags, and why the run is unreliable (empty: it is not)."""

    bad: np.ndarray
    times_s: np.ndarray
    reasons: list = field(default_factory=list)

    @property
    def unreliable(self) -> bool:
        return bool(self.reasons)

    @property
    def bad_share(self) -> float:
        return float(self.bad.mean()) if len(self.bad) else 0.0

    def where(self, most: int = 3) -> str:
        """Where the bad frames lie: the longest stretches of them (gaps of up to 2 good frames bridged)."""
        idx = np.flatnonzero(self.bad)
        if not idx.size:
            return "none"
        runs, start, prev = [], idx[0], idx[0]
        for i in idx[1:]:
            if i - prev > 3:
                runs.append((start, prev))
                start = i
            prev = i
        runs.append((start, prev))
        runs.sort(key=lambda r: -(self.bad[r[0]:r[1] + 1].sum()))
        t0 = self.times_s[0] if len(self.times_s) else 0.0
        out = [f"frames {a}-{b} ({self.times_s[a] - t0:.0f}-{self.times_s[b] - t0:.0f} s, {int(self.bad[a:b + 1].sum())} bad)" if b > a
               else f"frame {a} ({self.times_s[a] - t0:.0f} s)" for a, b in runs[:most]]
        more = f", and {len(runs) - most} more stretches" if len(runs) > most else ""
        return ", ".join(out) + more

    def to_dict(self) -> dict:
        return {"unreliable": self.unreliable, "reasons": list(self.reasons), "bad_frames": int(self.bad.sum()),
                "bad_share": self.bad_share, "where": self.where(),
                "rule": {"min_inliers": MIN_INLIERS, "max_bad_share": MAX_BAD_SHARE, "keyframe_step_s": KEYFRAME_STEP_S,
                         "max_ate_m": MAX_ATE_M}}


def frame_quality(result) -> tuple[np.ndarray, np.ndarray]:
    """(inlier fraction, bad) per frame of a :class:`~trackcmp.odometry.run.OdometryResult` (NaN inliers: not registered)."""
    inl = np.array([s.get("inlier_fraction", np.nan) for s in result.frame_stats], float)
    if len(inl) != len(result):
        inl = np.full(len(result), np.nan)
    with np.errstate(invalid="ignore"):
        bad = ~np.asarray(result.valid, bool) | (inl < MIN_INLIERS)
    if len(bad):
        bad[0] = not result.valid[0]  # the first frame defines the world
    return inl, bad


def assess(result, evaluation: dict | None = None) -> Quality:
    """The verdict on a run (``evaluation``: :func:`trackcmp.odometry.evaluation.evaluate`'s against a reference, if any)."""
    _, bad = frame_quality(result)
    q = Quality(bad=bad, times_s=np.asarray(result.times_s, float))
    registered = str(result.method).startswith("kiss-icp")
    if registered and len(bad) > 1 and q.bad_share >= MAX_BAD_SHARE:
        q.reasons.append(f"{100 * q.bad_share:.1f} % of the frames are bad (the rule: under {100 * MAX_BAD_SHARE:.0f} %)")
    if result.method == "kiss-icp" and len(result) > 2:
        step = float(np.median(np.diff(result.times_s)))
        if step > KEYFRAME_STEP_S:
            q.reasons.append(f"scans registered without wheels on a sparse keyframe log (a median {step:.1f} s between scans, "
                             f"over {KEYFRAME_STEP_S:g} s): scan registration does not suit it (README: which recordings suit it); "
                             "with wheels give --egomotion kiss-icp+odometry or odometry, with reference poses --egomotion recording")
    if registered and evaluation and evaluation.get("against") == "reference" and evaluation.get("ate_m", 0) > MAX_ATE_M:
        q.reasons.append(f"it lies {evaluation['ate_m']:.2f} m from the reference poses (ATE; the rule: within {MAX_ATE_M:g} m)")
    return q


def warning(quality: dict, frames: int) -> str:
    """The warning line of an unreliable run (``quality``: :meth:`Quality.to_dict`)."""
    return (f"warning: this trajectory is unreliable: {'; '.join(quality['reasons'])}.  Bad frames: {quality['bad_frames']} of "
            f"{frames} ({100 * quality['bad_share']:.1f} %: marked, or under {100 * MIN_INLIERS:.0f} % of the points on the map), "
            f"most in {quality['where']}")
