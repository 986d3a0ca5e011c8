"""``trackcmp odometry SOURCE --out DIR``: KISS-ICP egomotion of a recording, poses written, evaluated where possible."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def odometry(
        source: Path = typer.Argument(..., help="KITTI .bin folder, PCD folder, ROS1/ROS2 bag, CARMEN log or sequence with raw data."),
        out: Path = typer.Option(..., "--out", help="Output folder: poses, egomotion, metrics.json, trajectory.png."),
        format: str = typer.Option("both", "--format", help="Pose file format: kitti, tum or both."),
        topic: Optional[str] = typer.Option(None, "--topic", help="Bag topic (default: the only LaserScan/PointCloud2 topic)."),
        deskew: bool = typer.Option(False, "--deskew", help="Motion-compensate 3D clouds (per-point times, else azimuth)."),
        max_range: Optional[float] = typer.Option(None, "--max-range", help="Ignore returns beyond this, metres."),
        min_range: float = typer.Option(0.0, "--min-range", help="Ignore returns nearer than this, metres."),
        voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help="KISS-ICP voxel, metres (default: max range / 100 for clouds, 0.1 for scans)."),
        min_z: Optional[float] = typer.Option(None, "--min-z", help="Drop cloud points below this height in the sensor frame, metres (ground removal, e.g. -1.5)."),
        max_elevation: Optional[float] = typer.Option(None, "--max-elevation", help="Drop cloud points seen above this elevation, degrees (e.g. 1: the up-looking rings of a sparse lidar, which bias KISS-ICP's pitch on facades)."),
        max_speed: float = typer.Option(40.0, "--max-speed", help="Faster apparent motion (m/s) is a registration failure."),
        max_yaw_rate: float = typer.Option(3.0, "--max-yaw-rate", help="Faster apparent rotation (rad/s) is a registration failure."),
        on_failure: str = typer.Option("stop", "--on-failure", help="stop: keep frames so far and report; mark: flag the frame invalid and go on."),
        max_frames: Optional[int] = typer.Option(None, "--max-frames", help="Read at most this many frames."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace the files of an earlier `trackcmp odometry` in --out."),
        keep_partial: bool = typer.Option(False, "--keep-partial", help="On a truncated or corrupt recording, keep the frames before the damage."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ) -> None:
        """Estimate the sensor's egomotion with KISS-ICP; write SE(3) poses (KITTI/TUM) and SE(2) egomotion."""
        import json

        from ..cli import fail
        from ..odometry import OdometryConfig, run_odometry
        from ..readers import open_source

        from ..outputs import ODOMETRY, check_files_output, remove_stale, staged_files

        if format not in ("kitti", "tum", "both"):
            fail(f"--format must be kitti, tum or both; got {format!r}")
        check_files_output(out, ODOMETRY, inputs=[source], overwrite=overwrite)
        try:
            reader = open_source(source, topic=topic, max_frames=max_frames, max_range_m=max_range)
            config = OdometryConfig(max_range_m=max_range, min_range_m=min_range, voxel_size_m=voxel_size, deskew=deskew, min_z_m=min_z, max_elevation_deg=max_elevation,
                                    max_speed_mps=max_speed, max_yaw_rate_rad_s=max_yaw_rate, on_failure=on_failure)
        except (OSError, ValueError) as e:
            fail(str(e))
        result = run_odometry(reader, config, progress=progress)
        if len(result) == 0:
            fail(result.error or f"{source}: no frames")
        if result.source_damaged and not keep_partial:
            fail(f"{result.error}; nothing written (--keep-partial keeps the {len(result)} frames before the damage)")
        # The files an earlier run wrote: its own record (older runs kept none: then all of odometry's names).
        previous = json.loads((out / "metrics.json").read_text()).get("files", ODOMETRY.files) if ODOMETRY.recognise(out) else []
        with staged_files(out) as stage:  # built aside, moved into --out only when complete
            written = _write_outputs(stage, source, format, reader, config, result)
        remove_stale(out, previous, written, ODOMETRY)  # e.g. poses_tum.txt of an earlier --format both
        metrics = json.loads((out / "metrics.json").read_text())
        typer.echo(f"{len(result)} frames at {result.rate_hz:.1f} Hz (registration alone {result.register_rate_hz:.1f} Hz) -> {out}")
        if result.failures:
            typer.echo(f"{len(result.failures)} frames failed to register and are marked invalid (first: frame {result.failures[0][0]}: {result.failures[0][1]})")
        if "evaluation" in metrics:
            ev = metrics["evaluation"]
            typer.echo(f"vs reference: relative translation {ev['relative_translation_pct']:.2f} %, rotation "
                       f"{ev['relative_rotation_deg_per_m']:.4f} deg/m, ATE {ev['ate_m']:.3f} m, drift {ev['drift_pct']:.2f} % "
                       f"(planar {ev['planar_drift_pct']:.2f} %) of {ev['reference_path_m']:.1f} m")
        if result.error:
            fail(f"stopped after {len(result)} frames (kept): {result.error}")


def _write_outputs(out: Path, source: Path, format: str, reader, config, result) -> list[str]:
    """Write the poses, egomotion, metrics and trajectory plot into ``out``; returns the names written."""
    import json

    import numpy as np

    from ..atomic import atomic_path, write_text
    from ..odometry import write_kitti, write_tum
    from ..odometry.evaluation import evaluate, plot_trajectories

    written = []
    if format in ("kitti", "both"):
        write_kitti(out / "poses_kitti.txt", result.poses)
        written.append("poses_kitti.txt")
    if format in ("tum", "both"):
        write_tum(out / "poses_tum.txt", result.poses, result.times_s)
        written.append("poses_tum.txt")
    ego = result.egomotion()
    header = "time_s dx_m dy_m dyaw_rad valid  # SE(2) egomotion T_{t,t-1}: frame t-1 -> frame t"
    with atomic_path(out / "egomotion.txt") as tmp:
        np.savetxt(tmp, np.column_stack([result.times_s, ego, result.valid.astype(int)]), fmt="%.9f %.6f %.6f %.8f %d", header=header)
    written += ["egomotion.txt", "trajectory.png", "metrics.json"]
    metrics = {
        "made_by": "trackcmp odometry",
        "files": written,
        "source": reader.describe(),
        "frames": len(result),
        "rate_hz": result.rate_hz,
        "register_rate_hz": result.register_rate_hz,
        "invalid_frames": [[i, why] for i, why in result.failures],
        "stopped_early": result.error,
        "config": config.to_dict(),
    }
    if result.reference is not None and len(result) > 1 and not np.isnan(result.reference).any():
        metrics["evaluation"] = evaluate(result.reference, result.poses, result.valid)
        plot_trajectories(out / "trajectory.png", result.poses, result.reference, title=str(source.name))
    else:
        plot_trajectories(out / "trajectory.png", result.poses, title=str(source.name))
    write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=float))
    return written
