"""Options that several commands offer, defined once so that they offer the same choices: the
egomotion options of ``grids``, ``odometry`` and ``compare``, the report's figures of ``report``
and ``compare``, the learned trackers' precision.  Not a command itself."""

from __future__ import annotations

import typer

from ..odometry.egomotion import HELP as EGOMOTION_HELP

EGOMOTION = typer.Option("auto", "--egomotion", help=EGOMOTION_HELP + ".")
ODOM_TOPIC = typer.Option(None, "--odom-topic", help="ROS bags: the nav_msgs/Odometry topic (default: the only one, else /odom).")
DESKEW = typer.Option(False, "--deskew", help="Registration: motion-compensate 3D clouds (per-point times, else azimuth).")
MIN_Z = typer.Option(None, "--min-z", help="Registration: drop cloud points below this height in the sensor frame, metres (ground removal, e.g. -1.5).")
MAX_ELEVATION = typer.Option(None, "--max-elevation", help="Registration: drop cloud points seen above this elevation, degrees (e.g. 1 for a 32-ring lidar among facades).")
VOXEL_SIZE = typer.Option(None, "--voxel-size", help="KISS-ICP voxel, metres (default: max range / 100 for clouds); 2D scans use the point-to-line matcher, which needs none.")
EMBED_FIGURES = typer.Option(True, "--embed-figures/--link-figures", help="Embed the figures in report.html (one file to send), or link figures/ (a lean page for reports kept in git).")
PROGRESS = typer.Option(True, "--progress/--no-progress", help="Show a progress bar.")
BF16 = typer.Option("auto", "--bf16", help="Learned trackers' precision: auto (bf16 where the hardware computes it natively: AMX, AVX512-BF16, a bf16 GPU; float32 elsewhere), on or off (float32).")


def on_failure(default: str = "stop"):
    """The ``--on-failure`` option with a command's own default."""
    return typer.Option(default, "--on-failure", help="A failed registration: stop (keep the frames so far) or mark (flag the frame, use the prior, go on).  2D scans with a wheel prior, and degenerate scans, always fall back and mark.  `odometry`: with stop, a run whose quality says its trajectory is unreliable exits non-zero (its files written).")
