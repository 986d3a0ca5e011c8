"""Running baseline trackers over a sequence: tracks with MOT metrics, occupancy F1 per blanked frame.

The splits: the first ``train_fraction`` of a sequence's frames are its *training* split, the rest
its *test* split (frames never overlap; the boundary is the shared evaluator's,
:func:`trackcmp.evaluation.split_frames` with ``test_fraction = 1 - train_fraction``).  Parameters
are tuned on the training split only (:mod:`baselines.tune`) and reported on the test split.

MOT metrics come from one continuous run with every frame shown (:func:`run_tracker`,
:func:`mot_of_run`), as a deployed tracker would run.  Occupancy F1 is not computed here: it comes
from the shared evaluator (:func:`occupancy_f1`, :mod:`trackcmp.evaluation`), so that a tuned
baseline is scored, and tuned, by the protocol every tracker is compared on: windows of ``shown``
frames, then ``blanked`` frames predicted, the tracker reset at the start of each window; F1 of each
blanked frame against the real observation on its visible cells and, where the sequence has it,
against the unoccluded truth on all cells.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trackcmp import se2
from trackcmp.errors import BadField
from trackcmp.evaluation import EvaluationConfig, evaluate, split_frames
from trackcmp.sequence import Sequence

from .config import TrackerConfig
from .mot import mot_summary, observed_objects


def split_range(frames: int, split: str, train_fraction: float = 0.5) -> tuple[int, int]:
    """(start, stop) frame range of ``split`` in ``train | test | all``."""
    if not (0 < train_fraction < 1):
        raise BadField("train_fraction", f"must lie in (0, 1); got {train_fraction}")
    if split not in ("train", "test", "all"):
        raise BadField("split", f"must be 'train', 'test' or 'all'; got {split!r}")
    return split_frames(frames, split, 1.0 - train_fraction)


def config_for(seq: Sequence, config: TrackerConfig | None) -> TrackerConfig:
    """The config with the sequence's frame period, and egomotion required if the sensor moves."""
    base = config or TrackerConfig()
    moving = bool(np.any(np.abs(np.asarray(seq.egomotion[1:])) > 1e-9)) if seq.frames > 1 else False
    return TrackerConfig(**{**base.model_dump(), "frame_period_s": 1.0 / seq.frame_rate_hz, "require_egomotion": moving or base.require_egomotion})


@dataclass
class Run:
    """What one continuous pass of a tracker over frames start..stop-1, every frame shown, produced."""

    start: int
    stop: int
    tracks: list[np.ndarray] = field(default_factory=list)  # per frame, TRACK_DTYPE in the sequence world frame


def run_tracker(seq: Sequence, tracker, start: int, stop: int, chunk: int = 200) -> Run:
    """Feed frames start..stop-1 to ``tracker`` (reset first), every frame shown, and keep its tracks."""
    if not (0 <= start < stop <= seq.frames):
        raise ValueError(f"frames {start}..{stop - 1} are not inside the sequence's 0..{seq.frames - 1}")
    tracker.reset(seq.geometry)
    tracks = []
    origin = np.asarray(seq.poses[start], float)
    has_tracks = hasattr(tracker, "tracks")
    for c0 in range(start, stop, chunk):
        w = seq.window(c0, min(chunk, stop - c0))
        for i in range(len(w)):
            t = c0 + i - start
            tracker.step(w.grids[i], None if t == 0 else w.egomotion[i])
            if has_tracks:
                tr = tracker.tracks(moved_only=True)
                if len(tr):
                    xy = se2.apply(origin, np.stack([tr["x"], tr["y"]], axis=-1))
                    v = se2.apply(np.array([0.0, 0.0, origin[2]]), np.stack([tr["vx"], tr["vy"]], axis=-1))
                    tr = tr.copy()
                    tr["x"], tr["y"], tr["vx"], tr["vy"] = xy[:, 0], xy[:, 1], v[:, 0], v[:, 1]
                tracks.append(tr)
    return Run(start, stop, tracks)


def occupancy_f1(seq: Sequence, trackers: dict, split: str = "test", train_fraction: float = 0.5, shown: int = 10,
                 blanked: int = 10) -> dict[str, dict[str, list[float]]]:
    """F1 of blanked frames 1..``blanked`` of each tracker on the split's windows, by the shared evaluator.

    Returns, per tracker name, ``f1_vs_observed`` (the observation's visible cells, and the predictable
    space for a moving sensor) and, where the sequence has truth, ``f1_vs_truth`` (full-footprint truth,
    every cell); each the F1 of the counts pooled over windows.  Raises ValueError for a split too
    short for one window.
    """
    config = EvaluationConfig(shown=shown, hidden=blanked, split=split, test_fraction=1.0 - train_fraction,
                              bootstrap=0, examples=0)
    results, _ = evaluate(seq, trackers, config, progress=False)
    out = {}
    for name, entry in results["trackers"].items():
        out[name] = {}
        for target, key in (("visible", "f1_vs_observed"), ("truth", "f1_vs_truth")):
            if target in entry["metrics"]:
                m = entry["metrics"][target]
                by_horizon = dict(zip(m["horizon"], m["pooled_f1"]))
                out[name][key] = [float(by_horizon[h]) for h in range(1, blanked + 1)]
    return out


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
    """MOT metrics (one continuous run, all frames shown) and occupancy F1 per blanked frame (the shared evaluator) on one split."""
    from . import make_tracker
    from .tracker import KalmanOccupancyTracker

    cfg = config_for(seq, config)
    start, stop = split_range(seq.frames, split, train_fraction)
    report: dict = {"sequence": str(seq.path), "split": split, "frames": [start, stop], "config": cfg.model_dump()}
    if seq.has_objects:
        run = run_tracker(seq, KalmanOccupancyTracker(cfg), start, stop)
        report["mot"] = mot_of_run(seq, run, max_distance_m)
    occ = occupancy_f1(seq, {name: make_tracker(name, cfg) for name in ("kalman",) + tuple(references)}, split,
                       train_fraction, shown, blanked)
    report["occupancy"] = occ
    return report
