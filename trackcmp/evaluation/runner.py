"""Run trackers over the windows of a sequence and score them: the one evaluator every tracker meets.

For each window (see :mod:`trackcmp.evaluation.protocol`) each tracker is ``reset(geometry)``,
stepped with the shown frames (``step(frame, egomotion)``; the first step of a window gets the
identity egomotion because nothing came before it) and then with ``step(None, egomotion)`` for the
blanked frames.  Its L outputs are scored against

* ``dynamic``:  **the headline**: the observed occupancy on the visible cells that are not static
  structure (:mod:`.background`: the simulator's static map, or a background estimated over the
  sequence), so that walls do not decide the score;
* ``visible``:  the observed occupancy of the same frame on all its visible cells (the paper's
  self-supervised F1; for a moving sensor, blanked frames also only on the predictable space);
* ``occluded``: the objects' visible-surface truth (each object ray-traced alone, see
  :mod:`trackcmp.simulate.surface`) on the cells *not visible in that frame's observation* and not
  static structure, where only tracking through occlusion can be right (a perfect tracker reaches
  1; walls hidden behind a passing car are left out, as in the dynamic score); a sequence without
  it (format version 1) falls back to the full-footprint truth on every unseen cell, which no
  tracker can reach (the targets say which);
* ``truth``:    the simulator's full-footprint occupancy y_t on the whole grid (secondary: it holds
  building and car interiors that no sensor sees);

* ``moving``: **the headline where the truth knows the objects' velocities**: the visible-surface
  cells (or, without them, the footprint truth) of the objects moving at least
  ``moving_speed_mps`` in the scored frame, off the static structure, are the positives (seen or
  hidden: a tracker that carries a walker behind a car scores there); the negatives are the
  observed-free visible cells that are neither static structure nor within one cell of a standing
  object's footprint (slower than that speed, or of unknown velocity).  Standing objects count
  neither way, so a tracker that predicts only the static background scores 0 by construction.
  Only frames that hold a moving object are scored, the same frames for every tracker;

and, with object annotations, per object class: the recall of the occluded visible-surface cells of
objects (``occlusion_recall_by_class``) and of objects hidden entirely in that frame
(``hidden_object_recall_by_class``: none of their visible-surface cells visible; only a tracker that
carried the object through the occlusion predicts these), and the hidden-object episodes
(``hidden_episodes``, :mod:`.episodes`); and per ground speed of the object
(``visible_recall_by_speed``, bins :data:`SPEED_BINS_MPS`): the recall of the cells of objects
that lie in the scored visible space off the static structure, per horizon -- how far each tracker
carries what moves, and how fast it may move.  Cells of the sequence's ``ignore`` array (KITTI DontCare
regions) are left out of every score.

Data are read once per chunk of windows and shared by all trackers; the frames handed to trackers
are read-only so one tracker cannot alter what the next one sees.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .. import __version__, se2
from ..metrics import f1_from_counts
from ..sequence import OCCUPANCY, VISIBILITY, Sequence
from ..tracker import Tracker
from ..sequence import SURFACE_OBJECT
from .background import StaticStructure, estimate_static, grow
from .episodes import EpisodeAccumulator, Episodes, find_episodes, object_rows, window_pairs
from .masks import footprint_cells, footprint_raster, hidden_object_mask, predictable_masks
from .protocol import DEFAULT_MOVING_SPEED_MPS, EvaluationConfig, WindowPlan, plan_windows
from .results import SCHEMA_NAME, SCHEMA_VERSION
from .scoring import ClassRecallAccumulator, PredictionCodes, TargetAccumulator, bootstrap_indices, paired_differences

TARGETS_DOC = {
    "moving": "visible-surface cells of the objects moving at least the moving speed in x_{t+h} (positives) against the "
              "observed-free visible cells off the static structure and off the standing objects, on the frames that hold "
              "a moving object (headline where the truth knows velocities)",
    "dynamic": "observed occupancy x_{t+h} on its visible cells that are not static structure (headline without velocities)",
    "visible": "observed occupancy x_{t+h} on all its visible cells (and the predictable space for a moving sensor)",
    "truth": "full-footprint occupancy y_{t+h} on every cell of the grid (interiors included: capped below 1)",
    "occluded": "visible-surface truth of the objects (each ray-traced alone) on the cells not visible in the observation "
                "x_{t+h} and not static structure",
    "occluded_footprint": "full-footprint occupancy y_{t+h} on the cells not visible in the observation x_{t+h} "
                          "(no visible-surface truth in this sequence)",
}
#: The order in which targets are reported; the first one present is the headline.
TARGET_ORDER = ("moving", "dynamic", "visible", "occluded", "truth")
#: results.json key of the moving-object F1 (``trackers[NAME]["metrics"]["moving"]``): present where the
#: sequence's truth knows the objects' velocities, and then the headline.
MOVING_TARGET = "moving"


#: Edges of the ground-speed bins (m/s) of ``visible_recall_by_speed``: standing (under 0.2 m/s, the
#: parked and the waiting), walking (to 2 m/s), cycling and slow traffic (to 8), faster traffic.
SPEED_BINS_MPS = (0.0, 0.2, 1.0, 2.0, 4.0, 8.0)


def speed_bin_names(edges=SPEED_BINS_MPS) -> tuple[str, ...]:
    """Names of the speed bins: ``0-0.2 m/s``, ..., ``>= 8 m/s``."""
    return tuple(f"{a:g}-{b:g} m/s" for a, b in zip(edges[:-1], edges[1:])) + (f">= {edges[-1]:g} m/s",)


def speed_bins(objects: np.ndarray, edges=SPEED_BINS_MPS) -> np.ndarray:
    """Bin index of each object's ground speed (``hypot(vx, vy)``, world frame, m/s); -1 (not scored by
    speed) where the velocity is not finite."""
    speed = np.hypot(objects["vx"], objects["vy"])
    b = np.searchsorted(np.asarray(edges), speed, side="right") - 1
    return np.where(np.isfinite(speed), b, -1).astype(np.int16)


#: Windows per call of a tracker's batched ``predict_windows`` (bounds memory: 32 x 20 x 101 x 101 floats).
BATCH_WINDOWS = 32


class TrackerOutputError(ValueError):
    """A tracker returned something that is not a (rows, cols) grid of probabilities in [0, 1]."""


class TrackerFailure(RuntimeError):
    """A tracker raised an error; the message names the tracker, the window and the step."""


@dataclass
class _WindowData:
    """One window's inputs and score targets, prepared once and shared by every tracker."""

    index: int
    start: int
    grids: np.ndarray  # (L, 2, rows, cols) uint8, read-only
    egomotion: np.ndarray  # (L, 3), row 0 replaced by the identity
    visible_mask: np.ndarray  # (L, rows, cols) bool
    dynamic_mask: np.ndarray  # (L, rows, cols) bool: not static structure (scored where visible_mask too)
    occupancy: np.ndarray  # (L, rows, cols) uint8
    truth: np.ndarray | None  # full footprints
    occluded_mask: np.ndarray | None
    occluded_target: np.ndarray | None  # visible-surface truth (or footprints) scored on occluded_mask
    all_mask: np.ndarray  # (L, rows, cols) bool: every cell not ignored
    labels: np.ndarray | None  # (L, rows, cols) int16 class index or -1
    hidden: np.ndarray | None  # (L, rows, cols) bool: cells of objects entirely unseen in that frame
    positive: np.ndarray | None  # (L, rows, cols) bool: occluded object cells (per-class recall)
    speed: np.ndarray | None  # (L, rows, cols) int16 speed bin of the object in the cell, or -1
    seen_object: np.ndarray | None  # (L, rows, cols) bool: object cells in the scored visible space (per-speed recall)
    moving_target: np.ndarray | None  # (L, rows, cols) bool: cells of moving objects (the moving score's positives)
    moving_mask: np.ndarray | None  # (L, rows, cols) bool: the moving score's positives and negatives
    surface: np.ndarray | None  # (L, rows, cols) uint16 visible-surface labels
    episodes: list  # hidden-object episodes scored in this window (episodes.window_pairs)


