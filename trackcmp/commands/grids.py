"""``trackcmp grids SOURCE --out SEQ``: any recording into the sequence format, with its egomotion."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from ..errors import fail
from ..workflows.grids import finish_grids, grid_recording
from .options import DESKEW, EGOMOTION, MAX_ELEVATION, MIN_Z, ODOM_TOPIC, PROGRESS, VOXEL_SIZE, on_failure as on_failure_option


def grids(
    source: Path = typer.Argument(..., help="KITTI .bin folder, PCD folder, ROS1/ROS2 bag, CARMEN log or sequence with raw data."),
    out: Path = typer.Option(..., "--out", help="Sequence to write (NAME.tcseq)."),
    egomotion: str = EGOMOTION,
    extent: float = typer.Option(None, "--extent", help="Grid side, metres (default 20.2 = 101 cells for a static sensor, --egomotion none; else 18.2 = 91 cells)."),
    resolution: float = typer.Option(0.2, "--resolution", help="Cell size, metres."),
    sensor_height: float = typer.Option(1.73, "--sensor-height", help="Lidar height above the ground, metres (3D clouds)."),
    band: List[float] = typer.Option([0.6, 1.5], "--band", help="Obstacle heights above the ground: LOW HIGH metres (3D clouds)."),
    topic: Optional[str] = typer.Option(None, "--topic", help="Bag topic (default: the only LaserScan/PointCloud2 topic)."),
    odom_topic: Optional[str] = ODOM_TOPIC,
    max_frames: Optional[int] = typer.Option(None, "--max-frames", help="Read at most this many frames."),
    max_range: Optional[float] = typer.Option(None, "--max-range", help="Scans: no return beyond this; clouds: bins beyond are empty (default 50 m)."),
    noise_xy: float = typer.Option(0.0, "--noise-xy", help="Std of Gaussian noise on each frame's egomotion dx, dy, metres."),
    noise_yaw: float = typer.Option(0.0, "--noise-yaw", help="Std of Gaussian noise on each frame's egomotion dyaw, radians."),
    seed: int = typer.Option(0, "--seed", help="Seed of the egomotion noise."),
    deskew: bool = DESKEW,
    min_z: Optional[float] = MIN_Z,
    max_elevation: Optional[float] = MAX_ELEVATION,
    voxel_size: Optional[float] = VOXEL_SIZE,
    on_failure: str = on_failure_option("stop"),
    raw: bool = typer.Option(False, "--raw", help="Store the raw scans or clouds in the sequence."),
    labels: Optional[Path] = typer.Option(None, "--labels", help="KITTI tracking label file (label_02/NNNN.txt) of this recording: attach its boxes as objects with visible-surface truth; DontCare is ignored in scores."),
    calib: Optional[Path] = typer.Option(None, "--calib", help="KITTI tracking calibration file (calib/NNNN.txt), with --labels."),
    people_topic: Optional[str] = typer.Option(None, "--people-topic", help="Bag topic of annotated people (leg_tracker/msg/Person): attach them as moving truth (default: the bag's only such topic, if any)."),
    people_radius: float = typer.Option(0.25, "--people-radius", help="Annotated people's footprint: a square of side twice this, metres."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing sequence."),
    keep_partial: bool = typer.Option(False, "--keep-partial", help="On a truncated or corrupt recording, keep the frames before the damage."),
    progress: bool = PROGRESS,
    static_if_still: bool = typer.Option(False, "--static-if-still", hidden=True,
                                         help="With --egomotion auto: register first and, where the sensor stood still, grid it as --egomotion none does, recording why (compare and train convert recordings so, and say it themselves)."),
) -> None:
    """Ray-trace every frame of a recording into a visibility/occupancy grid sequence, with egomotion."""
    from ..gridding import GridConfig
    from ..odometry import OdometryConfig
    from ..outputs import SEQUENCE, check_output

    if len(band) != 2:
        fail(f"--band takes two heights (LOW HIGH); got {band}")
    if max_range is not None and not (0 < max_range < float("inf")):  # 0 read as "not given" and gave the default
        fail(f"--max-range must be a positive number of metres; got {max_range}")
    if (labels is None) != (calib is None):
        fail("--labels and --calib go together: the calibration places the labelled boxes in the lidar frame")
    for f in (labels, calib):
        if f is not None and not f.is_file():
            fail(f"{f}: no such file")
    check_output(out, SEQUENCE, inputs=[source, labels, calib, egomotion if Path(egomotion).exists() else None], overwrite=overwrite)
    try:
        config = GridConfig(extent_m=extent, resolution_m=resolution, sensor_height_m=sensor_height, band_m=(band[0], band[1]),
                            cloud_max_range_m=max_range or 50.0, egomotion=egomotion, noise_xy_m=noise_xy,
                            noise_yaw_rad=noise_yaw, noise_seed=seed, store_raw=raw)
        odo = OdometryConfig(deskew=deskew, min_z_m=min_z, max_elevation_deg=max_elevation, voxel_size_m=voxel_size, on_failure=on_failure)
        report = grid_recording(source, out, config, odo, topic=topic, odom_topic=odom_topic, max_frames=max_frames, max_range=max_range,
                                static_if_still=static_if_still, overwrite=overwrite, keep_partial=keep_partial, progress=progress)
        finish_grids(report, source, auto_grid=not static_if_still and egomotion == "auto" and extent is None, labels=labels, calib=calib,
                     people_topic=people_topic, people_radius_m=people_radius, echo=typer.echo)
    except (OSError, ValueError) as e:  # UserError is a ValueError
        fail(e, "grids")
