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


for command in (info.info, track.track, odometry.odometry, grids.grids, train.train, evaluate.evaluate, report.report,
                compare.compare, upgrade.upgrade):
    app.command()(command)
app.add_typer(simulate.app, name="simulate")


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