def _cell_speed_bins(index: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """Speed bin per cell (-1 none) from a footprint raster's object index (:func:`.masks.footprint_raster`)."""
    out = np.full(index.shape, -1, np.int16)
    inside = index >= 0
    out[inside] = speed_bins(objects)[index[inside]]
    return out


def is_moving(objects: np.ndarray, speed_mps: float) -> np.ndarray:
    """Whether each object's ground speed (``hypot(vx, vy)``, m/s) is at least ``speed_mps``; an
    unknown (non-finite) velocity is not moving."""
    with np.errstate(invalid="ignore"):
        return np.hypot(objects["vx"], objects["vy"]) >= speed_mps


def standing_zone(objects: list[np.ndarray], poses: np.ndarray, geometry, speed_mps: float) -> np.ndarray:
    """(L, rows, cols) bool: the footprints of L frames' objects that are not moving (slower than
    ``speed_mps`` or of unknown velocity), grown by one cell: left out of the moving score, since a
    tracker that keeps a parked car or a waiting walker is neither right nor wrong about what moves.

    objects: L per-frame OBJECT_DTYPE arrays; poses: (L, 3) the sensor's world pose of each frame.
    Every footprint of the L frames is rasterised in one vectorised pass (:func:`.masks.footprint_cells`)."""
    standing = [o[~is_moving(o, speed_mps)] for o in objects]
    frame = np.repeat(np.arange(len(standing)), [len(o) for o in standing])
    zone = np.zeros((len(standing),) + geometry.shape, bool)
    if len(frame) == 0:
        return zone
    f, r, c = footprint_cells(np.concatenate(standing), np.asarray(poses, np.float64)[frame], geometry)
    zone[frame[f], r, c] = True
    return grow(zone, 1)


def _cell_moving(index: np.ndarray, objects: np.ndarray, speed_mps: float) -> np.ndarray:
    """Cells of moving objects from a footprint raster's object index (:func:`.masks.footprint_raster`)."""
    out = np.zeros(index.shape, bool)
    inside = index >= 0
    out[inside] = is_moving(objects, speed_mps)[index[inside]]
    return out


def _surface_classes(surface: np.ndarray, objects: list[np.ndarray], visible: np.ndarray, moving_speed_mps: float):
    """Class index and speed bin per cell (-1 none), the cells of objects wholly unseen and the
    cells of moving objects, from visible-surface labels (sparse: only the labelled cells are touched)."""
    counts = np.array([len(o) for o in objects], np.int64)
    offs = np.concatenate([[0], np.cumsum(counts)])
    labels = np.full(surface.shape, -1, np.int16)
    speed = np.full(surface.shape, -1, np.int16)
    hidden = np.zeros(surface.shape, bool)
    moving = np.zeros(surface.shape, bool)
    if offs[-1] == 0:
        return labels, speed, hidden, moving
    listed = np.concatenate(objects)  # every frame's objects, in the rows object_rows numbers
    row, flat = object_rows(surface, offs)
    labels.reshape(-1)[flat] = listed["cls"].astype(np.int16)[row]
    speed.reshape(-1)[flat] = speed_bins(listed)[row]
    seen = np.bincount(row[visible.reshape(-1)[flat]], minlength=int(offs[-1]))
    hidden.reshape(-1)[flat] = seen[row] == 0
    moving.reshape(-1)[flat] = is_moving(listed, moving_speed_mps)[row]
    return labels, speed, hidden, moving


def _moving_score_cells(moving: np.ndarray, standing: np.ndarray, scored: np.ndarray, occupancy: np.ndarray,
                        dynamic: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The moving score's positives and its mask (positives and negatives), all (L, rows, cols) bool.

    moving: cells of moving objects; standing: the grown footprints of the others; scored: the
    visible (and predictable) cells of the observation; dynamic: off the static structure; keep:
    not ignored.  Negatives are observed free, off the static structure and off standing objects.
    Only the frames that hold a positive are scored: in a frame with nothing moving, F1 is 0 for a
    tracker with one cell predicted there and undefined (left out of its mean) for one with none, so
    scoring those frames would rank trackers on different frames and reward predicting nothing.
    """
    positive = moving & dynamic & keep
    negative = scored & (occupancy == 0) & dynamic & ~standing & ~positive
    mask = positive | negative
    mask &= positive.any(axis=(1, 2))[:, None, None]
    return positive, mask


def _prepare(seq: Sequence, plan: WindowPlan, chunk, starts: np.ndarray, first_index: int,
             tracker_egomotion: np.ndarray | None = None, static: StaticStructure | None = None,
             episodes: Episodes | None = None, moving_speed_mps: float = DEFAULT_MOVING_SPEED_MPS) -> list[_WindowData]:
    L, k = plan.length, plan.shown
    g = seq.geometry
    grids = chunk.grids
    grids.flags.writeable = False
    out = []
    for i, s in enumerate(starts):
        a = int(s) - chunk.start
        w_grids = grids[a : a + L]
        vis = w_grids[:, VISIBILITY] > 0
        keep = None if chunk.ignore is None else chunk.ignore[a : a + L] == 0
        mask = vis if keep is None else vis & keep
        if plan.predictable:
            mask = mask.copy()
            mask[k:] &= predictable_masks(vis[k - 1], chunk.egomotion[a + k : a + L], g)
        dyn = ~static.masks(None if chunk.static is None else chunk.static[a : a + L], chunk.poses[a : a + L])  # within mask
        all_mask = np.ones(vis.shape, bool) if keep is None else keep
        # The masks above use the sequence's own egomotion; the trackers may be told another one.
        ego = np.array(chunk.egomotion[a : a + L] if tracker_egomotion is None else tracker_egomotion[int(s) : int(s) + L])
        ego[0] = se2.IDENTITY
        ego.flags.writeable = False
        truth = occl = occ_target = labels = hidden = positive = surface = speed = seen_object = None
        moving_target = moving_mask = None
        pairs = []
        if chunk.truth is not None or chunk.surface is not None:
            occl = ~vis if keep is None else ~vis & keep
        if chunk.truth is not None:
            truth = chunk.truth[a : a + L]
            occ_target = truth
        if chunk.surface is not None:
            surface = chunk.surface[a : a + L]
            # Objects' visible surfaces, off the static structure: walls behind an occluder are not tracking.
            occ_target = surface >= SURFACE_OBJECT
            occl = occl & dyn
            if chunk.objects is not None:
                labels, speed, hidden, moving = _surface_classes(surface, chunk.objects[a : a + L], vis, moving_speed_mps)
                positive = (labels >= 0) & occl
                seen_object = (speed >= 0) & mask & dyn
                standing = standing_zone(chunk.objects[a : a + L], chunk.poses[a : a + L], g, moving_speed_mps)
                moving_target, moving_mask = _moving_score_cells(moving, standing, mask, w_grids[:, OCCUPANCY], dyn, all_mask)
            if episodes is not None:
                pairs = window_pairs(episodes, int(s), k, L)
        elif truth is not None and chunk.objects is not None:
            rasters = [footprint_raster(chunk.objects[a + j], chunk.poses[a + j], g) for j in range(L)]
            labels = np.stack([r[0] for r in rasters])
            hidden = np.stack([hidden_object_mask(r[1], vis[j]) for j, r in enumerate(rasters)])
            positive = (truth > 0) & occl
            speed = np.stack([_cell_speed_bins(r[1], chunk.objects[a + j]) for j, r in enumerate(rasters)])
            seen_object = (speed >= 0) & (truth > 0) & mask & dyn
            moving = np.stack([_cell_moving(r[1], chunk.objects[a + j], moving_speed_mps) for j, r in enumerate(rasters)]) & (truth > 0)
            standing = standing_zone(chunk.objects[a : a + L], chunk.poses[a : a + L], g, moving_speed_mps)
            moving_target, moving_mask = _moving_score_cells(moving, standing, mask, w_grids[:, OCCUPANCY], dyn, all_mask)
        out.append(_WindowData(first_index + i, int(s), w_grids, ego, mask, dyn, w_grids[:, OCCUPANCY], truth, occl,
                               occ_target, all_mask, labels, hidden, positive, speed, seen_object, moving_target, moving_mask,
                               surface, pairs))
    return out


#: Windows prepared at a time (their masks take ~1 MB each at 101 x 101 with truth and objects).
CHUNK_WINDOWS = 128


def _chunks(plan: WindowPlan, chunk_frames: int):
    """Group consecutive window starts so each group's frames span at most ~chunk_frames and it
    holds at most CHUNK_WINDOWS windows (overlapping windows: stride < length)."""
    starts = plan.starts
    i = 0
    while i < len(starts):
        j = i + 1
        while (j < len(starts) and j - i < CHUNK_WINDOWS
               and starts[j] + plan.length - starts[i] <= max(chunk_frames, plan.length)):
            j += 1
        yield i, starts[i:j]
        i = j


def _check_output(name: str, out, shape: tuple, start: int, step: int, plan: WindowPlan) -> np.ndarray:
    h = step - (plan.shown - 1)
    where = f"in the window starting at frame {start}, step {step} ({'shown frame' if h <= 0 else f'blanked +{h}'})"
    if out is None:
        raise TrackerOutputError(f"tracker {name!r} returned None {where}; step() must return a (rows, cols) grid")
    a = np.asarray(out)
    if a.shape != shape:
        raise TrackerOutputError(f"tracker {name!r} returned shape {a.shape} {where}; the grid is {shape}")
    if a.dtype.kind not in "fiub":
        raise TrackerOutputError(f"tracker {name!r} returned dtype {a.dtype} {where}; probabilities must be numbers")
    return _check_probabilities(name, a, where)


def _check_probabilities(name: str, a: np.ndarray, where: str) -> np.ndarray:
    """float32 copy-free view of a tracker's output, refused where it holds NaN or leaves [0, 1]."""
    a = a.astype(np.float32, copy=False)
    if np.isnan(a).any():
        raise TrackerOutputError(f"tracker {name!r} returned NaN in {int(np.isnan(a).sum())} cells {where}")
    lo, hi = float(a.min()), float(a.max())
    if lo < -1e-6 or hi > 1 + 1e-6:
        raise TrackerOutputError(f"tracker {name!r} returned values in [{lo:g}, {hi:g}] {where}; probabilities lie in [0, 1]")
    return a


def _use_batches(tracker, mode: str) -> bool:
    """Whether to call the tracker's batched ``predict_windows`` (see EvaluationConfig.batched)."""
    if not callable(getattr(tracker, "predict_windows", None)) or mode == "off":
        return False
    if mode == "on":
        return True
    device = getattr(tracker, "device", None)
    return device is not None and getattr(device, "type", str(device)) != "cpu"


def _check_batch(name: str, out, shape: tuple, start: int) -> np.ndarray:
    where = f"in the batch of windows starting at frame {start}"
    if out is None:
        raise TrackerOutputError(f"tracker {name!r}: predict_windows returned None {where}")
    a = np.asarray(out)
    if a.shape != shape:
        raise TrackerOutputError(f"tracker {name!r}: predict_windows returned shape {a.shape} {where}; expected {shape}")
    return _check_probabilities(name, a, where)


def _select_examples(seq: Sequence, plan: WindowPlan, count: int) -> np.ndarray:
    """Window indices to keep for figures: in each of ``count`` equal parts of the window list, the one
    with the most occluded moving truth (or, without truth, the most change in observed occupancy)."""
    W = len(plan.starts)
    if count <= 0 or W == 0:
        return np.zeros(0, np.int64)
    L, k = plan.length, plan.shown
    scores = np.zeros(W)
    for i, s in enumerate(plan.starts):
        s = int(s)
        if seq.has_truth:
            tr = np.asarray(seq.truth[s : s + L]) > 0
            vis = np.asarray(seq.grids[s : s + L, VISIBILITY]) > 0
            static = tr.all(axis=0)
            scores[i] = np.count_nonzero(tr[k:] & ~vis[k:] & ~static)
        else:
            occ = np.asarray(seq.grids[s : s + L, OCCUPANCY]).astype(np.int16)
            scores[i] = np.abs(np.diff(occ, axis=0)).sum()
    parts = np.array_split(np.arange(W), min(count, W))
    return np.array([p[np.argmax(scores[p])] for p in parts if len(p)], np.int64)


def _fingerprint(seq: Sequence) -> str:
    h = hashlib.sha1((seq.path / "meta.json").read_bytes())
    return h.hexdigest()


class _Scorer:
    """Every score of one tracker, accumulated window by window (targets, recalls, episodes, examples)."""

    def __init__(self, seq: Sequence, plan: WindowPlan, config: EvaluationConfig, targets: list[str],
                 has_labels: bool, with_episodes: bool, example_slot: dict[int, int]):
        L, t = plan.length, config.threshold
        self.plan, self.threshold, self.example_slot = plan, t, example_slot
        self.acc = {name: TargetAccumulator(L, t) for name in targets}
        self.cls = ClassRecallAccumulator(L, seq.object_classes, t) if has_labels else None
        self.hid = ClassRecallAccumulator(L, seq.object_classes, t) if has_labels else None
        self.speed = ClassRecallAccumulator(L, speed_bin_names(), t, cells_name="visible_cells") if has_labels else None
        self.episodes = (EpisodeAccumulator(seq.object_classes, seq.geometry.resolution_m, config.episode_near_m, t)
                         if with_episodes else None)
        self.examples = np.zeros((len(example_slot), L) + seq.geometry.shape, np.float32)
        self.predicts = False  # whether the tracker predicted any occupied cell at a blanked frame
        self.tracker_s = self.scoring_s = 0.0

    def add(self, w: _WindowData, pred: np.ndarray) -> None:
        t0 = time.perf_counter()
        a = self.acc
        codes = PredictionCodes(pred, self.threshold)  # binned once, shared by every target
        if not self.predicts:
            self.predicts = bool((pred[self.plan.shown :] >= self.threshold).any())
        a["visible"].add_with_subset(codes, w.occupancy, w.visible_mask, w.dynamic_mask, a["dynamic"])
        if w.moving_target is not None:
            a[MOVING_TARGET].add(codes, w.moving_target, w.moving_mask)
        if w.occluded_target is not None:
            a["occluded"].add(codes, w.occluded_target, w.occluded_mask)
        if w.truth is not None:
            a["truth"].add(codes, w.truth, w.all_mask)
        if w.labels is not None:
            self.cls.add(pred, w.labels, w.positive)
            self.hid.add(pred, w.labels, w.positive & w.hidden)
        if w.speed is not None:
            self.speed.add(pred, w.speed, w.seen_object)
        if w.episodes:
            self.episodes.add(pred, w.surface, w.episodes)
        e = self.example_slot.get(w.index)
        if e is not None:
            self.examples[e] = pred
        self.scoring_s += time.perf_counter() - t0

    def entry(self, name: str, info: dict, horizons: np.ndarray, boot: np.ndarray, confidence: float,
              steps_run: int) -> dict:
        """The tracker's part of the results document."""
        blanked = self.plan.blanked
        entry = {
            "name": name,
            **{k: v for k, v in info.items() if k != "name"},
            # No occupied cell at any blanked frame: never a verdict's leader or the best of its family.
            "predicts_nothing": not self.predicts,
            "metrics": {t: a.summary(horizons, boot, confidence, blanked) for t, a in self.acc.items()},
            "timing": {
                "tracker_seconds": self.tracker_s,
                "scoring_seconds": self.scoring_s,
                "ms_per_step": 1000.0 * self.tracker_s / steps_run if steps_run else None,
                "steps": steps_run,
            },
        }
        if self.cls is not None:
            entry["occlusion_recall_by_class"] = self.cls.summary(blanked)
            entry["hidden_object_recall_by_class"] = self.hid.summary(blanked)
            entry["visible_recall_by_speed"] = self.speed.summary(blanked)
        if self.episodes is not None:
            entry["hidden_episodes"] = self.episodes.summary()
        return entry


def _run_batched(name: str, tracker, windows: list[_WindowData], plan: WindowPlan, geometry, scorer: _Scorer, bar) -> None:
    """The tracker's batched mode: many windows in one ``predict_windows`` call (same numbers as stepping)."""
    L = plan.length
    for b in range(0, len(windows), BATCH_WINDOWS):
        ws = windows[b : b + BATCH_WINDOWS]
        ta = time.perf_counter()
        try:
            out = tracker.predict_windows(np.stack([w.grids for w in ws]), plan.shown, np.stack([w.egomotion for w in ws]))
        except Exception as e:
            raise TrackerFailure(f"tracker {name!r} failed in predict_windows on the windows starting at frames "
                                 f"{ws[0].start}..{ws[-1].start}: {type(e).__name__}: {e}") from e
        tb = time.perf_counter()
        preds = _check_batch(name, out, (len(ws), L) + geometry.shape, ws[0].start)
        scorer.tracker_s += tb - ta
        for w, pred in zip(ws, preds):
            scorer.add(w, pred)
            if bar is not None:
                bar.update(1)


def _run_stepped(name: str, tracker, windows: list[_WindowData], plan: WindowPlan, geometry, scorer: _Scorer, bar) -> None:
    """``reset`` then ``step`` through each window: the shown frames, then ``None`` for the blanked ones."""
    L = plan.length
    for w in windows:
        pred = np.empty((L,) + geometry.shape, np.float32)
        ta = time.perf_counter()
        i = -1
        try:
            tracker.reset(geometry)
            for i in range(L):
                out = tracker.step(w.grids[i] if i < plan.shown else None, w.egomotion[i])
                pred[i] = _check_output(name, out, geometry.shape, w.start, i, plan)
        except TrackerOutputError:
            raise
        except Exception as e:
            what = "reset()" if i < 0 else f"step {i} ({'shown frame' if i < plan.shown else f'blanked +{i - plan.shown + 1}'})"
            raise TrackerFailure(f"tracker {name!r} failed in the window starting at frame {w.start}, {what}: "
                                 f"{type(e).__name__}: {e}") from e
        scorer.tracker_s += time.perf_counter() - ta
        scorer.add(w, pred)
        if bar is not None:
            bar.update(1)


def _check_inputs(seq: Sequence, trackers: Mapping[str, Tracker], tracker_egomotion) -> np.ndarray | None:
    if not trackers:
        raise ValueError("no trackers to evaluate")
    for name, tr in trackers.items():
        if not isinstance(tr, Tracker):
            raise TypeError(f"{name!r} is a {type(tr).__name__}, not a Tracker (needs name, reset(geometry), step(frame, egomotion))")
    if tracker_egomotion is None:
        return None
    tracker_egomotion = np.asarray(tracker_egomotion, dtype=np.float64)
    if tracker_egomotion.shape != (seq.frames, 3) or not np.all(np.isfinite(tracker_egomotion)):
        raise ValueError(f"tracker egomotion must be finite with shape ({seq.frames}, 3); got {tracker_egomotion.shape}")
    return tracker_egomotion


class _Examples:
    """The windows kept for figures: their inputs, truth and score mask (every tracker's predictions are
    kept by its :class:`_Scorer`)."""

    def __init__(self, seq: Sequence, plan: WindowPlan, count: int, with_truth: bool, has_labels: bool):
        L, shape = plan.length, seq.geometry.shape
        self.index = _select_examples(seq, plan, count)
        self.slot = {int(w): e for e, w in enumerate(self.index)}
        n = len(self.index)
        self.grids = np.zeros((n, L, 2) + shape, np.uint8)
        self.truth = np.zeros((n, L) + shape, np.uint8) if with_truth else None
        self.labels = np.full((n, L) + shape, -1, np.int16) if has_labels else None
        self.mask = np.zeros((n, L) + shape, bool)

    def keep(self, w: _WindowData) -> None:
        e = self.slot.get(w.index)
        if e is None:
            return
        self.grids[e] = w.grids
        self.mask[e] = w.visible_mask
        if self.truth is not None:  # the occluded target: visible-surface truth where the sequence has it
            self.truth[e] = w.occluded_target
        if self.labels is not None:
            self.labels[e] = w.labels

    def arrays(self, plan: WindowPlan) -> dict[str, np.ndarray]:
        out = {
            "window_index": self.index,
            "window_start": plan.starts[self.index] if len(self.index) else np.zeros(0, np.int64),
            "grids": self.grids,
            "score_mask": self.mask,
            "horizon": plan.horizons,
        }
        if self.truth is not None:
            out["truth"] = self.truth
        if self.labels is not None:
            out["labels"] = self.labels
        return out


def evaluate(
    seq: Sequence,
    trackers: Mapping[str, Tracker],
    config: EvaluationConfig | None = None,
    *,
    tracker_info: Mapping[str, dict] | None = None,
    progress: bool = True,
    notes: list[str] | None = None,
    tracker_egomotion: np.ndarray | None = None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """Evaluate every tracker on the same windows of ``seq``.

    tracker_egomotion: (frames, 3) egomotion T_{t,t-1} handed to the trackers instead of the
    sequence's (e.g. a KISS-ICP estimate); the masks, targets and truth stay the sequence's own.

    Returns the results document (see :mod:`trackcmp.evaluation.results`) and the example arrays.
    Raises ValueError for a sequence too short for one window and TrackerOutputError (naming the
    tracker, window and step) for an output that is not a grid of probabilities.
    """
    config = config or EvaluationConfig()
    tracker_egomotion = _check_inputs(seq, trackers, tracker_egomotion)
    plan = plan_windows(seq, config)
    g = seq.geometry
    L = plan.length
    has_truth = seq.has_truth
    has_surface = seq.surface is not None
    has_labels = (has_truth or has_surface) and seq.has_objects
    names = list(trackers)

    # 1. What every tracker is scored against: the static structure and the hidden-object episodes.
    t0 = time.perf_counter()
    static = estimate_static(seq, moving=plan.moving, share=config.static_share, margin_cells=config.static_margin_cells,
                             chunk_frames=config.chunk_frames)
    episodes = find_episodes(seq, config.chunk_frames) if (has_surface and seq.has_objects) else None
    background_s = time.perf_counter() - t0
    # The moving score needs the objects' velocities, and cells to find them in (surface or footprint truth).
    targets = ([MOVING_TARGET] if has_labels else []) + ["dynamic", "visible"]
    if has_truth or has_surface:
        targets.append("occluded")
    if has_truth:
        targets.append("truth")
    examples = _Examples(seq, plan, config.examples, has_truth or has_surface, has_labels)
    scorers = {n: _Scorer(seq, plan, config, targets, has_labels, episodes is not None, examples.slot) for n in names}

    # 2. Every tracker on the same windows, read and prepared once per chunk.
    bar = None
    if progress:
        from tqdm.auto import tqdm

        # one count per window of each tracker: say so, and name the tracker running (set below)
        bar = tqdm(total=len(plan.starts) * len(names), desc=f"evaluate {len(names)} trackers x {len(plan.starts)} windows",
                   unit="window", dynamic_ncols=True)
    wall0 = time.perf_counter()
    read_s = prep_s = 0.0
    for first, starts in _chunks(plan, config.chunk_frames):
        t0 = time.perf_counter()
        chunk = seq.window(int(starts[0]), int(starts[-1]) + L - int(starts[0]))
        t1 = time.perf_counter()
        windows = _prepare(seq, plan, chunk, starts, first, tracker_egomotion, static, episodes, config.moving_speed_mps)
        prep_s += time.perf_counter() - t1
        read_s += t1 - t0
        for w in windows:
            examples.keep(w)
        for name in names:
            if bar is not None:
                bar.set_postfix_str(name)
            run = _run_batched if _use_batches(trackers[name], config.batched) else _run_stepped
            run(name, trackers[name], windows, plan, g, scorers[name], bar)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0

    # 3. The summaries, intervals and paired differences, and the document.
    W = len(plan.starts)
    boot = bootstrap_indices(W, config.bootstrap, config.seed)
    info = dict(tracker_info or {})
    tracker_results = {n: scorers[n].entry(n, info.get(n, {}), plan.horizons, boot, config.confidence, W * L) for n in names}
    example_arrays = examples.arrays(plan)
    for k_, name in enumerate(names):
        example_arrays[f"pred_{k_}"] = scorers[name].examples
        for t, a in scorers[name].acc.items():
            example_arrays[f"counts_{k_}_{t}"] = a.counts()
    example_arrays["tracker_names"] = np.array(names)
    paired = {}
    if len(names) > 1:
        for t in targets:
            paired[t] = paired_differences({n: f1_from_counts(scorers[n].acc[t].counts()) for n in names}, boot, config.confidence)
    timing = {"wall_seconds": wall, "read_seconds": read_s, "prepare_seconds": prep_s, "background_seconds": background_s,
              "windows": W, "frames_per_window": L}
    results = _document(seq, config, plan, targets, static, episodes, tracker_results, paired, timing, notes)
    return results, example_arrays


def _document(seq: Sequence, config: EvaluationConfig, plan: WindowPlan, targets: list[str], static: StaticStructure,
              episodes, tracker_results: dict, paired: dict, timing: dict, notes) -> dict:
    """The results document (:mod:`trackcmp.evaluation.results`)."""
    has_surface = seq.surface is not None
    return {
        "schema": SCHEMA_NAME,
        "schema_version": SCHEMA_VERSION,
        "trackcmp_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "sequence": _sequence_section(seq),
        "config": config.to_dict(),
        "protocol": plan.to_dict(),
        "targets": {t: TARGETS_DOC["occluded_footprint" if (t == "occluded" and not has_surface) else t] for t in targets},
        "headline": next(t for t in TARGET_ORDER if t in targets),
        "static_structure": static.to_dict(),
        "truth_kind": "visible-surface" if has_surface else ("footprint" if seq.has_truth else None),
        "episodes_found": None if episodes is None else len(episodes),
        "trackers": tracker_results,
        "paired_f1": paired,
        "timing": timing,
        "notes": list(notes or []),
    }


def _sequence_section(seq: Sequence) -> dict:
    """What the results say of the sequence scored."""
    return {
        "path": str(seq.path),
        "meta_sha1": _fingerprint(seq),
        "frames": seq.frames,
        "frame_rate_hz": seq.frame_rate_hz,
        "geometry": seq.geometry.to_dict(),
        "has_truth": seq.has_truth,
        "has_objects": seq.has_objects,
        "has_surface": seq.surface is not None,
        "format_version": seq.version,
        "object_classes": list(seq.object_classes),
        "sensor": seq.sensor,
        "provenance": seq.provenance,
    }
