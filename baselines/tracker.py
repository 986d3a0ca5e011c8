"""The classical occupancy tracker: background + detect -> associate -> Kalman filter -> rasterise.

Each step (see :class:`trackcmp.tracker.Tracker`):

1. the sensor pose in the tracker's world frame (the sensor frame at ``reset``) is advanced by the
   egomotion, and every track's filter is predicted one frame period ahead;
2. on an observed frame, the static background map is updated; the occupied cells are segmented
   into clusters, clusters mostly made of background are dropped as structure coming into view,
   and the background cells are removed from the rest: those are the detections; detections are
   assigned to tracks (Hungarian on the Mahalanobis distance, chi-square gate); assigned tracks are
   updated, unassigned detections start tentative tracks;
3. track management: a track is confirmed at its ``min_hits``-th detection; a *miss* is counted
   only when the track's predicted centre lies in a visible cell and no detection came, and a
   confirmed track dies after more than ``max_age`` consecutive misses (a tentative one at its
   first miss).  Blanked frames and occlusion are not misses: the track coasts, and is dropped only
   after ``max_coast_frames`` such frames, when its position std exceeds ``max_position_std_m``, or
   when it has left the grid;
4. output: the confirmed tracks drawn (``drawing``), united with the background and
   (``persist_static_occupancy``) with the last-seen occupancy of every cell that no *moving* track
   explains -- so that structure not yet learnt as background, and objects standing still, stay where
   they were -- all in the current sensor frame.  On an observed frame the visible cells are the
   observation itself, and only the tracks not seen in it are drawn (``draw_updated_tracks`` draws all).

Drawing ``template`` (the default, issue 43): every track keeps a *shape template*, the cells it was
seen to occupy at each update, accumulated (decayed counts) in its own frame -- centred on its
position, turned with its velocity heading above ``heading_min_speed_mps`` -- and the moving tracks
are drawn at their predicted pose: the template cells seen in at least ``template_min_fraction`` of
the updates, with the cells of the latest update, at the track's *existence probability* (log-odds:
``existence_hit`` per detection, ``existence_miss`` per visible miss, ``existence_coast`` per frame
unseen), so a coasting walker stays above 0.5 while its existence holds.  Drawing ``blur`` (before
issue 43): the latest footprint blurred by ``spread_scale`` times the position uncertainty, which
spreads a small coasting object below 0.5 within a few frames.

Detection of movers from what the background does not explain: detections mostly covered by one
confirmed track's predicted template are that object's parts and merged (a car seen as two segments
either side of an occluder), two leg-sized detections close together are one walker
(``leg_pair_distance_m``), a detection on a track's predicted template is inside its gate whatever its
centroid, and the position of a large object (template reaching ``register_min_extent_cells``) is
measured by sliding its cells onto the template (:meth:`KalmanOccupancyTracker._register`) rather
than by the creeping centroid of what is visible of it.

The defaults are tuned for F1 at a 0.5 threshold (see :mod:`baselines.config`).
"""

from __future__ import annotations

import numpy as np

from trackcmp.geometry import GridGeometry

from . import gridmap
from .association import Assignment, associate, gate_threshold, mahalanobis_sq
from .background import StaticBackground
from .config import TrackerConfig
from .detection import Segmenter, pair_legs
from .kalman import make_bank
from .render import render_tracks, template_index, template_lookup

TRACK_DTYPE = np.dtype(
    [
        ("id", np.int64),
        ("x", np.float64),  # tracker world frame (the sensor frame at reset), metres
        ("y", np.float64),
        ("vx", np.float64),  # m/s
        ("vy", np.float64),
        ("position_std", np.float64),  # metres, widest axis
        ("hits", np.int64),
        ("travelled", np.float64),  # largest distance from the birth position so far, metres
        ("existence", np.float64),  # probability that the track is a real object (its drawn occupancy)
        ("confirmed", np.bool_),
        ("updated", np.bool_),  # assigned a detection in the latest step
    ]
)

_LEAVE_MARGIN_CELLS = 10  # a track whose centre is this many cells outside the grid has left it (2 m on 0.2 m cells)


