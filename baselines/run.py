"""Running baseline trackers over a sequence: tracks with MOT metrics, occupancy F1 per blanked frame.

The splits: the first ``train_fraction`` of a sequence's frames are its *training* split, the rest
its *test* split (frames never overlap).  Parameters are tuned on the training split only
(:mod:`baselines.tune`) and reported on the test split.

The blanking protocol is the paper's: with 0-based frame index t counted from the start of the
run, frames with ``t mod (shown + blanked) >= shown`` are blanked (the tracker gets ``None``);
the run is continuous (no reset between cycles), as a deployed tracker would run.  Occupancy F1 of
each blanked frame is computed against the unoccluded truth on all cells where the sequence has
truth, and against the real observation of that frame on its visible cells.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trackcmp import se2
from trackcmp.metrics import batch_confusion, f1_from_counts
from trackcmp.sequence import Sequence

from .config import TrackerConfig
from .mot import mot_summary, observed_objects


def split_range(frames: int, split: str, train_fraction: float = 0.5) -> tuple[int, int]:
    """(start, stop) frame range of ``split`` in ``train | test | all``."""
    if not (0 < train_fraction < 1):
        raise ValueError(f"train_fraction must lie in (0, 1); got {train_fraction}")
    cut = int(round(frames * train_fraction))
    if split == "all":
        return 0, frames
    if split == "train":
        return 0, cut
    if split == "test":
        return cut, frames
    raise ValueError(f"split must be 'train', 'test' or 'all'; got {split!r}")


def config_for(seq: Sequence, config: TrackerConfig | None) -> TrackerConfig:
    """The config with the sequence's frame period, and egomotion required if the sensor moves."""
    base = config or TrackerConfig()
    moving = bool(np.any(np.abs(np.asarray(seq.egomotion[1:])) > 1e-9)) if seq.frames > 1 else False
    return TrackerConfig(**{**base.model_dump(), "frame_period_s": 1.0 / seq.frame_rate_hz, "require_egomotion": moving or base.require_egomotion})


@dataclass
class Run:
    """What one pass of a tracker over frames start..stop-1 produced."""

    start: int
    stop: int
    blank_index: np.ndarray  # (L,) 0 = observed, k = k-th blanked frame of its cycle
    counts_truth: np.ndarray | None  # (L, 4) tp fp fn tn against the unoccluded truth (all cells)
    counts_observed: np.ndarray  # (L, 4) against the real observation on its visible cells
    tracks: list[np.ndarray] = field(default_factory=list)  # per frame, TRACK_DTYPE in the sequence world frame


def run_tracker(seq: Sequence, tracker, start: int, stop: int, shown: int | None = None, blanked: int = 0, chunk: int = 200) -> Run:
    """Feed frames start..stop-1 to ``tracker`` (reset first), blanking by the protocol when ``shown``."""
    if not (0 <= start < stop <= seq.frames):
        raise ValueError(f"frames {start}..{stop - 1} are not inside the sequence's 0..{seq.frames - 1}")
    tracker.reset(seq.geometry)
    L = stop - start
    blank_index = np.zeros(L, np.int64)
    if shown:
        phase = np.arange(L) % (shown + blanked)
        blank_index = np.where(phase >= shown, phase - shown + 1, 0)
    counts_truth = np.zeros((L, 4), np.int64) if seq.has_truth else None
    counts_obs = np.zeros((L, 4), np.int64)
    tracks = []
    origin = np.asarray(seq.poses[start], float)
    has_tracks = hasattr(tracker, "tracks")
    for c0 in range(start, stop, chunk):
        w = seq.window(c0, min(chunk, stop - c0))
        for i in range(len(w)):
            t = c0 + i - start
            frame = None if blank_index[t] else w.grids[i]
            ego = None if t == 0 else w.egomotion[i]
            pred = tracker.step(frame, ego)
            counts_obs[t] = batch_confusion(pred, w.grids[i, 1], w.grids[i, 0])
            if counts_truth is not None:
                counts_truth[t] = batch_confusion(pred, w.truth[i])
            if has_tracks:
                tr = tracker.tracks(moved_only=True)
                if len(tr):
                    xy = se2.apply(origin, np.stack([tr["x"], tr["y"]], axis=-1))
                    v = se2.apply(np.array([0.0, 0.0, origin[2]]), np.stack([tr["vx"], tr["vy"]], axis=-1))
                    tr = tr.copy()
                    tr["x"], tr["y"], tr["vx"], tr["vy"] = xy[:, 0], xy[:, 1], v[:, 0], v[:, 1]
                tracks.append(tr)
    return Run(start, stop, blank_index, counts_truth, counts_obs, tracks)


