"""``trackcmp track``'s two jobs, as functions:

* on a sequence (:func:`run_on_sequence`): the Kalman occupancy tracker over a split of its frames;
  MOTA / MOTP / IDF1 where the sequence has ground-truth objects, and the tracks as JSON with ``out``;
  ``tune`` first searches parameters on the training split and reports on the test split;
* on KITTI-format detections (:func:`run_on_detections`): AB3DMOT-style 3D box tracking, written in
  the KITTI tracking result format (each frame's camera frame); in the world frame with ``poses``
  (a KITTI or TUM pose file) or ``odometry`` (KISS-ICP on the recording's clouds); scored against
  ``label_02`` with ``labels`` by the KITTI devkit's rules.

Each says how it went through ``echo`` (and ``warn``) and raises :class:`~trackcmp.errors.UserError`
for what the user can fix.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..errors import BadField, UserError
from .sources import Echo, say


def _user_error(e: Exception) -> UserError:
    """``e`` as the one-line error of the command: itself where it is one already (a :class:`BadField`
    keeps its field, for the command to name its option)."""
    return e if isinstance(e, UserError) else UserError(str(e))


def format_mot(m: dict, what: str = "this class") -> str:
    """MOT metrics (MOTA, MOTP, IDF1, ...) on one line; where the truth holds no object of ``what`` (MOTA
    would be -inf and MOTP NaN), says so and counts the boxes that are then all false positives."""
    if not m.get("num_objects"):
        return f"no ground truth for {what}: MOTA and MOTP undefined ({m.get('num_false_positives', 0)} boxes, all false positives)"
    motp = f"MOTP {m['motp']:.3f} m" if "motp_m" not in m or m.get("match", "dist") == "dist" else f"MOTP {m['motp']:.3f} (1 - IoU), {m['motp_m']:.3f} m"
    return (
        f"MOTA {m['mota']:.3f}  {motp}  IDF1 {m['idf1']:.3f}  "
        f"ID switches {m['num_switches']}  FP {m['num_false_positives']}  misses {m['num_misses']}  "
        f"objects {m['num_objects']} ({m['num_unique_objects']} unique)  frames {m['num_frames']}"
    )


# ------------------------------------------------------------------------------------------------
# The Kalman baseline on a sequence


def tracker_config(config: Path | None, model: str | None):
    """The baseline's :class:`~baselines.config.TrackerConfig` from a JSON file (or the defaults), with
    ``model`` as its motion model where given; OSError / ValueError for a bad file or field."""
    from baselines.config import TrackerConfig

    cfg = TrackerConfig.from_json(config) if config else TrackerConfig()
    if model is not None:
        cfg = TrackerConfig(**{**cfg.model_dump(), "motion_model": model})
    return cfg


def objective_words(best: dict) -> str:
    """How a tuner's best trial was scored, in words: ``(mean moving-object F1 over the blanked frames)``."""
    from trackcmp.evaluation.results import TARGET_TITLES

    target = best.get("target", "")
    title = {"observed": "the observation's visible cells, pooled", "truth": "full-footprint truth, pooled"}.get(target)
    return f"(mean F1 on {title or TARGET_TITLES.get(target, target)} over the blanked frames)"


def tune_on_training_split(seq, cfg, *, trials: int, seed: int, train_fraction: float, save_config: Path | None,
                           objective: str = "headline", echo: Echo = say, progress: Echo = say):
    """Random-search the baseline's parameters on the training split by ``objective`` (:data:`baselines.tune.OBJECTIVES`;
    each trial said to ``progress``); the best config, also written to ``save_config`` where given."""
    from baselines.run import split_range
    from baselines.tune import trial_line, tune as run_tune

    def trial(k, value, parts):
        progress(trial_line(k, value, parts))

    cfg, results = run_tune(seq, cfg, trials=trials, seed=seed, train_fraction=train_fraction, objective=objective, progress=trial)
    echo(f"tuned on frames {split_range(seq.frames, 'train', train_fraction)} (training split): best trial {results[0]['trial']}, "
         f"objective {results[0]['objective']:.4f} {objective_words(results[0])}")
    if save_config:
        cfg.to_json(save_config)
        echo(f"wrote {save_config}")
    return cfg


