"""``trackcmp track``: run the classical baseline.

Two modes:

* on a sequence: the Kalman occupancy tracker over a split of its frames; prints MOTA / MOTP /
  IDF1 where the sequence has ground-truth objects, and writes the tracks as JSON with ``--out``;
  ``--tune`` first searches parameters on the training split and reports on the test split;
* on KITTI-format detections (``--detections --calib``): AB3DMOT-style 3D box tracking, written in
  the KITTI tracking result format; scored against ``label_02`` with ``--labels``.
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


def _fmt(m: dict) -> str:
    return (
        f"MOTA {m['mota']:.3f}  MOTP {m['motp']:.3f} m  IDF1 {m['idf1']:.3f}  "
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
        model: Optional[str] = typer.Option(None, "--model", help="Motion model: cv or imm (overrides the config)."),
        max_distance: float = typer.Option(2.0, "--max-distance", help="MOT match distance between object centres, metres."),
        tune: bool = typer.Option(False, "--tune", help="Tune on the training split, then report on the test split."),
        trials: int = typer.Option(20, "--trials", help="Random-search trials for --tune."),
        seed: int = typer.Option(0, "--seed", help="Seed of the --tune search."),
        save_config: Optional[Path] = typer.Option(None, "--save-config", help="Write the tuned config JSON here."),
        detections: Optional[Path] = typer.Option(None, "--detections", help="KITTI-format 3D detections: a file or a directory of NNNN.txt."),
        calib: Optional[Path] = typer.Option(None, "--calib", help="KITTI tracking calibration file (with --detections)."),
        labels: Optional[Path] = typer.Option(None, "--labels", help="KITTI label_02 file or directory, to score the 3D tracks."),
        min_score: Optional[float] = typer.Option(None, "--min-score", help="Drop detections scoring below this."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out / --save-config of the same kind."),
    ) -> None:
        """Run the classical Kalman baseline on a sequence, or 3D box tracking on KITTI detections."""
        from ..outputs import KITTI_RESULT, TRACKER_CONFIG, TRACKS, check_output

        inputs = [sequence, config, detections, calib, labels]
        if out is not None:  # checked before any tracking or tuning is done
            check_output(out, KITTI_RESULT if (detections is not None or calib is not None) else TRACKS, inputs=inputs, overwrite=overwrite)
        if save_config is not None:
            check_output(save_config, TRACKER_CONFIG, inputs=inputs + [out], overwrite=overwrite, option="--save-config")
        if detections is not None or calib is not None:
            if sequence is not None:
                fail("give either a SEQUENCE or --detections/--calib, not both")
            _track_kitti(detections, calib, out, labels, min_score, config, max_distance)
            return
        if sequence is None:
            fail("give a SEQUENCE to track, or --detections DIR --calib FILE for KITTI 3D box tracking")
        _track_sequence(sequence, config, out, split, train_fraction, model, max_distance, tune, trials, seed, save_config)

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

    def _track_kitti(detections, calib, out, labels, min_score, config, max_distance):
        from baselines.kitti3d import Box3DConfig, track_detections, write_results
        from baselines.mot import kitti_mot
        from trackcmp.readers.kitti_tracking import read_calib, read_detections, read_labels
        from trackcmp.validate import check_box_frames

        if detections is None or calib is None:
            fail("KITTI 3D tracking needs both --detections and --calib")
        if out is None:
            fail("KITTI 3D tracking needs --out RESULT.txt")
        try:
            cfg = Box3DConfig(**json.loads(Path(config).read_text())) if config else Box3DConfig()
            if min_score is not None:
                cfg = Box3DConfig(**{**cfg.model_dump(), "min_score": min_score})
            cal = read_calib(calib)
            det_file = _resolve(detections, calib, "detections")
            dets = read_detections(det_file)
            check_box_frames(dets["frame"], calib, det_file)  # before tracking loops over every frame number
            results = track_detections(dets, cal, cfg)
            write_results(out, results)
        except (OSError, ValueError) as e:
            fail(str(e))
        n_tracks = len(set(results["track_id"].tolist()))
        typer.echo(f"{det_file}: {len(dets)} detections -> {len(results)} boxes in {n_tracks} tracks; wrote {out}")
        if labels is not None:
            try:
                lab_file = _resolve(labels, calib, "labels")
                lab = read_labels(lab_file)
                check_box_frames(lab["frame"], calib, lab_file)
                for obj_type in sorted(set(results["type"].tolist()) or set(dets["type"].tolist())):
                    typer.echo(f"{obj_type}: " + _fmt(kitti_mot(results, lab, cal, obj_type, max_distance)))
            except (OSError, ValueError) as e:
                fail(str(e))
