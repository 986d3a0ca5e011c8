"""Hidden-object episodes: an object that the sensor saw becomes fully invisible for k frames.

This measures the paper's claim, tracking through occlusion, instead of picturing it.  It needs the
visible-surface truth (``surface`` labels, :mod:`trackcmp.simulate.surface`, or the KITTI boxes of
:mod:`trackcmp.readers.kitti_labels`) and the per-frame object lists.

* An object's state in a frame: **seen** when at least one of its visible-surface cells is visible in
  that frame's observation; **hidden** when it has visible-surface cells (it lies in the sensor's
  field of view and range) but none of them is visible (another object or structure hides it);
  **absent** otherwise (not listed, outside the field of view, off the grid).
* An **episode** is a maximal run of consecutive hidden frames of one object right after a frame in
  which it was seen; its duration k is the run's length.  Runs that follow an absent frame (an
  object never seen before) are not episodes.
* Scoring (:class:`EpisodeAccumulator`): an episode is scored in every test window whose shown
  frames include the frame before it and at least its first hidden frame (so the tracker saw the
  object and then its occlusion); its frames inside the window (shown or blanked) are scored:
  the **recall** of its visible-surface cells (predicted occupied / all), and whether any cell
  predicted occupied lies within ``near_m`` metres (default :data:`DEFAULT_NEAR_M`) of one of them
  (**near**: the tracker still predicts something where the object is, if not cell-exact).
  Each scored episode gives its pooled recall and its share of near frames; summaries average
  them over episodes, by duration (1-2, 3-5, 6-10, 11+ frames) and by object class.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sequence import SURFACE_OBJECT, SURFACE_OTHER, VISIBILITY, Sequence

DEFAULT_NEAR_M = 1.0
DURATION_BINS = ((1, 2), (3, 5), (6, 10), (11, None))
SEEN, HIDDEN, ABSENT = 0, 1, 2


def _bin_name(lo: int, hi: int | None) -> str:
    return f"{lo}+" if hi is None else f"{lo}-{hi}"


@dataclass
class Episodes:
    """Episodes of one sequence: parallel arrays, one entry per episode.

    object_id, cls: the object; start: first hidden frame; length: hidden frames in a row;
    slots: for every frame of every episode (concatenated, ``offsets[i]:offsets[i+1]``) the
    object's position in that frame's object list.
    """

    object_id: np.ndarray
    cls: np.ndarray
    start: np.ndarray
    length: np.ndarray
    offsets: np.ndarray
    slots: np.ndarray

    def __len__(self) -> int:
        return int(self.start.size)

    def slot(self, episode: int, frame: int) -> int:
        return int(self.slots[self.offsets[episode] + frame - self.start[episode]])


def object_states(surface: np.ndarray, visible: np.ndarray, object_offsets: np.ndarray) -> np.ndarray:
    """State (SEEN, HIDDEN, ABSENT) of every object row of F consecutive frames.

    surface: (F, rows, cols) labels of those frames; visible: (F, rows, cols) their visibility;
    object_offsets: (F + 1,) object rows of frame i at ``object_offsets[i]:object_offsets[i+1]``
    relative to the first.  Returns (rows,) uint8.
    """
    row, flat = object_rows(surface, object_offsets)
    n = int(object_offsets[-1])
    cells = np.bincount(row, minlength=n)[:n]
    seen = np.bincount(row[np.asarray(visible).reshape(-1)[flat] > 0], minlength=n)[:n]
    return np.where(seen > 0, SEEN, np.where(cells > 0, HIDDEN, ABSENT)).astype(np.uint8)


def object_rows(surface: np.ndarray, object_offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cells of listed objects in F frames of surface labels, found sparsely: (object row, flat cell index).

    object row = ``object_offsets[frame] + k`` for label ``SURFACE_OBJECT + k`` (k within that frame's list).
    """
    lab_all = np.asarray(surface).reshape(-1)
    flat = np.flatnonzero(lab_all >= SURFACE_OBJECT)
    lab = lab_all[flat].astype(np.int64) - SURFACE_OBJECT
    frame = flat // int(np.prod(surface.shape[1:]))
    offs = np.asarray(object_offsets, np.int64)
    ok = (lab != SURFACE_OTHER - SURFACE_OBJECT) & (lab < np.diff(offs)[frame])
    return offs[frame[ok]] + lab[ok], flat[ok]


def find_episodes_in(frame: np.ndarray, obj_id: np.ndarray, cls: np.ndarray, slot: np.ndarray, state: np.ndarray) -> Episodes:
    """Episodes from one row per (frame, object): its frame, id, class, slot and state (any order)."""
    order = np.lexsort((frame, obj_id))
    f, i, c, s, st = frame[order], obj_id[order], cls[order], slot[order], state[order]
    n = f.size
    if n == 0:
        z = np.zeros(0, np.int64)
        return Episodes(z, z, z, z, np.zeros(1, np.int64), z)
    new_run = np.ones(n, bool)
    new_run[1:] = (i[1:] != i[:-1]) | (f[1:] != f[:-1] + 1) | (st[1:] != st[:-1])
    starts = np.flatnonzero(new_run)
    ends = np.append(starts[1:], n)
    hidden = st[starts] == HIDDEN
    prev = starts - 1
    after_seen = (prev >= 0) & (i[np.maximum(prev, 0)] == i[starts]) & (f[np.maximum(prev, 0)] == f[starts] - 1) \
        & (st[np.maximum(prev, 0)] == SEEN)
    keep = hidden & after_seen
    a, b = starts[keep], ends[keep]
    length = (b - a).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(length)]).astype(np.int64)
    idx = np.concatenate([np.arange(x, y) for x, y in zip(a, b)]) if a.size else np.zeros(0, np.int64)
    return Episodes(i[a].astype(np.int64), c[a].astype(np.int64), f[a].astype(np.int64), length, offsets,
                    s[idx].astype(np.int64))


