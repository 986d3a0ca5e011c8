"""``trackcmp track``: run the classical baseline.

Two modes:

* on a sequence: the Kalman occupancy tracker over a split of its frames; prints MOTA / MOTP /
  IDF1 where the sequence has ground-truth objects, and writes the tracks as JSON with ``--out``;
  ``--tune`` first searches parameters on the training split and reports on the test split;
* on KITTI-format detections (``--detections --calib``): AB3DMOT-style 3D box tracking, written in
  the KITTI tracking result format (each frame's camera frame); in the world frame with ``--poses``
  (a KITTI or TUM pose file) or ``--odometry RECORDING`` (KISS-ICP on the recording's clouds);
  scored against ``label_02`` with ``--labels`` by the KITTI devkit's rules.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import fail
from ..workflows import track as work


def _err(message: str) -> None:
    typer.echo(message, err=True)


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
        return _track_kitti(detections, calib, out, labels, min_score, config, max_distance, match, min_iou, no_kitti_rules,
                            poses, pose_frame, odometry, min_z, max_elevation, birth_min_score)
    if poses is not None or odometry is not None:
        fail("--poses and --odometry go with --detections (a sequence carries its own egomotion)")
    if sequence is None:
        fail("give a SEQUENCE to track, or --detections DIR --calib FILE for KITTI 3D box tracking")
    _track_sequence(sequence, config, out, split, train_fraction, model, max_distance, tune, trials, seed, save_config)


def _track_sequence(sequence, config, out, split, train_fraction, model, max_distance, tune, trials, seed, save_config):
    from baselines.run import mot_of_run
    from trackcmp.sequence import Sequence

    try:
        cfg = work.tracker_config(config, model)
    except (OSError, ValueError) as e:
        fail(str(e))
    try:
        seq = Sequence(sequence)
        if tune:
            cfg = work.tune_on_training_split(seq, cfg, trials=trials, seed=seed, train_fraction=train_fraction,
                                              save_config=save_config, echo=typer.echo, progress=_err)
            split = "test"
        done = work.track_sequence(seq, cfg, split, train_fraction)
    except (OSError, ValueError) as e:
        fail(str(e))
    cfg = done.cfg
    typer.echo(f"tracked frames {done.start}..{done.stop - 1} ({split} split) of {sequence} with the {cfg.motion_model} Kalman baseline")
    res = seq.geometry.resolution_m
    if not tune and config is None and abs(res - cfg.TUNED_RESOLUTION_M) > 1e-9:
        _err(f"note: this grid has {res:g} m cells; the defaults were tuned on {cfg.TUNED_RESOLUTION_M:g} m cells (distances in cells "
             f"scale with the cell, dynamics do not): `trackcmp track {sequence} --tune` searches them on this sequence's training split")
    typer.echo(work.format_mot(mot_of_run(seq, done.run, max_distance)) if seq.has_objects
               else "no ground-truth objects in this sequence: no MOT metrics")
    if out:
        work.write_json(out, done.document(sequence))
        typer.echo(f"wrote {out}")


def _track_kitti(detections, calib, out, labels, min_score, config, max_distance, match, min_iou, no_kitti_rules,
                 poses, pose_frame, odometry, min_z, max_elevation, birth_min_score=None):
    from baselines.kitti3d import write_results
    from baselines.mot import KittiRules

    if detections is None or calib is None:
        fail("KITTI 3D tracking needs both --detections and --calib")
    if out is None:
        fail("KITTI 3D tracking needs --out RESULT.txt")
    try:
        rules = (KittiRules.none if no_kitti_rules else KittiRules)(match=match, max_distance_m=max_distance, min_iou=min_iou)
        cfg = work.box_config(config, min_score, birth_min_score)
        done = work.track_boxes(detections, calib, cfg, poses=poses, pose_frame=pose_frame, odometry=odometry, min_z=min_z,
                                max_elevation=max_elevation, warn=_err)
        write_results(out, done.results)
    except (OSError, ValueError) as e:
        fail(str(e))
    n_tracks, files = len(set(done.results["track_id"].tolist())), done.files
    where = files[0] if len(files) == 1 else f"{detections} ({', '.join(f.parent.name for f in files)})"
    typer.echo(f"{where}: {len(done.detections)} detections -> {len(done.results)} boxes in {n_tracks} tracks, tracked in the {done.frame_note}; wrote {out}")
    typer.echo(f"{done.n_frames} frames in {done.seconds:.2f} s: {1e3 * done.seconds / max(done.n_frames, 1):.2f} ms per frame")
    if labels is not None:
        try:
            lab = work.box_labels(labels, calib)
            typer.echo(f"scoring: {rules.describe()}")
            for obj_type, m in work.score_boxes(done, lab, rules):
                typer.echo(f"{obj_type}: " + work.format_mot(m))
        except (OSError, ValueError) as e:
            fail(str(e))
