"""``trackcmp odometry SOURCE --out DIR``: a recording's egomotion (scan registration, wheels, ...), poses
written, evaluated against a reference and against relations where possible.

Also home of the egomotion options shared by ``grids``, ``odometry`` and ``compare`` (one definition,
so the three commands offer the same choices): :data:`EGOMOTION`, :data:`ODOM_TOPIC`, :func:`on_failure`,
:data:`DESKEW`, :data:`MIN_Z`, :data:`MAX_ELEVATION`, :data:`VOXEL_SIZE`, and :func:`grids_args`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..odometry.egomotion import HELP as _EGOMOTION_HELP

EGOMOTION = typer.Option("auto", "--egomotion", help=_EGOMOTION_HELP + ".")
ODOM_TOPIC = typer.Option(None, "--odom-topic", help="ROS bags: the nav_msgs/Odometry topic (default: the only one, else /odom).")
DESKEW = typer.Option(False, "--deskew", help="Registration: motion-compensate 3D clouds (per-point times, else azimuth).")
MIN_Z = typer.Option(None, "--min-z", help="Registration: drop cloud points below this height in the sensor frame, metres (ground removal, e.g. -1.5).")
MAX_ELEVATION = typer.Option(None, "--max-elevation", help="Registration: drop cloud points seen above this elevation, degrees (e.g. 1 for a 32-ring lidar among facades).")
VOXEL_SIZE = typer.Option(None, "--voxel-size", help="KISS-ICP voxel, metres (default: max range / 100 for clouds); 2D scans use the point-to-line matcher, which needs none.")


def on_failure(default: str = "stop"):
    """The ``--on-failure`` option with a command's own default."""
    return typer.Option(default, "--on-failure", help="A failed registration: stop (keep the frames so far) or mark (flag the "
                        "frame, use the prior, go on).  2D scans with a wheel prior, and degenerate scans, always fall back and mark.")


def grids_args(*, egomotion: str | None, odom_topic: str | None, on_failure: str | None, deskew: bool = False,
               min_z: float | None = None, max_elevation: float | None = None, voxel_size: float | None = None) -> list[str]:
    """The same choices as ``trackcmp grids`` command-line arguments (for ``compare``'s conversion)."""
    out: list[str] = []
    for flag, value in (("--egomotion", egomotion), ("--odom-topic", odom_topic), ("--on-failure", on_failure),
                        ("--min-z", min_z), ("--max-elevation", max_elevation), ("--voxel-size", voxel_size)):
        if value is not None:
            out += [flag, str(value)]
    if deskew:
        out.append("--deskew")
    return out


