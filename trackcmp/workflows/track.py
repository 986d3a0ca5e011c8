"""``trackcmp track``'s two jobs, as functions: the classical Kalman baseline over a split of a
sequence's frames (optionally tuned on its training split first), and AB3DMOT-style 3D box tracking
of KITTI-format detections (in the lidar frame, or the world frame from a pose file or KISS-ICP),
scored by the KITTI devkit's rules."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from .sources import Echo, say


def format_mot(m: dict) -> str:
    """MOT metrics (MOTA, MOTP, IDF1, ...) on one line."""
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


def tune_on_training_split(seq, cfg, *, trials: int, seed: int, train_fraction: float, save_config: Path | None,
                           echo: Echo = say, progress: Echo = say):
    """Random-search the baseline's parameters on the training split (each trial said to ``progress``);
    the best config, also written to ``save_config`` where given."""
    from baselines.run import split_range
    from baselines.tune import tune as run_tune

    def trial(k, value, parts):
        progress(f"trial {k:3d}: objective {value:.4f}  {parts}")

    cfg, results = run_tune(seq, cfg, trials=trials, seed=seed, train_fraction=train_fraction, progress=trial)
    echo(f"tuned on frames {split_range(seq.frames, 'train', train_fraction)} (training split): best trial {results[0]['trial']}, objective {results[0]['objective']:.4f}")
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