def find_episodes(seq: Sequence, chunk_frames: int = 512) -> Episodes:
    """Every hidden-object episode of a sequence with visible-surface truth and objects."""
    if seq.surface is None or not seq.has_objects:
        raise ValueError(f"{seq.path}: hidden-object episodes need visible-surface truth and objects")
    frames, ids, cls, slots, states = [], [], [], [], []
    for a in range(0, seq.frames, chunk_frames):
        b = min(a + chunk_frames, seq.frames)
        w = seq.window(a, b - a)
        counts = np.array([len(o) for o in w.objects], np.int64)
        offs = np.concatenate([[0], np.cumsum(counts)])
        objs = np.concatenate(w.objects) if counts.sum() else np.zeros(0, w.objects[0].dtype)
        f = np.repeat(np.arange(a, b), counts)
        frames.append(f)
        slots.append(np.arange(int(offs[-1])) - offs[f - a])
        ids.append(objs["id"])
        cls.append(objs["cls"])
        states.append(object_states(w.surface, w.grids[:, VISIBILITY], offs))
    cat = np.concatenate
    return find_episodes_in(cat(frames), cat(ids), cat(cls), cat(slots), cat(states))


class EpisodeAccumulator:
    """Per tracker: the recall and the near share of every scored (window, episode) pair."""

    def __init__(self, classes: tuple[str, ...], resolution_m: float, near_m: float = DEFAULT_NEAR_M, threshold: float = 0.5):
        self.classes, self.near_m, self.threshold = tuple(classes), float(near_m), float(threshold)
        self.near_cells = near_m / resolution_m
        self.rows: list[tuple[int, int, float, float, int]] = []  # length, cls, recall, near share, frames

    def add(self, prediction: np.ndarray, surface: np.ndarray, pairs: list[tuple[int, int, int, np.ndarray, np.ndarray]]) -> None:
        """One window: prediction (L, rows, cols); surface (L, rows, cols) labels; pairs:
        (episode length, class, _, steps (n,), slots (n,)) of the episodes scored in it."""
        if not pairs:
            return
        pos = prediction >= self.threshold
        R = int(np.ceil(self.near_cells))
        H, W = surface.shape[1:]
        for length, cls, _, steps, slots in pairs:
            hit = tot = near = 0
            for j, k in zip(steps, slots):  # per episode-frame, never per cell
                rr, cc = np.nonzero(surface[j] == SURFACE_OBJECT + k)
                if rr.size == 0:
                    continue
                tot += rr.size
                hit += int(np.count_nonzero(pos[j, rr, cc]))
                r0, r1 = max(int(rr.min()) - R, 0), min(int(rr.max()) + R + 1, H)
                c0, c1 = max(int(cc.min()) - R, 0), min(int(cc.max()) + R + 1, W)
                pr, pc = np.nonzero(pos[j, r0:r1, c0:c1])
                if pr.size:
                    d2 = (pr[:, None] + r0 - rr[None, :]) ** 2 + (pc[:, None] + c0 - cc[None, :]) ** 2
                    near += bool(d2.min() <= self.near_cells**2 + 1e-9)
            if tot:
                self.rows.append((int(length), int(cls), hit / tot, near / len(steps), len(steps)))

    def summary(self) -> dict:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 5)

        def part(sel: np.ndarray) -> dict:
            n = int(sel.sum())
            return {
                "episodes": n,
                "frames": int(a[sel, 4].sum()),
                "recall": float(a[sel, 2].mean()) if n else None,
                "near": float(a[sel, 3].mean()) if n else None,
            }

        by_duration = {}
        for lo, hi in DURATION_BINS:
            sel = (a[:, 0] >= lo) & (a[:, 0] <= (hi if hi is not None else np.inf))
            by_duration[_bin_name(lo, hi)] = part(sel)
        by_class = {name: part(a[:, 1] == i) for i, name in enumerate(self.classes) if np.any(a[:, 1] == i)}
        return {"near_m": self.near_m, "all": part(np.ones(len(a), bool)), "by_duration": by_duration, "by_class": by_class}


def window_pairs(episodes: Episodes, start: int, shown: int, length: int) -> list[tuple[int, int, int, np.ndarray, np.ndarray]]:
    """The episodes scored in the window of frames ``start .. start+length-1`` with ``shown`` shown frames:
    seen in a shown frame just before, first hidden frame shown.  Returns (episode length, class,
    episode index, steps in the window, slots)."""
    if len(episodes) == 0:
        return []
    e0 = episodes.start
    sel = np.flatnonzero((e0 >= start + 1) & (e0 <= start + shown - 1))
    out = []
    for e in sel:
        first = int(e0[e])
        last = min(first + int(episodes.length[e]), start + length)
        frames = np.arange(first, last)
        slots = episodes.slots[episodes.offsets[e] + frames - first]
        out.append((int(episodes.length[e]), int(episodes.cls[e]), int(e), frames - start, slots))
    return out
