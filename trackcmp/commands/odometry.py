"""``trackcmp odometry SOURCE --out DIR``: a recording's egomotion (scan registration, wheels, ...), poses
written, evaluated against a reference and against relations where possible."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import fail
from .options import DESKEW, EGOMOTION, MAX_ELEVATION, MIN_Z, ODOM_TOPIC, PROGRESS, VOXEL_SIZE, on_failure as on_failure_option


def odometry(
    source: Path = typer.Argument(..., help="KITTI .bin folder, PCD folder, ROS1/ROS2 bag, CARMEN log or sequence with raw data."),
    out: Path = typer.Option(..., "--out", help="Output folder: poses, egomotion, metrics.json, trajectory.png."),
    egomotion: str = EGOMOTION,
    relations: Optional[Path] = typer.Option(None, "--relations", help="Score on a relations file (Kuemmerle et al. 2009: t1 t2 x y z roll pitch yaw per line)."),
    relation_tolerance: float = typer.Option(0.05, "--relation-tolerance", help="A relation's stamps match frames within this, seconds."),
    format: str = typer.Option("both", "--format", help="Pose file format: kitti, tum or both."),
    topic: Optional[str] = typer.Option(None, "--topic", help="Bag topic (default: the only LaserScan/PointCloud2 topic)."),
    odom_topic: Optional[str] = ODOM_TOPIC,
    carmen_log: str = typer.Option("auto", "--carmen-log", help="CARMEN logs: raw (laser pose and ODOM lines are the wheels), corrected (the laser pose is the SLAM reference) or auto: corrected by name, else raw where there are ODOM lines, else by whether the laser lines' pose and odometry fields agree."),
    deskew: bool = DESKEW,
    max_range: Optional[float] = typer.Option(None, "--max-range", help="Ignore returns beyond this, metres."),
    min_range: float = typer.Option(0.0, "--min-range", help="Ignore returns nearer than this, metres."),
    voxel_size: Optional[float] = VOXEL_SIZE,
    min_z: Optional[float] = MIN_Z,
    max_elevation: Optional[float] = MAX_ELEVATION,
    max_speed: float = typer.Option(40.0, "--max-speed", help="Faster apparent motion (m/s) is a registration failure."),
    max_yaw_rate: float = typer.Option(3.0, "--max-yaw-rate", help="Faster apparent rotation (rad/s) is a registration failure."),
    on_failure: str = on_failure_option("stop"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", help="Read at most this many frames."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the files of an earlier `trackcmp odometry` in --out."),
    keep_partial: bool = typer.Option(False, "--keep-partial", help="On a truncated or corrupt recording, keep the frames before the damage."),
    progress: bool = PROGRESS,
) -> None:
    """Estimate the sensor's egomotion; write SE(3) poses (KITTI/TUM) and SE(2) egomotion; score it where possible."""
    from ..odometry import OdometryConfig
    from ..outputs import ODOMETRY, check_files_output
    from ..workflows.odometry import estimate_and_write, run_lines

    if format not in ("kitti", "tum", "both"):
        fail(f"--format must be kitti, tum or both; got {format!r}")
    check_files_output(out, ODOMETRY, inputs=[source, relations, egomotion if Path(egomotion).exists() else None], overwrite=overwrite)
    try:
        config = OdometryConfig(max_range_m=max_range, min_range_m=min_range, voxel_size_m=voxel_size, deskew=deskew, min_z_m=min_z, max_elevation_deg=max_elevation,
                                max_speed_mps=max_speed, max_yaw_rate_rad_s=max_yaw_rate, on_failure=on_failure)
        result, metrics = estimate_and_write(source, out, config, egomotion=egomotion, relations=relations, relation_tolerance_s=relation_tolerance,
                                             format=format, topic=topic, odom_topic=odom_topic, carmen_log=carmen_log, max_frames=max_frames,
                                             keep_partial=keep_partial, progress=progress)
    except (OSError, ValueError) as e:  # UserError is a ValueError
        fail(e, "odometry")
    for line in run_lines(metrics, result, out):
        typer.echo(line)
    if result.error:
        fail(f"stopped after {len(result)} frames (kept): {result.error}")
    if metrics["quality"]["unreliable"] and on_failure == "stop":
        fail(f"the trajectory is unreliable (written to {out}; --on-failure mark keeps it without failing)")
