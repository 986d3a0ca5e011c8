"""Planar scan registration for 2D lasers: point-to-line ICP against a local map of recent scans.

KISS-ICP is built for dense 3D sweeps; a planar laser gives tens to a few hundred returns, and a
point-to-point fit on so few points jitters (on the CARMEN logs its short-relation error was 3x the
wheels').  This matcher is the 2D path of every ``kiss-icp`` egomotion on scans (kiss-icp's
own pipeline on scans stays available as ``OdometryConfig(scan_matcher="kiss-icp")``).

How it decides, frame by frame:

1. **Points.**  The scan's returns within [min range, max range].  Its density sets the scales:
   ``spacing`` = median distance between neighbouring returns; the final correspondence scale
   sigma = clip(2 x spacing, 0.03, 0.3) m.
2. **Map.**  The last ``scan_map_scans`` scans in the world frame (and every scan of the last
   ``scan_map_seconds``, up to ``scan_map_max_scans``), each point with the normal
   of the line through its neighbouring beams (PCA over +-2 beams, only across gaps below
   ``max(4 x spacing, range / 4)``, and only where the beams lie on a line); an isolated return (a leg, a pole) has no line and is matched point-to-point.
3. **Guess and prior.**  The prior increment: the wheels' (odometry poses of consecutive frames) where the
   method has them, else the constant-velocity prediction (an exponential average of the trusted
   increments' velocities, ``scan_velocity_alpha``, times the time step; no motion after a frame whose
   registration failed).  The wheels' increment enters the fit as a prior factor whose covariance grows
   with the increment (``wheel_sigma``); without wheels the constant-velocity prediction does, with a
   sigma growing with the time step (``scan_motion_sigma``, steps up to 0.5 s: at keyframe rates the
   prediction means little and is only a guess; nor before a velocity is known).  A degenerate frame's increment is trusted there: the
   prior held its unobserved direction.
4. **Fit.**  Gauss-Newton on (x, y, yaw) with a Cauchy kernel, the correspondence scale shrinking
   0.5 m -> 0.2 m -> sigma (correspondences farther than 3 sigma are dropped).
5. **Degeneracy.**  The fit's information matrix (yaw scaled by the scan's median range so all three
   directions are in metres) is split into eigen-directions; a direction whose eigenvalue is below
   ``scan_degeneracy_ratio`` of the largest is not observed (a corridor's axis).  Along it the prior is
   kept and the fit moves only in the observed directions; the frame is marked (valid=False, reason
   "degenerate ...") and the run goes on.  Fewer than ``scan_min_points`` returns: the prior alone, marked.
6. **Checks.**  The fitted increment must be plausible (max speed, max yaw rate), agree with a wheel
   prior within ``0.3 m + 0.5 |d|`` and ``10 deg + 0.5 |dyaw|``, and at least ``min_inlier_fraction`` of
   the points must land within 3 sigma of the map.  Without wheels, a failed check (or, between scans more
   than 0.5 s apart, an overlap below ``retry_below_fraction``) first retries from the best-overlapping
   of no motion, yaw offsets and forward offsets (``scan_yaw_search_deg``, ``scan_forward_search_m``;
   keyframe logs turn 30-45 deg between scans), keeping the best fit.
   A frame that still fails takes the prior, marked; only with ``on_failure="stop"`` and no wheel prior
   does the run stop there.
"""

from __future__ import annotations

import time

import numpy as np

from ..readers.base import Frame, SourceError
from .base import FrameOdometry, OdometryConfig, OdometryFailure

#: Steps longer than this (seconds) come from keyframe logs: the constant-velocity prediction is then
#: only a guess (no prior factor), and a poor fit is retried from other guesses.
KEYFRAME_STEP_S = 0.5
#: The speed and yaw-rate limits take a step at least this long (seconds): shorter steps between 2D scans
#: are the logger's, not the laser's (intel.clf writes a third of its scans within 10 ms of the one before).
MIN_CHECK_STEP_S = 0.05


def se2_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 SE(3) matrix of a planar pose (metres, radians)."""
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


def se2_of(T: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of a 4x4 pose (its planar part)."""
    return np.array([T[0, 3], T[1, 3], np.arctan2(T[1, 0], T[0, 0])])