@dataclass
class SequenceTracking:
    """The baseline's run over frames [start, stop) of a sequence, with the config it ran with."""

    seq: object  # trackcmp.sequence.Sequence
    cfg: object  # baselines.config.TrackerConfig
    start: int
    stop: int
    run: object  # baselines.run's result: .tracks per frame

    def document(self, sequence) -> dict:
        """The tracks as ``trackcmp track --out`` writes them (world frame)."""
        frames = [
            {"frame": self.start + t, "tracks": [{k: (v.item() if hasattr(v, "item") else v) for k, v in zip(tr.dtype.names, row)} for row in tr]}
            for t, tr in enumerate(self.run.tracks)
        ]
        return {"sequence": str(sequence), "frame_of_reference": "sequence world frame (metres, m/s)", "config": self.cfg.model_dump(), "frames": frames}


def track_sequence(seq, cfg, split: str, train_fraction: float) -> SequenceTracking:
    """Run the Kalman baseline (``cfg`` fitted to the sequence's grid) over the ``split`` of ``seq``'s frames."""
    from baselines.run import config_for, run_tracker, split_range
    from baselines.tracker import KalmanOccupancyTracker

    cfg = config_for(seq, cfg)
    start, stop = split_range(seq.frames, split, train_fraction)
    return SequenceTracking(seq, cfg, start, stop, run_tracker(seq, KalmanOccupancyTracker(cfg), start, stop))


def write_json(path: Path, data) -> None:
    from ..atomic import write_text

    write_text(path, json.dumps(data, indent=1))


# ------------------------------------------------------------------------------------------------
# 3D boxes of KITTI-format detections


def resolve(path: Path, calib: Path, what: str) -> Path:
    """A file, or inside a directory the file named like the calibration (e.g. 0001.txt)."""
    if path.is_dir():
        candidate = path / calib.name
        if not candidate.is_file():
            raise FileNotFoundError(f"{what} directory {path} has no {calib.name} (named after the calibration file)")
        return candidate
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: no such file or directory")
    return path


def detection_files(path: Path, calib: Path) -> list[Path]:
    """Detection files: a file; a folder of NNNN.txt (the one named like the calibration); or the
    per-class layout DIR/<Class>/NNNN.txt (AB3DMOT's), whose classes are all read."""
    if path.is_dir() and not (path / calib.name).is_file():
        per_class = sorted(p / calib.name for p in path.iterdir() if p.is_dir() and (p / calib.name).is_file())
        if per_class:
            return per_class
        raise FileNotFoundError(
            f"detections directory {path} has neither {calib.name} (named after the calibration file) "
            f"nor per-class folders <Class>/{calib.name}"
        )
    return [resolve(path, calib, "detections")]


def box_config(config: Path | None, min_score: float | None, birth_min_score: float | None):
    """The 3D box tracker's :class:`~baselines.kitti3d.Box3DConfig`: a JSON file's (or the defaults), with the score thresholds given."""
    from baselines.kitti3d import Box3DConfig

    cfg = Box3DConfig(**json.loads(Path(config).read_text())) if config else Box3DConfig()
    if min_score is not None:
        cfg = Box3DConfig(**{**cfg.model_dump(), "min_score": min_score})
    if birth_min_score is not None:
        cfg = Box3DConfig(**{**cfg.model_dump(), "birth_min_score": birth_min_score})
    return cfg


def world_poses(poses, pose_frame, odometry, min_z, max_elevation, cal, n_frames, warn: Echo = say):
    """(T_world_lidar (N, 4, 4) from ``poses`` (a pose file) or ``odometry`` (KISS-ICP on a recording), or
    None; where the frame is said to be)."""
    import numpy as np

    from baselines.kitti3d import lidar_poses

    if poses is not None and odometry is not None:
        raise ValueError("give --poses or --odometry, not both")
    if poses is not None:
        from ..odometry import read_pose_file

        P, _ = read_pose_file(poses)
        return lidar_poses(P, cal, pose_frame), f"poses from {poses} ({pose_frame} frame)"
    if odometry is not None:
        from ..odometry import OdometryConfig, run_odometry
        from ..readers import open_source

        reader = open_source(odometry, max_frames=n_frames)
        result = run_odometry(reader, OdometryConfig(min_z_m=min_z, max_elevation_deg=max_elevation))
        if len(result) < n_frames:
            raise ValueError(f"KISS-ICP on {odometry} gave {len(result)} poses for {n_frames} frames" + (f": {result.error}" if result.error else ""))
        if not np.all(result.valid[:n_frames]):
            warn(f"warning: KISS-ICP marked {int((~result.valid[:n_frames]).sum())} frames invalid")
        return np.asarray(result.poses), f"KISS-ICP poses of {odometry} ({result.register_s / max(len(result), 1) * 1e3:.0f} ms a frame)"
    return None, "lidar frame (no poses)"


