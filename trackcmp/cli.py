"""The ``trackcmp`` command line: one typer app, one command per module of :mod:`trackcmp.commands`.

Each command parses its options, calls the library (:mod:`trackcmp.workflows` for the jobs that
chain several steps) and prints; a command module imports neither another one nor this module.
"""

from __future__ import annotations

import typer

from .commands import compare, evaluate, grids, info, odometry, report, simulate, track, train, upgrade
from .errors import report_failures

app = typer.Typer(
    name="trackcmp",
    cls=report_failures(),  # one top-level error handler: expected failures exit 2 in one line, bugs 1 with a traceback
    help="Compare probabilistic occupancy trackers head to head on laser and lidar data.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain help, up to 100 columns: rich's boxed panels left a 22-character column for compare's descriptions.
    rich_markup_mode=None,
    context_settings={"max_content_width": 100},
)


@app.callback()
def _root() -> None:
    """trackcmp: simulate, grid, track, evaluate and report."""
    import sys

    # A path that is not UTF-8 (its bytes decoded as surrogates) is printed as its own bytes, as ls
    # prints it, instead of failing the command after its work is done.
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.reconfigure(errors="surrogateescape")
        except (AttributeError, ValueError, OSError):  # not a text file of the interpreter's (a test runner's)
            pass


# The main job first, then its steps, then the tools (trackcmp --help lists them in this order).
COMMANDS = (
    (compare.compare, "The main job: simulate or take a recording, evaluate every tracker, write a report."),
    (evaluate.evaluate, "Evaluate trackers on the same windows of a sequence; write results JSON."),
    (report.report, "Write report.md and report.html from results JSON files."),
    (train.train, "Train a learned tracker (self-supervised: blanked frames predicted)."),
    (grids.grids, "Ray-trace a recording (ROS bag, KITTI, CARMEN log, PCD) into a grid sequence."),
    (track.track, "Run the Kalman baseline on a sequence, or 3D box tracking on KITTI detections."),
    (odometry.odometry, "Estimate the sensor's egomotion and score it where possible."),
    (info.info, "Summarise a sequence, a checkpoint or a training run, and how to continue it."),
    (upgrade.upgrade, "Upgrade sequences of an older format version."),
)
for command, short in COMMANDS:
    app.command(short_help=short)(command)
app.add_typer(simulate.app, name="simulate", short_help="Simulate an urban scene with ground truth into a sequence.")


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