def _ragged_cells(offsets: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indices of the cells of objects ``which`` in a ragged array with ``offsets``, in that order; their sizes)."""
    start, sizes = offsets[which], offsets[which + 1] - offsets[which]
    within = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return np.repeat(start, sizes) + within, sizes


def _config_with(config: TrackerConfig | None, overrides: dict) -> TrackerConfig:
    base = config or TrackerConfig()
    if not overrides:
        return base
    return TrackerConfig(**{**base.model_dump(), **overrides})


class KalmanOccupancyTracker:
    """Detect -> associate -> Kalman filter tracker that predicts occupancy (the Tracker protocol)."""

    def __init__(self, config: TrackerConfig | None = None, **overrides):
        self.config = self.user_config = _config_with(config, overrides)
        self.name = "kalman" if self.config.motion_model == "cv" else f"kalman-{self.config.motion_model}"
        self.geometry: GridGeometry | None = None

    # ------------------------------------------------------------------------------------------
    def reset(self, geometry: GridGeometry) -> None:
        # Defaults stated in cells (TrackerConfig.CELL_DEFAULTS) are resolved for this grid's cells.
        self.config = cfg = self.user_config.for_resolution(geometry.resolution_m)
        self.geometry = geometry
        self._leave_margin_m = _LEAVE_MARGIN_CELLS * geometry.resolution_m
        self.background = StaticBackground(
            geometry, cfg.background_hit_fraction, cfg.background_min_observations, cfg.background_decay
        )
        self.segmenter = Segmenter(geometry, cfg.cluster_distance_m, cfg.min_cluster_cells)
        self.bank = make_bank(
            cfg.motion_model, cfg.frame_period_s, cfg.process_noise_accel, cfg.measurement_noise_m, cfg.initial_speed_std,
            cfg.turn_rate_std,
        )
        self.gate = gate_threshold(cfg.gate_probability, 2)
        self.warper = gridmap.GridWarp(geometry)
        self.memory = np.zeros(geometry.shape, np.float32)  # last-seen occupancy not explained by moving tracks
        self.pose = np.zeros(3)
        self.sensor_moved = False  # has any egomotion so far been more than a standstill?
        self.steps = 0
        self._next_id = 1
        self._ids = np.zeros(0, np.int64)
        self._hits = np.zeros(0, np.int64)
        self._misses = np.zeros(0, np.int64)
        self._coast = np.zeros(0, np.int64)
        self._updated = np.zeros(0, bool)
        self._footprints: list[np.ndarray] = []
        self._birth = np.zeros((0, 2))
        self._travelled = np.zeros(0)
        self._exist = np.zeros(0)  # existence log-odds
        self._mover = np.zeros(0, bool)  # at its latest update, was the track a mover (its cells left the memory)?
        self._seen_at = np.zeros((0, 2))  # world position at the latest update
        self._heading = np.zeros(0)  # world heading of the template's x axis, radians
        S = 2 * cfg.template_radius_cells + 1
        self._tpl_hits = np.zeros((0, S, S), np.float32)  # decayed sightings per template cell
        self._tpl_weight = np.zeros(0, np.float32)  # decayed number of updates
        self._tpl_extent = np.zeros(0, np.int64)  # Chebyshev extent of the sighted template cells, cells
        self.last_detections = None

    # ------------------------------------------------------------------------------------------
    def step(self, frame: np.ndarray | None, egomotion: np.ndarray | None = None) -> np.ndarray:
        if self.geometry is None:
            raise RuntimeError(f"{type(self).__name__}: call reset(geometry) before step()")
        cfg, g, t = self.config, self.geometry, self.steps
        ego = gridmap.check_egomotion(egomotion, t, cfg.require_egomotion)
        obs = None if frame is None else gridmap.check_frame(frame, g, t)
        if t > 0:
            self.pose = gridmap.advance_pose(self.pose, ego)
            self.sensor_moved |= bool(np.any(np.abs(ego) > 1e-9))
            self.bank.predict()
            if cfg.persist_static_occupancy:
                self.memory = self.warper.warp(self.memory, ego)
        self._updated[:] = False
        if obs is not None:
            claims = self._predicted_claims() if self._uses_templates() else None
            bg_obs = obs
            if claims is not None and cfg.background_exclude_movers and claims[1].any():
                # The cells where moving tracks are predicted are theirs, not the background's to learn.
                bg_obs = np.array(obs, copy=True)
                bg_obs[0][claims[1]] = 0
            self.background.update(self.pose, bg_obs)
            background = self.background.mask(self.pose)
            self._observe(obs, background, claims)
        else:
            background = self.background.mask(self.pose)
            self._coast += 1
            self._exist -= cfg.existence_coast
        self._prune()
        self.steps += 1
        return self._render(background, obs)

    def _uses_templates(self) -> bool:
        c = self.config
        return c.drawing == "template" or c.merge_split_detections or c.background_exclude_movers

    def _moving(self, rows=slice(None)) -> np.ndarray:
        """Which tracks (of ``rows``) are confirmed movers: fast enough and (moving sensor) travelled far enough."""
        cfg = self.config
        speed = np.hypot(*self.bank.velocities()[rows].T) if len(self.bank) else np.zeros(0)
        min_travel = cfg.moving_min_travel_m if self.sensor_moved else 0.0
        return (speed > cfg.moving_speed_mps) & (self._hits[rows] >= cfg.min_hits) & (self._travelled[rows] >= min_travel)

    def _template_cells(self, idx: np.ndarray, min_fraction: float):
        """(flat sensor cell, track, fraction) of the templates of tracks ``idx`` at their current (predicted) poses."""
        if len(idx) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
        frac = self._tpl_hits[idx] / np.maximum(self._tpl_weight[idx], 1e-6)[:, None, None]
        flat, k, f = template_lookup(self.geometry, self.pose, self.bank.positions()[idx], self._heading[idx], frac,
                                     self._tpl_extent[idx], min_fraction)
        return flat, idx[k], f

    def _predicted_claims(self):
        """Before this frame's detections: (owner, movers) -- (rows, cols) int, the confirmed track whose
        predicted template (grown by ``claim_margin_cells``) covers each cell (-1: none), and bool, the
        cells so covered by moving tracks."""
        cfg, g = self.config, self.geometry
        owner = np.full(g.shape, -1, np.int64)
        movers = np.zeros(g.shape, bool)
        idx = np.flatnonzero((self._hits >= cfg.min_hits) & (self._tpl_weight > 0))
        if len(idx) == 0:
            return owner, movers
        flat, track, _ = self._template_cells(idx, cfg.template_min_fraction)
        owner.reshape(-1)[flat] = track
        if cfg.claim_margin_cells > 0:
            from scipy import ndimage

            size = 2 * cfg.claim_margin_cells + 1
            grown = ndimage.grey_dilation(owner + 1, size=(size, size)) - 1
            owner = np.where(owner >= 0, owner, grown)
        moving = np.zeros(len(self.bank) + 1, bool)
        moving[:-1] = self._moving()
        movers = moving[owner]  # owner -1 reads the last entry: False
        return owner, movers

    def _claimed_by(self, dets, owner: np.ndarray) -> np.ndarray:
        """(M,) the track whose predicted template covers at least half of each detection's cells, or -1."""
        out = np.full(len(dets), -1, np.int64)
        if len(dets) == 0 or len(self.bank) == 0:
            return out
        own = owner.reshape(-1)[dets.flat_cells]
        on = own >= 0
        if not on.any():
            return out
        sizes = np.diff(dets.offsets)
        det_of_cell = np.repeat(np.arange(len(dets)), sizes)
        base = len(self.bank) + 1
        u, cnt = np.unique(det_of_cell[on] * base + own[on], return_counts=True)
        d_u, t_u = np.divmod(u, base)
        best = np.lexsort((-cnt, d_u))  # per detection, its most covering track first
        first = np.ones(len(best), bool)
        first[1:] = d_u[best][1:] != d_u[best][:-1]
        d_b, t_b, c_b = d_u[best][first], t_u[best][first], cnt[best][first]
        ok = c_b * 2 >= sizes[d_b]
        out[d_b[ok]] = t_b[ok]
        return out

    def _register(self, tracks: np.ndarray, dets, which: np.ndarray):
        """Positions (k, 2) world of detections ``which`` found by sliding each onto its track's template
        (whole-cell shifts around the predicted position, as far as 3 innovation stds reach and at most
        ``register_search_cells``, refined by a parabola), and whether each fits (its best overlap at least
        ``register_min_overlap`` of its cells).  Tracks of equal search radius are searched together."""
        cfg, res = self.config, self.geometry.resolution_m
        widest = np.sqrt(np.max(np.linalg.eigvalsh(self.bank.innovation_covs()[tracks]), axis=1))
        K = np.clip(np.ceil(3.0 * widest / res), 2, cfg.register_search_cells).astype(np.int64)
        z = np.zeros((len(tracks), 2))
        ok = np.zeros(len(tracks), bool)
        for k in np.unique(K).tolist():
            m = np.flatnonzero(K == k)
            z[m], ok[m] = self._register_group(tracks[m], dets, which[m], int(k))
        return z, ok

    def _register_group(self, tracks: np.ndarray, dets, which: np.ndarray, K: int):
        """:meth:`_register` for tracks searched over shifts of up to K cells."""
        cfg, res = self.config, self.geometry.resolution_m
        d = np.arange(-K, K + 1)
        sx, sy = np.meshgrid(d, d, indexing="xy")
        shifts = np.stack([sx.ravel(), sy.ravel()], axis=-1) * res  # (S, 2), world metres
        cells, sizes = _ragged_cells(dets.offsets, which)
        pair = np.repeat(np.arange(len(tracks)), sizes)
        pred = self.bank.positions()[tracks]
        T = cfg.template_radius_cells
        frac = self._tpl_hits[tracks] / np.maximum(self._tpl_weight[tracks], 1e-6)[:, None, None]
        # Every (cell, shift): the template cell it lands on with the object at pred + shift, in the object's
        # frame: R(-h) (p - pred - s) = R(-h) (p - pred) - R(-h) s, in cells.
        h = self._heading[tracks]
        ch, sh = np.cos(h), np.sin(h)
        rel = dets.points[cells] - pred[pair]
        pu = (ch[pair] * rel[:, 0] + sh[pair] * rel[:, 1]) / res
        pv = (-sh[pair] * rel[:, 0] + ch[pair] * rel[:, 1]) / res
        su = (ch[:, None] * shifts[None, :, 0] + sh[:, None] * shifts[None, :, 1]) / res  # (pairs, S)
        sv = (-sh[:, None] * shifts[None, :, 0] + ch[:, None] * shifts[None, :, 1]) / res
        col = np.floor(pu[:, None] - su[pair] + 0.5).astype(np.int64) + T  # (cells, S)
        row = np.floor(pv[:, None] - sv[pair] + 0.5).astype(np.int64) + T
        ok = (row >= 0) & (row <= 2 * T) & (col >= 0) & (col <= 2 * T)
        pp = np.broadcast_to(pair[:, None], row.shape)
        v = np.where(ok, frac[pp, np.clip(row, 0, 2 * T), np.clip(col, 0, 2 * T)], 0.0)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        score = np.add.reduceat(v, starts, axis=0)  # (pairs, S): each pair's cells are contiguous
        # Ties go to the smallest shift (the filter's own prediction).
        best = np.argmax(score - 1e-3 * (sx.ravel() ** 2 + sy.ravel() ** 2)[None, :], axis=1)
        top = score[np.arange(len(tracks)), best]
        sc = score.reshape(len(tracks), 2 * K + 1, 2 * K + 1)  # [pair, y, x]
        by, bx = np.divmod(best, 2 * K + 1)
        off = np.stack([bx - K, by - K], axis=-1).astype(float)
        for axis, (b, name) in enumerate(((bx, "x"), (by, "y"))):
            inner = (b > 0) & (b < 2 * K)
            i = np.flatnonzero(inner)
            if len(i) == 0:
                continue
            if axis == 0:
                lo, mid, hi = sc[i, by[i], bx[i] - 1], sc[i, by[i], bx[i]], sc[i, by[i], bx[i] + 1]
            else:
                lo, mid, hi = sc[i, by[i] - 1, bx[i]], sc[i, by[i], bx[i]], sc[i, by[i] + 1, bx[i]]
            den = lo - 2 * mid + hi
            step = np.where(den < 0, 0.5 * (lo - hi) / np.where(den < 0, den, -1.0), 0.0)
            off[i, axis] += np.clip(step, -0.5, 0.5)
        return pred + off * res, top >= cfg.register_min_overlap * sizes

    def _observe(self, obs: np.ndarray, background: np.ndarray, claims=None) -> None:
        """One observed frame: detect, associate, update the matched tracks, miss the unmatched, start the new."""
        use_claims = self.config.merge_split_detections and claims is not None
        dets, claimed = self._detect(obs, background, claims[0] if use_claims else None)
        self.last_detections = dets
        a = self._associate(dets, claimed if use_claims else None)
        self._update_matched(a.matches[:, 0], a.matches[:, 1], dets, obs)
        self._miss_unseen(a.unmatched_tracks, obs)
        if len(a.unmatched_detections):
            self._start_tracks(dets, a.unmatched_detections)
        if len(self.bank):
            self._travelled = np.maximum(self._travelled, np.hypot(*(self.bank.positions() - self._birth).T))

    def _detect(self, obs: np.ndarray, background: np.ndarray, claims) -> tuple:
        """The frame's detections, split parts merged (onto a track's predicted template, or leg pairs), and
        the track claiming each (-1: none; all -1 without ``claims``)."""
        cfg = self.config
        # Cluster all occupied cells: a cluster mostly made of background is static structure coming
        # into view (a wall revealed as the sensor drives by), not an object.
        dets = self.segmenter(obs[1] > 0, self.pose, structure=background, max_structure_fraction=cfg.max_structure_fraction)
        claimed = self._claimed_by(dets, claims) if claims is not None else np.full(len(dets), -1, np.int64)
        if len(dets) > 1:
            group = np.arange(len(dets))
            if claims is not None:
                # Detections mostly on one confirmed track's predicted template are that object's parts.
                lead = {}
                for d in np.flatnonzero(claimed >= 0).tolist():
                    group[d] = lead.setdefault(int(claimed[d]), d)
            if cfg.leg_pair_distance_m > 0:
                legs = pair_legs(dets, cfg.leg_pair_distance_m, cfg.leg_radius_m)
                alone = group == np.arange(len(dets))  # not merged into a track's object already
                pair_lead = legs[legs != np.arange(len(dets))]
                partner = np.flatnonzero(legs != np.arange(len(dets)))
                both = alone[partner] & alone[pair_lead]
                group[partner[both]] = pair_lead[both]
            merged = dets.merged(group)
            if merged is not dets:
                dets = merged
                if claims is not None:
                    claimed = self._claimed_by(dets, claims)
        return dets, claimed

    def _associate(self, dets, claimed) -> Assignment:
        """Tracks to detections by Mahalanobis distance within the gate; ``claimed`` (or None) pulls a claimed
        detection inside its track's gate."""
        n, m = len(self.bank), len(dets)
        if not (n and m):
            return Assignment(np.zeros((0, 2), np.int64), np.arange(n), np.arange(m))
        d2 = mahalanobis_sq(self.bank.positions(), self.bank.innovation_covs(), dets.centroids)
        if claimed is not None:
            # A detection on a track's predicted template is that track's, whatever its centroid (a car's
            # visible centroid jumps as its sides come into view): inside the gate.
            j = np.flatnonzero(claimed >= 0)
            d2[claimed[j], j] = np.minimum(d2[claimed[j], j], 0.5 * self.gate)
        return associate(d2, self.gate, self.config.association)

    def _measurements(self, ti: np.ndarray, dets, di: np.ndarray) -> np.ndarray:
        """Where each matched detection measures its track: its centroid, or where it best overlaps the track's
        template (large templates, ``register_detections``); a detection that does not fit restarts the shape."""
        cfg = self.config
        z = dets.centroids[di].copy()
        if cfg.register_detections and len(ti):
            sel = np.flatnonzero((self._tpl_weight[ti] > 0) & (self._tpl_extent[ti] >= cfg.register_min_extent_cells))
            if len(sel):
                z_reg, ok = self._register(ti[sel], dets, di[sel])
                z[sel[ok]] = z_reg[ok]
                # A detection that does not fit the template at all: the shape starts again from it.
                self._tpl_hits[ti[sel[~ok]]] = 0
                self._tpl_weight[ti[sel[~ok]]] = 0
                self._tpl_extent[ti[sel[~ok]]] = 0
        return z

    def _update_matched(self, ti: np.ndarray, di: np.ndarray, dets, obs: np.ndarray) -> None:
        """Kalman updates of tracks ``ti`` by detections ``di``; their footprints, existence, headings,
        templates and mover flags; the memory of what stands."""
        cfg = self.config
        self.bank.update(ti, self._measurements(ti, dets, di))
        if len(ti):
            anchors = dets.centroids.copy()
            anchors[di] = self.bank.positions()[ti]
            dets.anchor_footprints(anchors)
        for i, j in zip(ti.tolist(), di.tolist()):
            self._footprints[i] = dets.footprint(j)
        if len(ti):
            self._exist[ti] = np.minimum(self._exist[ti] + cfg.existence_hit, cfg.existence_max)
            speed = np.hypot(*self.bank.velocities()[ti].T)
            turn = speed > cfg.heading_min_speed_mps
            v = self.bank.velocities()[ti[turn]]
            self._heading[ti[turn]] = np.arctan2(v[:, 1], v[:, 0])
            self._add_sightings(ti, dets, di, self.bank.positions()[ti] if cfg.template_anchor == "filtered" else dets.centroids[di])
        speed = np.hypot(*self.bank.velocities()[ti].T) if len(ti) else np.zeros(0)
        drawn = np.ones(len(ti), bool) if cfg.draw_tentative else self._hits[ti] + 1 >= cfg.min_hits
        # On a moving sensor only tracks that have really travelled: a wall's centroid creeps as more of it comes into view.
        min_travel = cfg.moving_min_travel_m if self.sensor_moved else 0.0
        mover = (speed > cfg.moving_speed_mps) & drawn & (self._travelled[ti] >= min_travel)
        self._mover[ti] = mover
        self._seen_at[ti] = self.bank.positions()[ti]
        if cfg.persist_static_occupancy:
            vis = obs[0] > 0
            self.memory[vis] = obs[1][vis]
            # Cells of objects that are moving are the tracks' business, not the memory's.
            moving = np.zeros(len(dets), bool)
            moving[di[mover]] = True
            self.memory.reshape(-1)[dets.flat_cells[np.repeat(moving, np.diff(dets.offsets))]] = 0
        self._hits[ti] += 1
        self._misses[ti] = 0
        self._coast[ti] = 0
        self._updated[ti] = True

    def _miss_unseen(self, um: np.ndarray, obs: np.ndarray) -> None:
        """Unassigned tracks ``um``: missed only where the sensor could see where they should be, else coasting."""
        if not len(um):
            return
        cfg = self.config
        p = gridmap.world_to_sensor(self.pose, self.bank.positions()[um])
        row, col, inside = self.geometry.cell_of(p[:, 0], p[:, 1])
        seen = np.zeros(len(um), bool)
        seen[inside] = obs[0][row[inside], col[inside]] > 0
        self._misses[um[seen]] += 1
        self._coast[um[~seen]] += 1
        self._exist[um[seen]] -= cfg.existence_miss
        self._exist[um[~seen]] -= cfg.existence_coast

    def _start_tracks(self, dets, born: np.ndarray) -> None:
        """A tentative track for each unassigned detection ``born``, its template started from it."""
        cfg = self.config
        self.bank.add(dets.centroids[born])
        k = len(born)
        self._ids = np.concatenate([self._ids, np.arange(self._next_id, self._next_id + k)])
        self._next_id += k
        self._hits = np.concatenate([self._hits, np.ones(k, np.int64)])
        self._misses = np.concatenate([self._misses, np.zeros(k, np.int64)])
        self._coast = np.concatenate([self._coast, np.zeros(k, np.int64)])
        self._updated = np.concatenate([self._updated, np.ones(k, bool)])
        self._footprints.extend(dets.footprint(j) for j in born)
        self._birth = np.concatenate([self._birth, dets.centroids[born]])
        self._travelled = np.concatenate([self._travelled, np.zeros(k)])
        self._exist = np.concatenate([self._exist, np.full(k, cfg.existence_birth)])
        self._mover = np.concatenate([self._mover, np.zeros(k, bool)])
        self._seen_at = np.concatenate([self._seen_at, dets.centroids[born]])
        self._heading = np.concatenate([self._heading, np.zeros(k)])
        S = self._tpl_hits.shape[1]
        self._tpl_hits = np.concatenate([self._tpl_hits, np.zeros((k, S, S), np.float32)])
        self._tpl_weight = np.concatenate([self._tpl_weight, np.zeros(k, np.float32)])
        self._tpl_extent = np.concatenate([self._tpl_extent, np.zeros(k, np.int64)])
        self._add_sightings(np.arange(len(self.bank) - k, len(self.bank)), dets, born, dets.centroids[born])

    def _add_sightings(self, tracks: np.ndarray, dets, which: np.ndarray, anchors: np.ndarray) -> None:
        """Accumulate detections ``which`` into the templates of ``tracks``, relative to ``anchors`` (world)."""
        cfg = self.config
        if len(tracks) == 0:
            return
        self._tpl_hits[tracks] *= np.float32(cfg.template_decay)
        self._tpl_weight[tracks] = self._tpl_weight[tracks] * np.float32(cfg.template_decay) + 1
        cells, sizes = _ragged_cells(dets.offsets, which)
        owner = np.repeat(tracks, sizes)
        T = cfg.template_radius_cells
        row, col, ok = template_index(dets.points[cells], np.repeat(anchors, sizes, axis=0), self._heading[owner],
                                      self.geometry.resolution_m, T)
        # Fancy-index += adds once per distinct cell even where two points fall into one template cell:
        # a sighting is a 0/1 mask per update.
        self._tpl_hits[owner[ok], row[ok], col[ok]] += 1
        ext = np.zeros(len(self.bank), np.int64)
        np.maximum.at(ext, owner[ok], np.maximum(np.abs(row[ok] - T), np.abs(col[ok] - T)))
        self._tpl_extent[tracks] = np.maximum(self._tpl_extent[tracks], ext[tracks])

    def _position_std(self) -> np.ndarray:
        C = self.bank.position_covs()
        if len(C) == 0:
            return np.zeros(0)
        a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 0, 1]
        return np.sqrt(0.5 * (a + b) + np.sqrt(np.maximum(0.25 * (a - b) ** 2 + c * c, 0.0)))

    def _prune(self) -> None:
        cfg, g = self.config, self.geometry
        if len(self.bank) == 0:
            return
        confirmed = self._hits >= cfg.min_hits
        dead = np.where(confirmed, self._misses > cfg.max_age, self._misses > 0)
        dead |= self._coast > cfg.max_coast_frames
        dead |= self._position_std() > cfg.max_position_std_m
        p = gridmap.world_to_sensor(self.pose, self.bank.positions())
        m = self._leave_margin_m
        dead |= (p[:, 0] < g.x_min_m - m) | (p[:, 0] > g.x_max_m + m) | (p[:, 1] < g.y_min_m - m) | (p[:, 1] > g.y_max_m + m)
        dead |= ~np.all(np.isfinite(self.bank.positions()), axis=1)
        if dead.any():
            keep = ~dead
            self.bank.remove(keep)
            self._ids, self._hits = self._ids[keep], self._hits[keep]
            self._misses, self._coast, self._updated = self._misses[keep], self._coast[keep], self._updated[keep]
            self._birth, self._travelled = self._birth[keep], self._travelled[keep]
            self._footprints = [f for f, k in zip(self._footprints, keep) if k]
            self._exist, self._heading, self._mover = self._exist[keep], self._heading[keep], self._mover[keep]
            self._seen_at = self._seen_at[keep]
            self._tpl_hits, self._tpl_weight, self._tpl_extent = self._tpl_hits[keep], self._tpl_weight[keep], self._tpl_extent[keep]

    def _render(self, background: np.ndarray, obs: np.ndarray | None) -> np.ndarray:
        cfg, g = self.config, self.geometry
        draw = np.ones(len(self.bank), bool) if cfg.draw_tentative else self._hits >= cfg.min_hits
        if obs is not None and not cfg.draw_updated_tracks:
            draw &= ~self._updated  # just seen: the observation already shows them
        idx = np.flatnonzero(draw)
        yaw = float(self.pose[2])
        if cfg.drawing == "template":
            if cfg.draw_movers_only and cfg.persist_static_occupancy:
                idx = idx[self._mover[idx]]  # the others stand where the memory keeps them
            if cfg.draw_max_coast_travel_m is not None and len(idx):
                # Coasting far on a guessed velocity: a car braking at a crossing is not where constant velocity puts it.
                travel = np.hypot(*(self.bank.positions()[idx] - self._seen_at[idx]).T)
                idx = idx[travel <= cfg.draw_max_coast_travel_m]
            out = np.zeros(g.rows * g.cols, np.float32)
            flat, track, _ = self._template_cells(idx, cfg.template_min_fraction)
            if cfg.draw_latest_footprint and len(idx):
                # The cells seen at the latest update, carried to the predicted position, with the template.
                sizes = np.array([len(self._footprints[i]) for i in idx], np.int64)
                if sizes.sum():
                    pts = np.concatenate([self._footprints[i] for i in idx]) + np.repeat(self.bank.positions()[idx], sizes, axis=0)
                    ps = gridmap.world_to_sensor(self.pose, pts)
                    r, c, inside = g.cell_of(ps[:, 0], ps[:, 1])
                    flat = np.concatenate([flat, (r * g.cols + c)[inside]])
                    track = np.concatenate([track, np.repeat(idx, sizes)[inside]])
            if cfg.template_spread_std > 0 and len(idx):
                # Also drawn displaced by +/- template_spread_std position stds along the widest axis of the
                # position uncertainty (mostly along the track: the speed is known worse than the heading).
                C = self.bank.position_covs()[idx]
                w, V = np.linalg.eigh(C)
                shift = V[:, :, 1] * np.sqrt(np.maximum(w[:, 1], 0.0))[:, None] * cfg.template_spread_std
                base = self.bank.positions()
                extra_f, extra_t = [flat], [track]
                for sign in (-1.0, 1.0):
                    moved = base.copy()
                    moved[idx] = base[idx] + sign * shift
                    frac = self._tpl_hits[idx] / np.maximum(self._tpl_weight[idx], 1e-6)[:, None, None]
                    f2, k2, _ = template_lookup(g, self.pose, moved[idx], self._heading[idx], frac, self._tpl_extent[idx],
                                                cfg.template_min_fraction)
                    extra_f.append(f2)
                    extra_t.append(idx[k2])
                flat, track = np.concatenate(extra_f), np.concatenate(extra_t)
            if len(flat):
                p = 1.0 / (1.0 + np.exp(-self._exist[idx]))
                if cfg.template_sharpness is not None:
                    radius = cfg.template_sharpness * np.maximum(self._tpl_extent[idx], 1) * g.resolution_m
                    sigma2 = np.maximum(self._position_std()[idx] ** 2, 1e-12)
                    p = p * -np.expm1(-0.5 * radius**2 / sigma2)
                value = np.zeros(len(self.bank), np.float32)
                value[idx] = p
                vt = value[track]
                order = np.argsort(vt, kind="stable")
                out[flat[order]] = vt[order]  # the last write wins: each cell gets its most probable track
            out = out.reshape(g.shape)
        elif len(idx):
            centres = gridmap.world_to_sensor(self.pose, self.bank.positions()[idx])
            covs = gridmap.rotate_covariances(self.bank.position_covs()[idx], -yaw)
            out = render_tracks(
                g,
                centres,
                covs,
                [self._footprints[i] for i in idx],
                footprint_rotation=-yaw,
                spread_scale=cfg.spread_scale,
                min_weight=cfg.min_kernel_weight,
                max_radius=cfg.max_kernel_radius_cells,
            )
        else:
            out = np.zeros(g.shape, np.float32)
        np.maximum(out, background.astype(np.float32) * np.float32(cfg.background_probability), out=out)
        if cfg.persist_static_occupancy:
            np.maximum(out, self.memory, out=out)
        if obs is not None:
            vis = obs[0] > 0
            out[vis] = obs[1][vis]
        return out

    # ------------------------------------------------------------------------------------------
    def tracks(self, confirmed_only: bool = True, moved_only: bool = False) -> np.ndarray:
        """The current tracks (TRACK_DTYPE), in the tracker's world frame (the sensor frame at reset).

        confirmed_only: only tracks with ``min_hits`` detections.
        moved_only: only tracks that have travelled ``report_min_travel_m`` from their birth (as MOT scoring uses).
        """
        n = len(self.bank)
        out = np.zeros(n, TRACK_DTYPE)
        if n:
            pos, vel = self.bank.positions(), self.bank.velocities()
            out["id"], out["x"], out["y"] = self._ids, pos[:, 0], pos[:, 1]
            out["vx"], out["vy"] = vel[:, 0], vel[:, 1]
            out["position_std"] = self._position_std()
            out["hits"] = self._hits
            out["travelled"] = self._travelled
            out["existence"] = 1.0 / (1.0 + np.exp(-self._exist))
            out["confirmed"] = self._hits >= self.config.min_hits
            out["updated"] = self._updated
        if confirmed_only:
            out = out[out["confirmed"]]
        if moved_only:
            out = out[out["travelled"] >= self.config.report_min_travel_m]
        return out