def register(app: typer.Typer) -> None:
    @app.command()
    def odometry(
        source: Path = typer.Argument(..., help="KITTI .bin folder, PCD folder, ROS1/ROS2 bag, CARMEN log or sequence with raw data."),
        out: Path = typer.Option(..., "--out", help="Output folder: poses, egomotion, metrics.json, trajectory.png."),
        egomotion: str = EGOMOTION,
        relations: Optional[Path] = typer.Option(None, "--relations", help="Score on a relations file (Kuemmerle et al. 2009: t1 t2 x y z roll pitch yaw per line)."),
        relation_tolerance: float = typer.Option(0.05, "--relation-tolerance", help="A relation's stamps match frames within this, seconds."),
        format: str = typer.Option("both", "--format", help="Pose file format: kitti, tum or both."),
        topic: Optional[str] = typer.Option(None, "--topic", help="Bag topic (default: the only LaserScan/PointCloud2 topic)."),
        odom_topic: Optional[str] = ODOM_TOPIC,
        deskew: bool = DESKEW,
        max_range: Optional[float] = typer.Option(None, "--max-range", help="Ignore returns beyond this, metres."),
        min_range: float = typer.Option(0.0, "--min-range", help="Ignore returns nearer than this, metres."),
        voxel_size: Optional[float] = VOXEL_SIZE,
        min_z: Optional[float] = MIN_Z,
        max_elevation: Optional[float] = MAX_ELEVATION,
        max_speed: float = typer.Option(40.0, "--max-speed", help="Faster apparent motion (m/s) is a registration failure."),
        max_yaw_rate: float = typer.Option(3.0, "--max-yaw-rate", help="Faster apparent rotation (rad/s) is a registration failure."),
        on_failure: str = on_failure("stop"),
        max_frames: Optional[int] = typer.Option(None, "--max-frames", help="Read at most this many frames."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace the files of an earlier `trackcmp odometry` in --out."),
        keep_partial: bool = typer.Option(False, "--keep-partial", help="On a truncated or corrupt recording, keep the frames before the damage."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ) -> None:
        """Estimate the sensor's egomotion; write SE(3) poses (KITTI/TUM) and SE(2) egomotion; score it where possible."""
        import json

        import numpy as np

        from ..cli import fail
        from ..odometry import OdometryConfig, run_odometry
        from ..odometry.relations import format_relation_errors, read_relations, relation_errors
        from ..readers import open_source

        from ..outputs import ODOMETRY, check_files_output, remove_stale, staged_files

        if format not in ("kitti", "tum", "both"):
            fail(f"--format must be kitti, tum or both; got {format!r}")
        check_files_output(out, ODOMETRY, inputs=[source, relations, egomotion if Path(egomotion).exists() else None], overwrite=overwrite)
        try:
            rel = read_relations(relations) if relations is not None else None
            reader = open_source(source, topic=topic, max_frames=max_frames, max_range_m=max_range, odom_topic=odom_topic)
            config = OdometryConfig(max_range_m=max_range, min_range_m=min_range, voxel_size_m=voxel_size, deskew=deskew, min_z_m=min_z, max_elevation_deg=max_elevation,
                                    max_speed_mps=max_speed, max_yaw_rate_rad_s=max_yaw_rate, on_failure=on_failure)
            result = run_odometry(reader, config, progress=progress, egomotion=egomotion)
        except (OSError, ValueError) as e:
            fail(str(e))
        if len(result) == 0:
            fail(result.error or f"{source}: no frames")
        if result.source_damaged and not keep_partial:
            fail(f"{result.error}; nothing written (--keep-partial keeps the {len(result)} frames before the damage)")
        relation_scores = None
        if rel is not None:  # scored before anything is written, so a bad relations file writes nothing
            try:
                relation_scores = {result.method: relation_errors(result.times_s, result.poses, rel, tolerance_s=relation_tolerance)}
                if result.odometry is not None and result.method != "odometry" and not np.isnan(result.odometry).any():
                    relation_scores["wheel odometry"] = relation_errors(result.times_s, result.odometry, rel, tolerance_s=relation_tolerance)
            except ValueError as e:
                fail(f"{relations}: {e}")
        # The files an earlier run wrote: its own record (older runs kept none: then all of odometry's names).
        previous = json.loads((out / "metrics.json").read_text()).get("files", ODOMETRY.files) if ODOMETRY.recognise(out) else []
        with staged_files(out) as stage:  # built aside, moved into --out only when complete
            written = _write_outputs(stage, source, format, reader, config, result, relation_scores)
        remove_stale(out, previous, written, ODOMETRY)  # e.g. poses_tum.txt of an earlier --format both
        metrics = json.loads((out / "metrics.json").read_text())
        typer.echo(f"{len(result)} frames by {result.method} at {result.rate_hz:.1f} Hz (registration alone {result.register_rate_hz:.1f} Hz) -> {out}")
        if result.failures:
            typer.echo(f"{len(result.failures)} frames are marked (first: frame {result.failures[0][0]}: {result.failures[0][1]})")
        if "evaluation" in metrics:
            ev = metrics["evaluation"]
            typer.echo(f"vs {ev['against']}: relative translation {ev['relative_translation_pct']:.2f} %, rotation "
                       f"{ev['relative_rotation_deg_per_m']:.4f} deg/m, ATE {ev['ate_m']:.3f} m, drift {ev['drift_pct']:.2f} % "
                       f"(planar {ev['planar_drift_pct']:.2f} %) of {ev['reference_path_m']:.1f} m")
        for label, r in metrics.get("relations", {}).items():
            typer.echo(f"relations ({r['relations']} used, {r['unmatched']} unmatched):")
            typer.echo(format_relation_errors(r, label))
        if result.error:
            fail(f"stopped after {len(result)} frames (kept): {result.error}")


def _write_outputs(out: Path, source: Path, format: str, reader, config, result, relation_scores: dict | None = None) -> list[str]:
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
        "egomotion": result.method,
        "frames": len(result),
        "rate_hz": result.rate_hz,
        "register_rate_hz": result.register_rate_hz,
        "invalid_frames": [[i, why] for i, why in result.failures],
        "stopped_early": result.error,
        "config": config.to_dict(),
    }
    # Only a reference is "the truth"; the wheels are another estimate, compared as such.
    against = None
    if result.reference is not None and len(result) > 1 and not np.isnan(result.reference).any():
        against = ("reference", result.reference)
    elif result.odometry is not None and result.method != "odometry" and len(result) > 1 and not np.isnan(result.odometry).any():
        against = ("wheel odometry", result.odometry)
    if against is not None:
        metrics["evaluation"] = {"against": against[0], **evaluate(against[1], result.poses, result.valid)}
        plot_trajectories(out / "trajectory.png", result.poses, against[1], title=str(source.name), labels=(result.method, against[0]))
    else:
        plot_trajectories(out / "trajectory.png", result.poses, title=str(source.name), labels=(result.method, ""))
    if relation_scores is not None:
        metrics["relations"] = relation_scores
    write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=float))
    return written