@dataclass
class BoxTracking:
    """3D box tracks of KITTI detections: the detections (and their files), the boxes tracked, in
    which frame, and how long the tracking took."""

    detections: object  # structured array
    files: list
    results: object  # structured array, as baselines.kitti3d.write_results writes
    n_frames: int
    frame_note: str
    seconds: float
    calib: object


def track_boxes(detections: Path, calib: Path, cfg, *, poses=None, pose_frame: str = "lidar", odometry=None,
                min_z=None, max_elevation=None, warn: Echo = say) -> BoxTracking:
    """Track KITTI-format 3D detections (``cfg``: :func:`box_config`), in the world frame where ``poses``
    or ``odometry`` gives one (:func:`world_poses`)."""
    import numpy as np

    from baselines.kitti3d import track_detections
    from trackcmp.readers.kitti_tracking import read_calib, read_detections
    from trackcmp.validate import check_box_frames

    cal = read_calib(calib)
    det_files = detection_files(detections, calib)
    parts = [read_detections(f) for f in det_files]
    for f, part in zip(det_files, parts):
        check_box_frames(part["frame"], calib, f)  # before tracking loops over every frame number
    dets = np.concatenate(parts) if parts else parts
    n_frames = int(dets["frame"].max(initial=-1)) + 1
    world, frame_note = world_poses(poses, pose_frame, odometry, min_z, max_elevation, cal, n_frames, warn)
    t0 = time.perf_counter()
    results = track_detections(dets, cal, cfg, poses=world)
    return BoxTracking(dets, det_files, results, n_frames, frame_note, time.perf_counter() - t0, cal)


def box_labels(labels: Path, calib: Path):
    """KITTI ``labels`` (a label_02 file, or the directory holding the one named like the calibration), checked against it."""
    from trackcmp.readers.kitti_tracking import read_labels
    from trackcmp.validate import check_box_frames

    lab_file = resolve(labels, calib, "labels")
    lab = read_labels(lab_file)
    check_box_frames(lab["frame"], calib, lab_file)
    return lab


def score_boxes(done: BoxTracking, labels, rules) -> Iterator[tuple[str, dict]]:
    """The tracks' MOT metrics, (object type, metrics) one type after another, against :func:`box_labels`
    by ``rules`` (:class:`baselines.mot.KittiRules`)."""
    from baselines.mot import kitti_mot

    for obj_type in sorted(set(done.results["type"].tolist()) or set(done.detections["type"].tolist())):
        m = kitti_mot(done.results, labels, done.calib, obj_type, rules)
        m["match"] = rules.match
        yield obj_type, m


# ------------------------------------------------------------------------------------------------
# The two jobs


def run_on_sequence(sequence: Path, *, config: Path | None = None, model: str | None = None, split: str = "all",
                    train_fraction: float = 0.5, tune: bool = False, trials: int = 20, seed: int = 0,
                    save_config: Path | None = None, max_distance: float = 2.0, out: Path | None = None,
                    objective: str = "headline", echo: Echo = say, warn: Echo = say) -> SequenceTracking:
    """The Kalman baseline over the ``split`` of a sequence (tuned first with ``tune``), scored where it has objects."""
    from baselines.run import mot_of_run
    from trackcmp.sequence import Sequence

    try:
        if not max_distance > 0:  # checked before the tracking it would score
            raise BadField("max_distance_m", f"must be positive; got {max_distance}")
        cfg = tracker_config(config, model)
    except (OSError, ValueError) as e:
        raise _user_error(e) from None
    try:
        seq = Sequence(sequence)
        if tune:
            cfg = tune_on_training_split(seq, cfg, trials=trials, seed=seed, train_fraction=train_fraction,
                                         save_config=save_config, objective=objective, echo=echo, progress=warn)
            split = "test"
        done = track_sequence(seq, cfg, split, train_fraction)
    except (OSError, ValueError) as e:
        raise _user_error(e) from None
    cfg = done.cfg
    echo(f"tracked frames {done.start}..{done.stop - 1} ({split} split) of {sequence} with the {cfg.motion_model} Kalman baseline")
    res = seq.geometry.resolution_m
    if not tune and config is None and abs(res - cfg.TUNED_RESOLUTION_M) > 1e-9:
        warn(f"note: this grid has {res:g} m cells; the defaults were tuned on {cfg.TUNED_RESOLUTION_M:g} m cells (distances in cells "
             f"scale with the cell, dynamics do not): `trackcmp track {sequence} --tune` searches them on this sequence's training split")
    echo(format_mot(mot_of_run(seq, done.run, max_distance)) if seq.has_objects else "no ground-truth objects in this sequence: no MOT metrics")
    if out:
        write_json(out, done.document(sequence))
        echo(f"wrote {out}")
    return done