def scan_normals(points: np.ndarray, max_gap_m, half_window: int = 2) -> np.ndarray:
    """(N, 2) unit normals of an angle-ordered scan's points from the beams around each (PCA over
    +-half_window beams that are within ``max_gap_m`` of their neighbour); NaN where a point has no line."""
    n = len(points)
    out = np.full((n, 2), np.nan)
    if n < 3:
        return out
    limit = np.broadcast_to(np.asarray(max_gap_m, float), (n,))
    gap = np.linalg.norm(np.diff(points, axis=0), axis=1) <= np.minimum(limit[:-1], limit[1:])  # link i <-> i+1
    # Collect, for each point, the neighbours reachable through unbroken links.
    idx = np.arange(n)
    members = [idx]
    ok_left = np.ones(n, bool)
    ok_right = np.ones(n, bool)
    for k in range(1, half_window + 1):
        left = idx - k
        ok_left = ok_left & (left >= 0) & np.r_[False, gap][np.clip(left + 1, 0, n - 1)]
        right = idx + k
        ok_right = ok_right & (right < n) & np.r_[gap, False][np.clip(right - 1, 0, n - 1)]
        members.append(np.where(ok_left, np.clip(left, 0, n - 1), idx))
        members.append(np.where(ok_right, np.clip(right, 0, n - 1), idx))
    M = np.stack(members, axis=1)  # (n, 2w+1) neighbour indices (self where unreachable)
    count = 1 + sum((M[:, j] != idx).astype(int) for j in range(1, M.shape[1]))
    nb = points[M]  # (n, w, 2)
    mean = nb.mean(axis=1, keepdims=True)
    d = nb - mean
    cxx, cxy, cyy = (d[..., 0] ** 2).sum(1), (d[..., 0] * d[..., 1]).sum(1), (d[..., 1] ** 2).sum(1)
    # Smallest-eigenvalue eigenvector of [[cxx, cxy], [cxy, cyy]] = the line's normal.
    ang = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # direction of the line
    normal = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
    tr = cxx + cyy
    lam_small = 0.5 * (tr - np.sqrt((cxx - cyy) ** 2 + 4 * cxy**2))
    # A line needs 3+ points and little spread across it.
    good = (count >= 3) & (lam_small <= 0.01 * np.maximum(tr, 1e-12))
    out[good] = normal[good]
    return out


def median_spacing(points: np.ndarray) -> float:
    """Median distance between neighbouring returns of an angle-ordered scan, metres."""
    if len(points) < 2:
        return 0.1
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    d = d[d > 0]
    return float(np.median(d)) if d.size else 0.1


class BeamView:
    """One scan's beams (angle-sorted ranges) at its sensor pose, to tell whether a point lies in the free
    space that scan saw: both beams either side of the point's bearing returned from well beyond it, so the
    laser looked through where the point is.  A point of the static structure is never looked through; a
    walker's return is, by the scans taken before it stepped there and after it left."""

    def __init__(self, angles: np.ndarray, ranges: np.ndarray, pose_xyyaw: np.ndarray, max_range_m: float, half_window: int = 1):
        self.half_window = max(1, int(half_window))
        order = np.argsort(angles)
        self.a = np.asarray(angles, float)[order]
        r = np.asarray(ranges, float)[order]
        self.r = np.where(np.isfinite(r) & (r > 0) & (r <= max_range_m), r, np.inf)  # no return: unknown, not free
        self.step = float(np.median(np.diff(self.a))) if len(self.a) > 1 else 0.0
        self.pose = np.asarray(pose_xyyaw, float)

    def seen_through(self, world: np.ndarray, margin_m: float, margin_frac: float) -> np.ndarray:
        """(N,) bool: which world points (N, 2) this scan saw through by more than ``margin_m + margin_frac x range``."""
        if len(world) == 0 or len(self.a) < 2:
            return np.zeros(len(world), bool)
        x, y, yaw = self.pose
        dx, dy = world[:, 0] - x, world[:, 1] - y
        c, s = np.cos(yaw), np.sin(yaw)
        u, v = c * dx + s * dy, -s * dx + c * dy
        rho = np.hypot(u, v)
        b = self.a[0] - 0.5 * self.step + np.mod(np.arctan2(v, u) - self.a[0] + 0.5 * self.step, 2 * np.pi)
        j = np.searchsorted(self.a, b)
        top = len(self.a) - 1
        # Every beam within half_window of the bearing must have looked past the point: at a grazing wall the
        # beams either side return from far apart, and a small pose error would else put a wall point in front.
        r = self.r
        beyond = r[np.minimum(j, top)]
        for k in range(1, self.half_window + 1):
            beyond = np.minimum(beyond, np.minimum(r[np.maximum(j - k, 0)], r[np.minimum(j + k - 1, top)]))
        inside = b <= self.a[-1] + 0.5 * self.step
        with np.errstate(invalid="ignore"):
            return inside & np.isfinite(beyond) & (beyond > rho * (1 + margin_frac) + margin_m)


