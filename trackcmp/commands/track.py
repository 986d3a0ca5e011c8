"""``trackcmp track``: the classical baselines on a sequence (kalman, or ``--tracker dogma``), or 3D box tracking of KITTI detections (:mod:`trackcmp.workflows.track`)."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Optional

import typer

from ..errors import UserError, fail
from ..workflows.track import run_dogma_on_sequence, run_on_detections, run_on_sequence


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
    objective: str = typer.Option("headline", "--objective", help="What --tune maximises (mean F1 over the blanked frames): headline (moving objects where the truth knows velocities, else dynamic cells, else visible), moving, dynamic, visible; kalman also observed or truth (pooled)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the --tune search."),
    save_config: Optional[Path] = typer.Option(None, "--save-config", help="Write the tuned config JSON here."),
    detections: Optional[Path] = typer.Option(None, "--detections", help="KITTI-format 3D detections: a file, a directory of NNNN.txt, or DIR/<Class>/NNNN.txt (all classes)."),
    calib: Optional[Path] = typer.Option(None, "--calib", help="KITTI tracking calibration file (with --detections)."),
    labels: Optional[Path] = typer.Option(None, "--labels", help="KITTI label_02 file or directory, to score the 3D tracks per class with the KITTI devkit's rules: Van boxes ignored for Car and Person_sitting for Pedestrian (a hypothesis on one is neither TP nor FP, missing one is no miss), as are boxes truncated > 0 or occluded > 2; unmatched hypotheses > 50 % inside a DontCare region or <= 25 px tall are ignored; matching by --match.",),
    match: str = typer.Option("dist", "--match", help="Scoring match: dist (BEV centre distance <= --max-distance) or iou (3D IoU >= --min-iou)."),
    min_iou: float = typer.Option(0.25, "--min-iou", help="3D IoU threshold of --match iou."),
    no_kitti_rules: bool = typer.Option(False, "--no-kitti-rules", help="Score without the devkit's ignore rules (plain matching)."),
    min_score: Optional[float] = typer.Option(None, "--min-score", help="Drop detections scoring below this."),
    birth_min_score: Optional[float] = typer.Option(None, "--birth-min-score", help="Detections scoring below this only continue tracks, never start one (two-stage association)."),
    poses: Optional[Path] = typer.Option(None, "--poses", help="Track in the world frame with these poses, one per frame: a KITTI (3x4 per line) or TUM file."),
    pose_frame: str = typer.Option("lidar", "--pose-frame", help="Whose poses --poses holds: lidar (as trackcmp odometry writes) or camera (rectified camera, as KITTI odometry)."),
    odometry: Optional[Path] = typer.Option(None, "--odometry", help="Track in the world frame with KISS-ICP poses of this recording's clouds (frame k = detection frame k)."),
    min_z: Optional[float] = typer.Option(None, "--min-z", help="--odometry: drop points below this height (sensor frame, m)."),
    max_elevation: Optional[float] = typer.Option(None, "--max-elevation", help="--odometry: drop points above this elevation (deg)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out / --save-config of the same kind."),
    tracker: str = typer.Option("kalman", "--tracker", help="Sequence tracker: kalman (tracks, MOT metrics) or dogma (the dynamic occupancy grid: occupancy F1 on the dynamic cells; --config/--save-config hold baselines.dogma.DogmaConfig)."),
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
        job = partial(run_on_detections, detections, calib, out, labels=labels, config=config, min_score=min_score,
                      birth_min_score=birth_min_score, match=match, max_distance=max_distance, min_iou=min_iou,
                      kitti_rules=not no_kitti_rules, poses=poses, pose_frame=pose_frame, odometry=odometry, min_z=min_z,
                      max_elevation=max_elevation)
    else:
        if poses is not None or odometry is not None:
            fail("--poses and --odometry go with --detections (a sequence carries its own egomotion)")
        if sequence is None:
            fail("give a SEQUENCE to track, or --detections DIR --calib FILE for KITTI 3D box tracking")
        if tracker not in ("kalman", "dogma"):
            fail(f"--tracker must be kalman or dogma; got {tracker!r}")
        if tracker == "dogma" and (out is not None or model is not None):
            fail("--out and --model go with the kalman tracker (dogma keeps no tracks)")
        common = dict(config=config, split=split, train_fraction=train_fraction, tune=tune, trials=trials, seed=seed, save_config=save_config, objective=objective)
        job = (partial(run_dogma_on_sequence, sequence, **common) if tracker == "dogma" else
               partial(run_on_sequence, sequence, model=model, max_distance=max_distance, out=out, **common))
    try:
        job(echo=typer.echo, warn=_err)
    except UserError as e:
        fail(e, "track")