def run_dogma_on_sequence(sequence: Path, *, config: Path | None = None, split: str = "all", train_fraction: float = 0.5,
                          tune: bool = False, trials: int = 20, seed: int = 0, save_config: Path | None = None,
                          objective: str = "headline", echo: Echo = say, warn: Echo = say) -> dict:
    """The dynamic occupancy grid (:mod:`baselines.dogma`) on the ``split`` of a sequence, scored by the shared
    evaluator on the dynamic cells; with ``tune`` its parameters are searched on the training split first
    by ``objective`` (:mod:`baselines.tune_dogma`) and the test split is reported.  Returns the score's parts."""
    from baselines.dogma import DogmaConfig
    from baselines.run import split_range
    from baselines.tune_dogma import config_for, score
    from baselines.tune import trial_line
    from baselines.tune_dogma import tune as run_tune
    from trackcmp.evaluation.results import TARGET_TITLES
    from trackcmp.sequence import Sequence

    try:
        split_range(0, split, train_fraction)  # the options, named, before any work
        cfg = DogmaConfig.from_json(config) if config else DogmaConfig()
        seq = Sequence(sequence)
        if tune:
            def progress(k, value, parts):
                warn(trial_line(k, value, parts))

            cfg, results = run_tune(seq, cfg, trials=trials, seed=seed, split="train", train_fraction=train_fraction,
                                    target=objective, progress=progress)
            echo(f"tuned on frames {split_range(seq.frames, 'train', train_fraction)} (training split): best trial "
                 f"{results[0]['trial']}, objective {results[0]['objective']:.4f} {objective_words(results[0])}")
            if save_config:
                cfg.to_json(save_config)
                echo(f"wrote {save_config}")
            split = "test"
        value, parts = score(seq, config_for(seq, cfg), split, train_fraction, target=objective)
    except (OSError, ValueError) as e:
        raise _user_error(e) from None
    start, stop = split_range(seq.frames, split, train_fraction)
    echo(f"dogma on frames {start}..{stop - 1} ({split} split) of {sequence}: F1 on {TARGET_TITLES[parts['target']]} "
         f"{parts['f1_+1']:.3f} at +1, {parts['f1_+10']:.3f} at +10, {value:.3f} mean over the blanked frames")
    return parts


def run_on_detections(detections: Path | None, calib: Path | None, out: Path | None, *, labels: Path | None = None,
                      config: Path | None = None, min_score: float | None = None, birth_min_score: float | None = None,
                      match: str = "dist", max_distance: float = 2.0, min_iou: float = 0.25, kitti_rules: bool = True,
                      poses: Path | None = None, pose_frame: str = "lidar", odometry: Path | None = None, min_z=None,
                      max_elevation=None, echo: Echo = say, warn: Echo = say) -> BoxTracking:
    """3D box tracking of KITTI detections into the result file ``out``, scored against ``labels`` where given."""
    from baselines.kitti3d import write_results
    from baselines.mot import KittiRules

    if detections is None or calib is None:
        raise UserError("KITTI 3D tracking needs both --detections and --calib")
    if out is None:
        raise UserError("KITTI 3D tracking needs --out RESULT.txt")
    try:
        rules = (KittiRules if kitti_rules else KittiRules.none)(match=match, max_distance_m=max_distance, min_iou=min_iou)
        cfg = box_config(config, min_score, birth_min_score)
        done = track_boxes(detections, calib, cfg, poses=poses, pose_frame=pose_frame, odometry=odometry, min_z=min_z,
                           max_elevation=max_elevation, warn=warn)
        write_results(out, done.results)
    except (OSError, ValueError) as e:
        raise _user_error(e) from None
    n_tracks, files = len(set(done.results["track_id"].tolist())), done.files
    where = files[0] if len(files) == 1 else f"{detections} ({', '.join(f.parent.name for f in files)})"
    echo(f"{where}: {len(done.detections)} detections -> {len(done.results)} boxes in {n_tracks} tracks, tracked in the {done.frame_note}; wrote {out}")
    echo(f"{done.n_frames} frames in {done.seconds:.2f} s: {1e3 * done.seconds / max(done.n_frames, 1):.2f} ms per frame")
    if labels is not None:
        try:
            lab = box_labels(labels, calib)
            echo(f"scoring: {rules.describe()}")
            for obj_type, m in score_boxes(done, lab, rules):
                echo(f"{obj_type}: " + format_mot(m, obj_type))
        except (OSError, ValueError) as e:
            raise _user_error(e) from None
    return done
