"""Did a 2D laser stand still?  Decided by aligning scans directly against the first scan's static
structure, not by integrating the registration (whose drift a crowd of walkers can pull to decimetres).

The rule (:class:`StillCheck`):

1. **Reference.**  The first scan with at least ``scan_min_points`` returns, its normals as the matcher's.
2. **Checks.**  One scan every ``every_s`` seconds (and the last one) is aligned from the first pose --
   no motion, no velocity, no window of recent scans -- by the matcher's own Gauss-Newton fit
   (:mod:`trackcmp.odometry.scan2d`) against the reference.  Before the fit its returns in the
   reference's free space (where the first scan looked through: something moved there) are left out,
   and the reference points it looks through are dropped for good (the walkers of the first scan).
3. **Decision.**  Still when no check moves the structure it sees within the grid's reach by more than
   the tolerance it is given (``compare`` and ``grids``: half a cell; the reach is the grid's farthest
   cell, from :meth:`trackcmp.geometry.GridGeometry.still_tolerance`'s (metres, radians)) and lands
   at least half its points on the reference (a degenerate fit, such as a corridor's, counts as none).  A check beyond 4 x the tolerance (or landing under half
   its points) ends the checking: the sensor moves.

Cost: one fit per ``every_s`` seconds (1 s): about a tenth of the registration's on a 7.5 Hz laser, nothing once it has moved.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .base import OdometryConfig
from .scan2d import BeamView, ScanRegistration2D, median_spacing, scan_normals


@dataclass
class StillVerdict:
    """The outcome of :class:`StillCheck`: whether the sensor stood still and the evidence."""

    still: bool
    largest_offset_m: float
    largest_turn_deg: float
    checks: int
    tolerance_m: float
    largest_shift_m: float  # how far the worst alignment moves the structure the grid reaches
    worst_time_s: float = float("nan")  # seconds from the first scan of the worst check
    least_inliers: float = 1.0
    why: str = ""

    def describe(self) -> str:
        if self.still:
            return (f"standing still: largest offset {self.largest_offset_m:.3f} m and {self.largest_turn_deg:.2f} deg from the "
                    f"first scan over {self.checks} direct alignments (the structure in reach within {self.largest_shift_m:.3f} m; "
                    f"tolerance {self.tolerance_m:.3f} m, half a cell)")
        return f"moving: {self.why}"

    def to_dict(self) -> dict:
        return asdict(self)


class StillCheck:
    """Feed it every frame (:meth:`add`); :meth:`verdict` says whether the sensor stood still (2D scans)."""

    def __init__(self, tolerance_m: float, tolerance_rad: float, config: OdometryConfig | None = None, *, every_s: float = 1.0,
                 scan_max_range_m: float | None = None):
        self.tolerance_m, self.tolerance_rad = float(tolerance_m), float(tolerance_rad)
        self.config = config or OdometryConfig()
        self.every_s = float(every_s)
        self._reg = ScanRegistration2D(self.config, scan_max_range_m)
        self._ref: tuple | None = None  # (points, normals, BeamView, tree) of the first scan
        self._t0: float | None = None
        self._next_t = 0.0
        self._pending = None  # the latest frame not yet checked (the last one is checked at the verdict)
        self.offsets: list[tuple[float, float, float, float]] = []  # (time from first, metres, radians, inliers)
        self.stopped = False

    def _points(self, frame):
        reg = self._reg
        pts = frame.returns()
        rng = np.hypot(pts[:, 0], pts[:, 1])
        src = pts[(rng <= reg.max_range_m) & (rng >= reg.min_range_m), :2]
        spacing = median_spacing(src)
        normals = scan_normals(src, max_gap_m=np.maximum(max(4 * spacing, 0.05), 0.25 * np.hypot(src[:, 0], src[:, 1])))
        return src, normals, spacing

    def add(self, frame) -> None:
        if self.stopped or frame.kind != "scan":
            return
        if self._ref is None:
            src, normals, _ = self._points(frame)
            if len(src) < self.config.scan_min_points:
                return
            beams = BeamView(frame.angles_rad, frame.ranges_m, np.zeros(3), self._reg.max_range_m)
            self._ref = [src, normals, beams]
            self._t0 = frame.time_s
            self._next_t = frame.time_s + self.every_s
            return
        if frame.time_s >= self._next_t:
            self._check(frame)
            _, _, _, inl, moved = self.offsets[-1] if self.offsets else (0, 0.0, 0.0, 1.0, 0.0)
            # Far beyond the tolerance: the sensor moves, and checking on costs time for nothing.
            self.stopped = moved > 4 * self.tolerance_m or inl < 0.5
            self._next_t = frame.time_s + self.every_s
            self._pending = None
        else:
            self._pending = frame

    def _check(self, frame) -> None:
        from scipy.spatial import cKDTree

        c = self.config
        src, _, spacing = self._points(frame)
        if len(src) < c.scan_min_points:
            return
        refP, refN, beams = self._ref
        if c.scan_change_test:
            # Drop the reference points this scan looks through from the first pose (the walkers of the first
            # scan: the wall behind them, seen now, would otherwise pair with them).  A sensor that moved fails
            # the check whatever this removes.
            gone = BeamView(frame.angles_rad, frame.ranges_m, np.zeros(3), self._reg.max_range_m).seen_through(
                refP, c.scan_change_margin_m, c.scan_change_margin_frac)
            if gone.any() and (~gone).sum() >= c.scan_min_points:
                refP, refN = refP[~gone], refN[~gone]
                self._ref = [refP, refN, beams]
        moving = beams.seen_through(src, c.scan_change_margin_m, c.scan_change_margin_frac) if c.scan_change_test else np.zeros(len(src), bool)
        if (~moving).sum() >= c.scan_min_points:
            src = src[~moving]
        if len(src) > c.scan_max_points:
            src = src[:: int(np.ceil(len(src) / c.scan_max_points))]
        sigma = float(np.clip(2 * spacing, 0.03, 0.3))
        r_scale = float(max(np.median(np.hypot(src[:, 0], src[:, 1])), 1.0))
        x, inliers, degenerate = self._reg._fit(src, np.zeros(3), cKDTree(refP), refP, refN, sigma, r_scale)
        if degenerate:  # a direction the scan does not observe (a corridor's axis) is no evidence of standing still
            inliers = 0.0
        # How far the alignment moves the structure the grid reaches (the reference's points within
        # tolerance_m / tolerance_rad of the sensor): the shift plus the turn at the farthest of them.
        r = np.hypot(refP[:, 0], refP[:, 1])
        reach = min(float(r.max()), self.tolerance_m / self.tolerance_rad) if len(r) else 0.0
        c2, s2 = np.cos(x[2]), np.sin(x[2])
        moved = float(np.hypot(x[0] + (c2 - 1) * reach, x[1] + s2 * reach)) if reach > 0 else float(np.hypot(x[0], x[1]))
        moved = max(moved, float(np.hypot(x[0] + (c2 - 1) * reach, x[1] - s2 * reach)), float(np.hypot(x[0], x[1])))
        self.offsets.append((frame.time_s - self._t0, float(np.hypot(x[0], x[1])), abs(float(x[2])), float(inliers), moved))

    def verdict(self) -> StillVerdict | None:
        """Whether the sensor stood still within the tolerance of its first pose; None before any check."""
        tolerance_m = self.tolerance_m
        if self._pending is not None and not self.stopped:
            self._check(self._pending)
            self._pending = None
        if not self.offsets:
            return None
        t, m, a, inl, moved = (np.array(v) for v in zip(*self.offsets))
        k = int(np.argmax(moved))
        v = StillVerdict(bool((moved <= tolerance_m).all() and (inl >= 0.5).all()), float(m.max()), float(np.degrees(a.max())),
                         len(m), float(tolerance_m), float(moved.max()), float(t[k]), float(inl.min()))
        if not v.still:
            bad = int(np.argmax((moved > tolerance_m) | (inl < 0.5)))
            v.why = (f"{t[bad]:.1f} s after the first scan the direct alignment is {m[bad]:.3f} m / {np.degrees(a[bad]):.2f} deg "
                     f"from it (the structure in reach moved {moved[bad]:.3f} m; tolerance {tolerance_m:.3f} m), with "
                     f"{100 * inl[bad]:.0f} % of the points on it (at least half needed)")
        return v
