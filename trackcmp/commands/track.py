"""``trackcmp track``: run the classical baseline.

Two modes (and ``--tracker dogma``: the dynamic occupancy grid on a sequence's split, scored by the
shared evaluator on the dynamic cells; ``--tune`` searches its parameters on the training split first):

* on a sequence: the Kalman occupancy tracker over a split of its frames; prints MOTA / MOTP /
  IDF1 where the sequence has ground-truth objects, and writes the tracks as JSON with ``--out``;
  ``--tune`` first searches parameters on the training split and reports on the test split;
* on KITTI-format detections (``--detections --calib``): AB3DMOT-style 3D box tracking, written in
  the KITTI tracking result format (each frame's camera frame); in the world frame with ``--poses``
  (a KITTI or TUM pose file) or ``--odometry RECORDING`` (KISS-ICP on the recording's clouds);
  scored against ``label_02`` with ``--labels`` by the KITTI devkit's rules.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..atomic import write_text


def _resolve(path: Path, calib: Path, what: str) -> Path:
    """A file, or inside a directory the file named like the calibration (e.g. 0001.txt)."""
    if path.is_dir():
        candidate = path / calib.name
        if not candidate.is_file():
            raise FileNotFoundError(f"{what} directory {path} has no {calib.name} (named after the calibration file)")
        return candidate
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: no such file or directory")
    return path


def _detection_files(path: Path, calib: Path) -> list[Path]:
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
    return [_resolve(path, calib, "detections")]


def _fmt(m: dict) -> str:
    motp = f"MOTP {m['motp']:.3f} m" if "motp_m" not in m or m.get("match", "dist") == "dist" else f"MOTP {m['motp']:.3f} (1 - IoU), {m['motp_m']:.3f} m"
    return (
        f"MOTA {m['mota']:.3f}  {motp}  IDF1 {m['idf1']:.3f}  "
        f"ID switches {m['num_switches']}  FP {m['num_false_positives']}  misses {m['num_misses']}  "
        f"objects {m['num_objects']} ({m['num_unique_objects']} unique)  frames {m['num_frames']}"
    )


def _write_json_atomic(path: Path, data) -> None:
    write_text(path, json.dumps(data, indent=1))


def register(app: typer.Typer) -> None:
    from ..cli import fail

    @app.command()
    def track(
        sequence: Optional[Path] = typer.Argument(None, help="A sequence (NAME.tcseq) to track; omit with --detections."),
        config: Optional[Path] = typer.Option(None, "--config", help="Tracker config JSON (fields of baselines.config.TrackerConfig)."),
        out: Optional[Path] = typer.Option(None, "--out", help="Tracks JSON (sequence) or KITTI result .txt (detections)."),
        split: str = typer.Option("all", "--split", help="Frames to track: all, train or test."),
        train_fraction: float = typer.Option(0.5, "--train-fraction", help="Share of frames in the training split."),
        model: Optional[str] = typer.Option(None, "--model", help="Motion model: cv, imm, imm-ca or imm-ctrv (overrides the config)."),
        max_distance: float = typer.Option(2.0, "--max-distance", help="MOT match distance between object centres, metres."),
        tune: bool = typer.Option(False, "--tune", help="Tune on the training split, then report on the test split."),
        trials: int = typer.Option(20, "--trials", help="Random-search trials for --tune."),
        seed: int = typer.Option(0, "--seed", help="Seed of the --tune search."),
        save_config: Optional[Path] = typer.Option(None, "--save-config", help="Write the tuned config JSON here."),
        detections: Optional[Path] = typer.Option(
            None, "--detections", help="KITTI-format 3D detections: a file, a directory of NNNN.txt, or DIR/<Class>/NNNN.txt (all classes)."
        ),
        calib: Optional[Path] = typer.Option(None, "--calib", help="KITTI tracking calibration file (with --detections)."),
        labels: Optional[Path] = typer.Option(
            None,
            "--labels",
            help="KITTI label_02 file or directory, to score the 3D tracks per class with the KITTI devkit's rules: Van boxes "
            "ignored for Car and Person_sitting for Pedestrian (a hypothesis on one is neither TP nor FP, missing one is no miss), "
            "as are boxes truncated > 0 or occluded > 2; unmatched hypotheses > 50 % inside a DontCare region or <= 25 px tall "
            "are ignored; matching by --match.",
        ),
        match: str = typer.Option("dist", "--match", help="Scoring match: dist (BEV centre distance <= --max-distance) or iou (3D IoU >= --min-iou)."),
        min_iou: float = typer.Option(0.25, "--min-iou", help="3D IoU threshold of --match iou."),
        no_kitti_rules: bool = typer.Option(False, "--no-kitti-rules", help="Score without the devkit's ignore rules (plain matching)."),
        min_score: Optional[float] = typer.Option(None, "--min-score", help="Drop detections scoring below this."),
        birth_min_score: Optional[float] = typer.Option(
            None, "--birth-min-score", help="Detections scoring below this only continue tracks, never start one (two-stage association)."
        ),
        poses: Optional[Path] = typer.Option(
            None, "--poses", help="Track in the world frame with these poses, one per frame: a KITTI (3x4 per line) or TUM file."
        ),
        pose_frame: str = typer.Option("lidar", "--pose-frame", help="Whose poses --poses holds: lidar (as trackcmp odometry writes) or camera (rectified camera, as KITTI odometry)."),
        odometry: Optional[Path] = typer.Option(
            None, "--odometry", help="Track in the world frame with KISS-ICP poses of this recording's clouds (frame k = detection frame k)."
        ),
        min_z: Optional[float] = typer.Option(None, "--min-z", help="--odometry: drop points below this height (sensor frame, m)."),
        max_elevation: Optional[float] = typer.Option(None, "--max-elevation", help="--odometry: drop points above this elevation (deg)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out / --save-config of the same kind."),
        tracker: str = typer.Option(
            "kalman", "--tracker", help="Sequence tracker: kalman (tracks, MOT metrics) or dogma (the dynamic occupancy grid: "
            "occupancy F1 on the dynamic cells; --config/--save-config hold baselines.dogma.DogmaConfig)."
        ),
    ) -> None:
        """Run the classical Kalman baseline on a sequence, or 3D box tracking on KITTI detections."""
        from ..outputs import KITTI_RESULT, TRACKER_CONFIG, TRACKS, check_output

        inputs = [sequence, config, detections, calib, labels, poses, odometry]
        if out is not None:  # checked before any tracking or tuning is done
            check_output(out, KITTI_RESULT if (detections is not None or calib is not None) else TRACKS, inputs=inputs, overwrite=overwrite)
        if save_config is not None:
            check_output(save_config, TRACKER_CONFIG, inputs=inputs + [out], overwrite=overwrite, option="--save-config")
        if detections is not None or calib is not None:
            if sequence is not None:
                fail("give either a SEQUENCE or --detections/--calib, not both")
            _track_kitti(detections, calib, out, labels, min_score, config, max_distance, match, min_iou, no_kitti_rules,
                         poses, pose_frame, odometry, min_z, max_elevation, birth_min_score)
            return
        if poses is not None or odometry is not None:
            fail("--poses and --odometry go with --detections (a sequence carries its own egomotion)")
        if sequence is None:
            fail("give a SEQUENCE to track, or --detections DIR --calib FILE for KITTI 3D box tracking")
        if tracker == "dogma":
            if out is not None or model is not None:
                fail("--out and --model go with the kalman tracker (dogma keeps no tracks)")
            _track_dogma(sequence, config, split, train_fraction, tune, trials, seed, save_config)
            return
        if tracker != "kalman":
            fail(f"--tracker must be kalman or dogma; got {tracker!r}")
        _track_sequence(sequence, config, out, split, train_fraction, model, max_distance, tune, trials, seed, save_config)

    def _track_dogma(sequence: Path, config: Optional[Path], split: str, train_fraction: float, tune: bool, trials: int,
                     seed: int, save_config: Optional[Path]) -> None:
        """The dogma tracker on a split, scored by the shared evaluator; ``--tune`` searches on the training split first."""
        from baselines.dogma import DogmaConfig
        from baselines.run import split_range
        from baselines.tune_dogma import config_for, score
        from baselines.tune_dogma import tune as run_tune
        from trackcmp.sequence import Sequence

        try:
            cfg = DogmaConfig.from_json(config) if config else DogmaConfig()
            seq = Sequence(sequence)
            if tune:
                def progress(k, value, parts):
                    typer.echo(f"trial {k:3d}: objective {value:.4f}  {parts}", err=True)

                cfg, results = run_tune(seq, cfg, trials=trials, seed=seed, split="train", train_fraction=train_fraction, progress=progress)
                typer.echo(f"tuned on frames {split_range(seq.frames, 'train', train_fraction)} (training split): best trial "
                           f"{results[0]['trial']}, objective {results[0]['objective']:.4f} (mean dynamic-cell F1 over the blanked frames)")
                if save_config:
                    cfg.to_json(save_config)
                    typer.echo(f"wrote {save_config}")
                split = "test"
            cfg = config_for(seq, cfg)
            value, parts = score(seq, cfg, split, train_fraction)
        except (OSError, ValueError) as e:
            fail(str(e))
        start, stop = split_range(seq.frames, split, train_fraction)
        typer.echo(f"dogma on frames {start}..{stop - 1} ({split} split) of {sequence}: dynamic-cell F1 {parts['f1_+1']:.3f} at +1, "
                   f"{parts['f1_+10']:.3f} at +10, {value:.3f} mean over the blanked frames")

    def _load_config(config: Optional[Path], model: Optional[str]):
        from baselines.config import TrackerConfig

        try:
            cfg = TrackerConfig.from_json(config) if config else TrackerConfig()
            if model is not None:
                cfg = TrackerConfig(**{**cfg.model_dump(), "motion_model": model})
        except (OSError, ValueError) as e:
            fail(str(e))
        return cfg

    def _track_sequence(sequence, config, out, split, train_fraction, model, max_distance, tune, trials, seed, save_config):
        from baselines.run import config_for, mot_of_run, run_tracker, split_range
        from baselines.tracker import KalmanOccupancyTracker
        from trackcmp.sequence import Sequence

        cfg = _load_config(config, model)
        try:
            seq = Sequence(sequence)
            if tune:
                from baselines.tune import tune as run_tune

                def progress(k, value, parts):
                    typer.echo(f"trial {k:3d}: objective {value:.4f}  {parts}", err=True)

                cfg, results = run_tune(seq, cfg, trials=trials, seed=seed, train_fraction=train_fraction, progress=progress)
                typer.echo(f"tuned on frames {split_range(seq.frames, 'train', train_fraction)} (training split): best trial {results[0]['trial']}, objective {results[0]['objective']:.4f}")
                if save_config:
                    cfg.to_json(save_config)
                    typer.echo(f"wrote {save_config}")
                split = "test"
            cfg = config_for(seq, cfg)
            start, stop = split_range(seq.frames, split, train_fraction)
            run = run_tracker(seq, KalmanOccupancyTracker(cfg), start, stop)
        except (OSError, ValueError) as e:
            fail(str(e))
        typer.echo(f"tracked frames {start}..{stop - 1} ({split} split) of {sequence} with the {cfg.motion_model} Kalman baseline")
        res = seq.geometry.resolution_m
        if not tune and config is None and abs(res - cfg.TUNED_RESOLUTION_M) > 1e-9:
            typer.echo(
                f"note: this grid has {res:g} m cells; the defaults were tuned on {cfg.TUNED_RESOLUTION_M:g} m cells (distances in cells "
                f"scale with the cell, dynamics do not): `trackcmp track {sequence} --tune` searches them on this sequence's training split",
                err=True,
            )
        if seq.has_objects:
            typer.echo(_fmt(mot_of_run(seq, run, max_distance)))
        else:
            typer.echo("no ground-truth objects in this sequence: no MOT metrics")
        if out:
            frames = [
                {"frame": start + t, "tracks": [{k: (v.item() if hasattr(v, "item") else v) for k, v in zip(tr.dtype.names, row)} for row in tr]}
                for t, tr in enumerate(run.tracks)
            ]
            _write_json_atomic(out, {"sequence": str(sequence), "frame_of_reference": "sequence world frame (metres, m/s)", "config": cfg.model_dump(), "frames": frames})
            typer.echo(f"wrote {out}")

    def _world_poses(poses, pose_frame, odometry, min_z, max_elevation, cal, n_frames):
        """T_world_lidar (N, 4, 4) from --poses or --odometry, or None."""
        import numpy as np

        from baselines.kitti3d import lidar_poses

        if poses is not None and odometry is not None:
            fail("give --poses or --odometry, not both")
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
                typer.echo(f"warning: KISS-ICP marked {int((~result.valid[:n_frames]).sum())} frames invalid", err=True)
            return np.asarray(result.poses), f"KISS-ICP poses of {odometry} ({result.register_s / max(len(result), 1) * 1e3:.0f} ms a frame)"
        return None, "lidar frame (no poses)"

    def _track_kitti(detections, calib, out, labels, min_score, config, max_distance, match, min_iou, no_kitti_rules,
                     poses, pose_frame, odometry, min_z, max_elevation, birth_min_score=None):
        import time

        import numpy as np

        from baselines.kitti3d import Box3DConfig, track_detections, write_results
        from baselines.mot import KittiRules, kitti_mot
        from trackcmp.readers.kitti_tracking import read_calib, read_detections, read_labels
        from trackcmp.validate import check_box_frames

        if detections is None or calib is None:
            fail("KITTI 3D tracking needs both --detections and --calib")
        if out is None:
            fail("KITTI 3D tracking needs --out RESULT.txt")
        try:
            rules = (KittiRules.none if no_kitti_rules else KittiRules)(match=match, max_distance_m=max_distance, min_iou=min_iou)
            cfg = Box3DConfig(**json.loads(Path(config).read_text())) if config else Box3DConfig()
            if min_score is not None:
                cfg = Box3DConfig(**{**cfg.model_dump(), "min_score": min_score})
            if birth_min_score is not None:
                cfg = Box3DConfig(**{**cfg.model_dump(), "birth_min_score": birth_min_score})
            cal = read_calib(calib)
            det_files = _detection_files(detections, calib)
            parts = [read_detections(f) for f in det_files]
            for f, part in zip(det_files, parts):
                check_box_frames(part["frame"], calib, f)  # before tracking loops over every frame number
            dets = np.concatenate(parts) if parts else parts
            n_frames = int(dets["frame"].max(initial=-1)) + 1
            world, frame_note = _world_poses(poses, pose_frame, odometry, min_z, max_elevation, cal, n_frames)
            t0 = time.perf_counter()
            results = track_detections(dets, cal, cfg, poses=world)
            seconds = time.perf_counter() - t0
            write_results(out, results)
        except (OSError, ValueError) as e:
            fail(str(e))
        n_tracks = len(set(results["track_id"].tolist()))
        where = det_files[0] if len(det_files) == 1 else f"{detections} ({', '.join(f.parent.name for f in det_files)})"
        typer.echo(f"{where}: {len(dets)} detections -> {len(results)} boxes in {n_tracks} tracks, tracked in the {frame_note}; wrote {out}")
        typer.echo(f"{n_frames} frames in {seconds:.2f} s: {1e3 * seconds / max(n_frames, 1):.2f} ms per frame")
        if labels is not None:
            try:
                lab_file = _resolve(labels, calib, "labels")
                lab = read_labels(lab_file)
                check_box_frames(lab["frame"], calib, lab_file)
                typer.echo(f"scoring: {rules.describe()}")
                for obj_type in sorted(set(results["type"].tolist()) or set(dets["type"].tolist())):
                    m = kitti_mot(results, lab, cal, obj_type, rules)
                    m["match"] = rules.match
                    typer.echo(f"{obj_type}: " + _fmt(m))
            except (OSError, ValueError) as e:
                fail(str(e))