class ScanRegistration2D:
    """Point-to-line ICP of 2D scans against a local map, one :meth:`register` call per frame.

    Same interface as :class:`trackcmp.odometry.kiss.KissOdometry`: ``register(frame, prior=None)``
    returns a :class:`~trackcmp.odometry.base.FrameOdometry` with the sensor pose in the world (the
    first frame's sensor frame).  prior: the wheels' increment T_{prev,cur} (4x4, sensor frame) or None.
    """

    def __init__(self, config=None, scan_max_range_m: float | None = None):
        self.config = c = config or OdometryConfig()
        self.max_range_m = float(c.max_range_m or scan_max_range_m or 50.0)
        self.min_range_m = float(c.min_range_m)
        self.pose = np.eye(4)
        self.last_delta = np.eye(4)
        self._last_time: float | None = None
        self._last_valid = True
        self._last_trusted = True  # the last increment may be extrapolated (valid, or degenerate and held by a prior)
        self._vel: np.ndarray | None = None  # averaged (x, y, yaw) per second of the trusted increments
        self._map: list[list] = []  # [world points, world normals, time, BeamView, keyframe?] per scan
        self._key_pose: np.ndarray | None = None
        self._keyframes_made = 0
        from collections import deque

        self._steps: deque = deque(maxlen=21)  # the last time steps, to tell a keyframe log
        self.pruned_points = 0  # map points dropped by the change test (they moved)
        self.masked_points = 0  # returns left out of the fit by the change test (in a map scan's free space)
        self.frames = 0
        self.voxel_size_m = 0.0  # (for messages shared with KissOdometry)

    # -- map ---------------------------------------------------------------------------------
    # Each map entry: [world points, world normals, time, BeamView, keyframe?].  The keyframe (the last
    # scan at which the sensor had moved scan_keyframe_m / scan_keyframe_deg from the one before) stays in
    # the map beyond the sliding window, so a sensor that stands still keeps registering against the
    # scan it started from (its static structure) rather than against its own recent, drifting copies.
    def _map_arrays(self, time_s: float | None = None):
        """Map points, normals, weights and k-d tree.  A point's weight grows with how long it has stood
        the change test (``scan_persist_s``): a walker's returns of a moment ago are not yet looked
        through, and would pull the fit.  The keyframe weighs as much as the rest together, so that a still
        sensor returns to its first scan once the walkers in it have been looked through.  Uniform weights
        while the sensor moves."""
        P = np.concatenate([m[0] for m in self._map])
        N = np.concatenate([m[1] for m in self._map])
        tau = self.config.scan_persist_s if self.config.scan_change_test else 0.0
        # Only while the sensor stands (:meth:`_standing`): on a moving sensor the recent scans are the ones
        # that fit best (freiburg-079-corrected registered alone: ATE 0.35 m over 1,500 scans with uniform
        # weights, a failure at scan 1,410 with these).
        if tau > 0 and time_s is not None and self._standing(time_s):
            w = [float(np.clip((time_s - m[2]) / tau, 0.05, 1.0)) for m in self._map]
            others = sum(wk for wk, m in zip(w, self._map) if not m[4])
            share = self.config.scan_keyframe_share
            key_w = max(1.0, others * share / (1.0 - share))
            w = [key_w if m[4] else wk for wk, m in zip(w, self._map)]  # the keyframe's share of the say
            W = np.concatenate([np.full(len(m[0]), wk) for wk, m in zip(w, self._map)])
        else:
            W = np.ones(len(P))
        from scipy.spatial import cKDTree

        return P, N, W, cKDTree(P, balanced_tree=False, compact_nodes=False)  # built every frame: build fast

    def _add_to_map(self, pts: np.ndarray, normals: np.ndarray, pose: np.ndarray, time_s: float, beams, trusted: bool) -> None:
        c = self.config
        R, t = pose[:2, :2], pose[:2, 3]
        key = trusted and self._keyframe_due(pose)
        if key:
            for m in self._map:
                m[4] = False
            self._key_pose = pose.copy()
            self._keyframes_made += 1
        self._map.append([pts @ R.T + t, normals @ R.T, time_s, beams, key])
        # Keep the last scan_map_scans scans, and those of the last scan_map_seconds up to scan_map_max_scans,
        # and the keyframe.
        keep = c.scan_map_scans
        while keep < min(len(self._map), c.scan_map_max_scans) and time_s - self._map[-keep - 1][2] <= c.scan_map_seconds:
            keep += 1
        old = len(self._map) - keep
        if old > 0:
            self._map = [m for m in self._map[:old] if m[4]] + self._map[old:]

    def _standing(self, time_s: float) -> bool:
        """Whether the sensor stands: still at its first keyframe, or at its keyframe for ``scan_persist_s``."""
        if self._keyframes_made <= 1:
            return True
        key_t = max((m[2] for m in self._map if m[4]), default=None)
        return key_t is not None and time_s - key_t >= self.config.scan_persist_s

    def _keyframe_due(self, pose: np.ndarray) -> bool:
        if self._key_pose is None:
            return True
        d = se2_of(np.linalg.inv(self._key_pose) @ pose)
        return bool(np.hypot(d[0], d[1]) > self.config.scan_keyframe_m or abs(np.degrees(d[2])) > self.config.scan_keyframe_deg)

    def _moving_in_map(self, world: np.ndarray) -> np.ndarray:
        """(N,) bool: which world points lie where a map scan looked through (the change test), tested
        against every scan of the map at once where they share their beams' angles (one laser's do)."""
        c = self.config
        views = [m[3] for m in self._map]
        if not views or len(world) == 0:
            return np.zeros(len(world), bool)
        a0 = views[0].a
        if any(v.a.shape != a0.shape or not np.array_equal(v.a, a0) for v in views[1:]) or len(a0) < 2:
            out = np.zeros(len(world), bool)
            for v in views:
                out |= v.seen_through(world, c.scan_change_margin_m, c.scan_change_margin_frac)
            return out
        P = np.stack([v.pose for v in views])  # (S, 3)
        R = np.stack([v.r for v in views])  # (S, beams)
        step, top = views[0].step, len(a0) - 1
        dx, dy = world[None, :, 0] - P[:, 0, None], world[None, :, 1] - P[:, 1, None]
        cs, sn = np.cos(P[:, 2])[:, None], np.sin(P[:, 2])[:, None]
        u, v = cs * dx + sn * dy, -sn * dx + cs * dy
        rho = np.hypot(u, v)
        bearing = a0[0] - 0.5 * step + np.mod(np.arctan2(v, u) - a0[0] + 0.5 * step, 2 * np.pi)
        j = np.searchsorted(a0, bearing.ravel()).reshape(bearing.shape)
        rows = np.arange(len(views))[:, None]
        beyond = R[rows, np.minimum(j, top)]
        for k in range(1, c.scan_change_beams + 1):
            beyond = np.minimum(beyond, np.minimum(R[rows, np.maximum(j - k, 0)], R[rows, np.minimum(j + k - 1, top)]))
        inside = bearing <= a0[-1] + 0.5 * step
        with np.errstate(invalid="ignore"):
            hit = inside & np.isfinite(beyond) & (beyond > rho * (1 + c.scan_change_margin_frac) + c.scan_change_margin_m)
        return hit.any(axis=0)

    def _prune_map(self, beams) -> None:
        """Drop the map points the new scan looked through: what was there has moved."""
        c = self.config
        sizes = [len(m[0]) for m in self._map]
        if not sizes:
            return
        gone_all = beams.seen_through(np.concatenate([m[0] for m in self._map]), c.scan_change_margin_m, c.scan_change_margin_frac)
        if not gone_all.any():
            return
        for m, gone in zip(self._map, np.split(gone_all, np.cumsum(sizes)[:-1])):
            if gone.any() and (~gone).sum() >= 3:
                m[0], m[1] = m[0][~gone], m[1][~gone]
                self.pruned_points += int(gone.sum())

    # -- fit ---------------------------------------------------------------------------------
    def _fit(self, src: np.ndarray, guess: np.ndarray, tree, mapP, mapN, sigma_final: float, r_scale: float,
             prior_info: np.ndarray | None = None, wide: bool = False, mapW: np.ndarray | None = None):
        """Gauss-Newton from ``guess`` (x, y, yaw world pose); returns (x, y, yaw), inlier fraction,
        degenerate eigen-directions (list of unit 3-vectors in scaled coordinates).

        prior_info: 3x3 information matrix (world x, y, yaw) of a prior centred on ``guess`` (the wheels, or
        the constant-velocity prediction): the fit then minimises scan residuals / point sigma^2 + the
        prior's Mahalanobis term, so that directions the scan barely observes stay near the prior.  Without
        it, unobserved directions are frozen at the guess (projection onto the observed eigen-directions).
        wide: start from the widest correspondence scale even with a prior (a constant-velocity guess is
        not good to centimetres as the wheels' is).
        """
        c = self.config
        x0 = guess.astype(float).copy()
        x = x0.copy()
        point_var = c.scan_point_sigma_m**2
        S = np.array([1.0, 1.0, 1.0 / r_scale])  # z = x / S: yaw times the median range, metres
        degenerate: list = []
        stages = (max(0.5, 2 * sigma_final), max(0.2, sigma_final), sigma_final)
        if prior_info is not None and not wide:
            stages = stages[1:]  # a wheel guess is good to centimetres: no need for the widest stage
        for sigma in stages:
            for _ in range(8):
                cth, sth = np.cos(x[2]), np.sin(x[2])
                rp = src @ np.array([[cth, -sth], [sth, cth]]).T
                p = rp + x[:2]
                d, j = tree.query(p, k=1, distance_upper_bound=3 * sigma)
                ok = np.isfinite(d)
                if ok.sum() < 3:
                    return x, 0.0, degenerate
                pp, rr, q, n = p[ok], rp[ok], mapP[j[ok]], mapN[j[ok]]
                diff = pp - q
                # Point-to-line where the map point lies on a line; an isolated map point (a leg, a pole)
                # is matched point-to-point, through the unit vector of its residual.
                line = np.isfinite(n[:, 0])
                dist = np.hypot(diff[:, 0], diff[:, 1])
                nn = np.where(line[:, None], n, diff / np.maximum(dist, 1e-9)[:, None])
                r = (diff * nn).sum(1)
                J = np.column_stack([nn[:, 0], nn[:, 1], -nn[:, 0] * rr[:, 1] + nn[:, 1] * rr[:, 0]])
                w = 1.0 / (1.0 + (r / sigma) ** 2)  # Cauchy kernel
                # Which directions the scan observes is a matter of geometry (the kernel's weights only);
                # the map's weights (how long a point has stood the change test) say whom to trust.
                Hs = np.outer(S, S) * ((J * w[:, None]).T @ J)  # in scaled coordinates z = x / S (yaw as metres at the median range)
                evals, evecs = np.linalg.eigh(Hs)
                lam_max = max(evals[-1], 1e-12)
                observed = evals >= c.scan_degeneracy_ratio * lam_max
                if mapW is not None:  # relative weights: the scan's total say against a prior is kept
                    wm = mapW[j[ok]]
                    w = w * (wm / wm.mean())
                H = (J * w[:, None]).T @ J
                g = (J * w[:, None]).T @ r
                if prior_info is not None:
                    dx = x - x0
                    dx[2] = np.angle(np.exp(1j * dx[2]))
                    step = -np.linalg.solve(H / point_var + prior_info, g / point_var + prior_info @ dx)
                else:
                    # Solve in the observed eigen-directions only; the unobserved keep the guess's value.
                    V = evecs[:, observed]
                    Hw = V.T @ (np.outer(S, S) * H) @ V
                    step = S * (V @ np.linalg.solve(Hw, -(V.T @ (S * g)))) if V.shape[1] else np.zeros(3)
                x = x + step
                degenerate = [evecs[:, i] for i in range(3) if not observed[i]]
                if np.abs(step[:2]).max() < 5e-4 and abs(step[2]) < 5e-5:
                    break
        cth, sth = np.cos(x[2]), np.sin(x[2])
        p = src @ np.array([[cth, -sth], [sth, cth]]).T + x[:2]
        d, _ = tree.query(p, k=1, distance_upper_bound=3 * sigma_final)
        return x, float(np.mean(np.isfinite(d))), degenerate

    # -- per frame ---------------------------------------------------------------------------
    def register(self, frame: Frame, prior: np.ndarray | None = None):
        t0 = time.perf_counter()
        c = self.config
        i = frame.index
        dt = None if self._last_time is None else frame.time_s - self._last_time
        if dt is not None and not dt > 0:
            raise SourceError(f"frame {i}: time {frame.time_s} s is not after the previous frame's {self._last_time} s")
        pts3 = frame.returns()
        rng = np.hypot(pts3[:, 0], pts3[:, 1])
        keep = (rng <= self.max_range_m) & (rng >= self.min_range_m)
        src = full = pts3[keep, :2]
        spacing = median_spacing(src)
        # Neighbouring beams belong to one surface up to 4 x the median spacing, or a quarter of the range
        # (far returns on a wall seen at a grazing angle are spread out; the line test rejects corners).
        normals = scan_normals(src, max_gap_m=np.maximum(max(4 * spacing, 0.05), 0.25 * np.hypot(src[:, 0], src[:, 1])))
        # The guess: the wheels' increment, else constant velocity scaled to this time step.
        if prior is not None:
            delta_guess, prior_kind = np.asarray(prior, float), "wheel odometry"
        elif self._last_valid or (self._last_trusted and c.scan_motion_sigma is not None):
            delta_guess = self.last_delta
            if dt is not None and self._vel is not None:
                delta_guess = se2_matrix(*(self._vel * dt))
            prior_kind = "constant velocity"
        else:
            # After a marked frame its increment is not trusted: extrapolating it compounds the error.
            delta_guess, prior_kind = np.eye(4), "no-motion"
        guess_pose = self.pose @ delta_guess
        degenerate = False  # registered, with the prior holding the directions the scan leaves unobserved
        # The change test is for registration alone: a wheel prior holds the fit against what moves (and on
        # the raw fr079 log the test cost rotation accuracy: 1.33 against 1.05 deg on relations <= 2 s).
        change = c.scan_change_test and prior is None
        # Nor on a keyframe log (its recent steps' median over KEYFRAME_STEP_S), nor across such a step: what
        # looked through what is then no short-window change, and the guess too poor to test at (on
        # intel-corrected the test stopped registration alone at scan 218, then 783).
        if dt is not None:
            self._steps.append(dt)
        keyframe_log = bool(self._steps) and float(np.median(self._steps)) > KEYFRAME_STEP_S
        change = change and not keyframe_log and not (dt is not None and dt > KEYFRAME_STEP_S)
        # And only while the sensor stands: it has not left its first keyframe, or has not moved
        # scan_keyframe_m / scan_keyframe_deg for scan_persist_s.  On a moving robot with a narrow laser the
        # test left too little to register (the person-following bag, 2,000 scans: 533 marked against 118,
        # and a path of 243 m against 133).
        change = change and self._standing(frame.time_s)
        if not self._map:  # the first frame defines the world
            new_pose, valid, reason, inliers = self.pose, True, "", 1.0
            if len(src) == 0:
                valid, reason = False, "no returns in range"
        elif len(src) < c.scan_min_points:
            new_pose, valid, inliers = guess_pose, False, float("nan")
            reason = (f"only {len(src)} returns within {self.min_range_m:g}-{self.max_range_m:g} m "
                      f"(at least {c.scan_min_points} are needed): the {prior_kind} prior is used")
        else:
            slow = dt is not None and dt > KEYFRAME_STEP_S  # keyframe logs: the constant-velocity guess means little
            if change and not slow:
                # The change test at the guess: returns where a map scan looked through are something that
                # moved there (a walker); they pull the fit, so they are left out of it and of the map.  And
                # the map points this scan looks through are gone (the wall now seen behind where a walker
                # stood would otherwise pair with the walker's old returns).
                self._prune_map(BeamView(frame.angles_rad, frame.ranges_m, se2_of(guess_pose), self.max_range_m, c.scan_change_beams))
                gR, gt = guess_pose[:2, :2], guess_pose[:2, 3]
                moving = self._moving_in_map(full @ gR.T + gt)
                if (~moving).sum() >= c.scan_min_points:
                    self.masked_points += int(moving.sum())
                    src, full, normals = full[~moving], full[~moving], normals[~moving]
            mapP, mapN, mapW, tree = self._map_arrays(frame.time_s if change else None)
            if len(src) > c.scan_max_points:
                # Register an even subset of a dense scan (the map keeps every return): the fit's cost
                # is its nearest-neighbour queries, and a few hundred returns constrain a planar pose.
                src = src[:: int(np.ceil(len(src) / c.scan_max_points))]
            sigma = float(np.clip(2 * spacing, 0.03, 0.3))
            r_scale = float(max(np.median(np.hypot(src[:, 0], src[:, 1])), 1.0))
            info, wide = (self._prior_info(prior) if prior is not None else None), False
            if (prior is None and c.scan_motion_sigma is not None and prior_kind == "constant velocity" and self._vel is not None
                    and dt is not None and not slow):
                info, wide = self._motion_info(dt), True
            x, inliers, degen = self._fit(src, se2_of(guess_pose), tree, mapP, mapN, sigma, r_scale, info, wide, mapW)
            fail = self._check(x, guess_pose, prior, dt, inliers)
            if prior is None and (fail or (slow and inliers < c.retry_below_fraction)):
                # No wheels: the constant-velocity guess may be far off (a turn starts or stops; keyframe
                # logs turn 45 deg between scans).  Rank no motion, yaw offsets and forward offsets by how
                # well the scan overlaps the map from there, fit from the best few, keep the best fit.
                best = (-1.0 if fail else inliers, x, degen)
                guesses = sorted(self._other_guesses(guess_pose), key=lambda g: -self._overlap(src, g, tree, max(3 * sigma, 0.5)))
                for g in guesses[: c.scan_retries]:
                    xb, ib, db = self._fit(src, se2_of(g), tree, mapP, mapN, sigma, r_scale, mapW=mapW)
                    if ib > best[0] and not self._check(xb, g, None, dt, ib):
                        best = (ib, xb, db)
                inliers, x, degen = best
                inliers = max(inliers, 0.0)
                fail = self._check(x, guess_pose, None, dt, inliers)
            if fail:
                if c.on_failure == "stop" and prior is None:
                    raise OdometryFailure(i, fail)
                new_pose, valid, reason = guess_pose, False, f"{fail}: the {prior_kind} prior is used"
            else:
                new_pose = se2_matrix(*x)
                valid, reason = True, ""
                if degen:
                    dirs = ", ".join(_direction_name(v) for v in degen)
                    valid, degenerate, reason = False, True, f"degenerate scan geometry (unobserved: {dirs}): the {prior_kind} prior is kept there"
        delta = np.linalg.inv(self.pose) @ new_pose
        if len(full):
            beams = BeamView(frame.angles_rad, frame.ranges_m, se2_of(new_pose), self.max_range_m, c.scan_change_beams)
            if change and valid:
                self._prune_map(beams)
            self._add_to_map(full, normals, new_pose, frame.time_s, beams, valid or degenerate)
        self.last_delta = delta
        self._last_trusted = valid or degenerate
        if dt is not None and self._last_trusted:
            v = se2_of(delta) / dt
            a = c.scan_velocity_alpha
            self._vel = v if self._vel is None else (1 - a) * self._vel + a * v
        elif not self._last_trusted:
            self._vel = None
        self._last_valid = valid
        self.pose = new_pose
        self._last_time = frame.time_s
        self.frames += 1
        return FrameOdometry(i, frame.time_s, new_pose.copy(), valid, reason, int(len(src)), float(inliers), time.perf_counter() - t0)

    def _prior_info(self, prior: np.ndarray) -> np.ndarray:
        """Information matrix (world x, y, yaw) of a wheel increment, from ``config.wheel_sigma``."""
        s_xy, s_xy_m, s_yaw, s_yaw_rad = self.config.wheel_sigma
        p = se2_of(prior)
        dist = float(np.hypot(p[0], p[1]))
        sig_xy = s_xy + s_xy_m * dist
        sig_yaw = s_yaw + s_yaw_rad * abs(p[2])
        yaw = np.arctan2(self.pose[1, 0], self.pose[0, 0])
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        info = np.zeros((3, 3))
        info[:2, :2] = R @ np.diag([1 / sig_xy**2, 1 / sig_xy**2]) @ R.T
        info[2, 2] = 1 / sig_yaw**2
        return info

    def _motion_info(self, dt: float) -> np.ndarray:
        """Information matrix (world x, y, yaw) of the constant-velocity prediction over ``dt`` seconds
        (``config.scan_motion_sigma``: xy m, xy m per second, yaw rad, yaw rad per second)."""
        s_xy, s_xy_s, s_yaw, s_yaw_s = self.config.scan_motion_sigma
        return np.diag([1 / (s_xy + s_xy_s * dt) ** 2] * 2 + [1 / (s_yaw + s_yaw_s * dt) ** 2])

    def _check(self, x, guess_pose, prior, dt, inliers) -> str | None:
        c = self.config
        if not np.all(np.isfinite(x)):
            return "registration returned a non-finite pose"
        delta = se2_of(np.linalg.inv(self.pose) @ se2_matrix(*x))
        dist, ang = float(np.hypot(delta[0], delta[1])), abs(float(delta[2]))
        if dt is not None:
            dt = max(dt, MIN_CHECK_STEP_S)
        if dt is not None and dist > c.max_speed_mps * dt:
            return f"implausible jump of {dist:.2f} m in {dt:.3f} s"
        if dt is not None and ang > c.max_yaw_rate_rad_s * dt:
            return f"implausible rotation of {np.degrees(ang):.1f} deg in {dt:.3f} s"
        if prior is not None:
            p = se2_of(prior)
            dev = se2_of(np.linalg.inv(guess_pose) @ se2_matrix(*x))
            if np.hypot(dev[0], dev[1]) > 0.3 + 0.5 * np.hypot(p[0], p[1]) or abs(dev[2]) > np.radians(10) + 0.5 * abs(p[2]):
                return (f"registration disagrees with the wheels by {np.hypot(dev[0], dev[1]):.2f} m / "
                        f"{np.degrees(abs(dev[2])):.1f} deg")
        if inliers < c.min_inlier_fraction:
            return (f"registration did not converge onto the map: {100 * inliers:.0f}% of the points lie on it "
                    f"(need {100 * c.min_inlier_fraction:.0f}%)")
        return None

    @staticmethod
    def _overlap(src, pose, tree, radius) -> float:
        p = src @ pose[:2, :2].T + pose[:2, 3]
        d, _ = tree.query(p, k=1, distance_upper_bound=radius)
        return float(np.mean(np.isfinite(d)))

    def _other_guesses(self, guess_pose):
        yield self.pose.copy()
        for deg in self.config.scan_yaw_search_deg:
            yield guess_pose @ se2_matrix(0.0, 0.0, np.radians(deg))
            yield self.pose @ se2_matrix(0.0, 0.0, np.radians(deg))
        for dx in self.config.scan_forward_search_m:
            yield guess_pose @ se2_matrix(dx, 0.0, 0.0)


def _direction_name(v: np.ndarray) -> str:
    """Say which motion a (scaled) eigen-direction is mostly: along x, along y or yaw."""
    k = int(np.argmax(np.abs(v)))
    return ("translation along x", "translation along y", "yaw")[k]