def f1_per_blanked_frame(run: Run, against: str = "truth") -> list[float]:
    """Pooled F1 (counts summed over cycles) for blanked frame 1, 2, ...; ``against`` truth or observed."""
    counts = run.counts_truth if against == "truth" else run.counts_observed
    if counts is None:
        raise ValueError("this sequence has no unoccluded truth")
    k = int(run.blank_index.max(initial=0))
    return [float(f1_from_counts(counts[run.blank_index == j].sum(axis=0))) for j in range(1, k + 1)]


def mot_of_run(seq: Sequence, run: Run, max_distance_m: float = 2.0, occlusion_frames: int = 10) -> dict:
    """MOTA / MOTP / IDF1 of a run's tracks against the sequence's ground-truth objects.

    An object counts in a frame when it is on the grid (any class, parked cars included) and was seen
    (an occupied visible cell inside its footprint) in this frame or in the ``occlusion_frames``
    before it within the run: a tracker is expected to hold objects through short occlusions, not
    to know of objects it has never seen.  Matching: centre distance up to ``max_distance_m`` (2 m,
    as nuScenes does: a laser sees a car's near side, whose centroid is up to half a length off).
    """
    if not seq.has_objects:
        raise ValueError(f"{seq.path} has no ground-truth objects")

    def frames():
        last_seen: dict[int, int] = {}
        for t, f in enumerate(range(run.start, run.stop)):
            objs = seq.objects(f)
            on_grid = observed_objects(objs, seq.poses[f], seq.geometry, None, seq.object_classes)
            seen = observed_objects(objs, seq.poses[f], seq.geometry, np.asarray(seq.grids[f]), seq.object_classes)
            for i in objs["id"][seen]:
                last_seen[int(i)] = t
            recent = np.array([t - last_seen.get(int(i), -(10**9)) <= occlusion_frames for i in objs["id"]], bool)
            objs = objs[on_grid & recent] if len(objs) else objs
            tr = run.tracks[t]
            yield objs["id"], np.stack([objs["x"], objs["y"]], -1), tr["id"], np.stack([tr["x"], tr["y"]], -1)

    return mot_summary(frames(), max_distance_m)


def evaluate_sequence(
    seq: Sequence,
    config: TrackerConfig | None = None,
    split: str = "test",
    train_fraction: float = 0.5,
    shown: int = 10,
    blanked: int = 10,
    references: tuple[str, ...] = ("persistence", "static"),
    max_distance_m: float = 2.0,
) -> dict:
    """MOT metrics (all frames shown) and occupancy F1 per blanked frame (protocol) on one split."""
    from . import make_tracker
    from .tracker import KalmanOccupancyTracker

    cfg = config_for(seq, config)
    start, stop = split_range(seq.frames, split, train_fraction)
    report: dict = {"sequence": str(seq.path), "split": split, "frames": [start, stop], "config": cfg.model_dump()}
    if seq.has_objects:
        run = run_tracker(seq, KalmanOccupancyTracker(cfg), start, stop)
        report["mot"] = mot_of_run(seq, run, max_distance_m)
    occ = {}
    for name in ("kalman",) + tuple(references):
        run = run_tracker(seq, make_tracker(name, cfg), start, stop, shown=shown, blanked=blanked)
        entry = {"f1_vs_observed": f1_per_blanked_frame(run, "observed")}
        if run.counts_truth is not None:
            entry["f1_vs_truth"] = f1_per_blanked_frame(run, "truth")
        occ[name] = entry
    report["occupancy"] = occ
    return report
