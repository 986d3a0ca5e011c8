"""The ``trackcmp`` command line: a thin layer over the library (each command imports what it needs)."""

from __future__ import annotations

from pathlib import Path

import typer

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


def fail(message: str) -> None:
    """Print a clear error and exit with status 2 (bad input), without a traceback."""
    typer.echo(f"trackcmp: error: {message}", err=True)
    raise typer.Exit(code=2)


@app.command()
def info(path: Path = typer.Argument(..., help="A sequence directory (NAME.tcseq), a learned tracker's checkpoint (MODEL.pt) or a training run's directory.")) -> None:
    """Print a summary of a sequence (frames, rate, grid, ground truth, provenance), of a checkpoint, or of a
    training run (training now or not, its last checkpoint, the step best.pt holds)."""
    from deeptracking.runcontrol import is_run_dir

    from .sequence import Sequence

    run = is_run_dir(path)
    if run or (path.suffix == ".pt" and not path.is_dir()):
        return _summarise_learned(path, run)
    try:
        seq = Sequence(path)
    except (OSError, ValueError) as e:
        fail(str(e))
    typer.echo(seq.summary())


def _summarise_learned(path: Path, run: bool) -> None:
    """Print deeptracking's summary of a run directory (``run``) or a checkpoint (torch is needed only here)."""
    try:
        from deeptracking.checkpoint import checkpoint_summary
        from deeptracking.runcontrol import run_summary

        text = run_summary(path) if run else checkpoint_summary(path)
    except ImportError as e:
        fail(f"{path}: reading {'a training run' if run else 'a checkpoint'} needs the deeptracking package and torch ({e})")
    except (OSError, ValueError, KeyError) as e:
        fail(str(e))
    typer.echo(text)


# Sub-commands living in trackcmp/commands/, one module each (one line per command here).
from .commands import track as _track; _track.register(app)  # noqa: E702
from .commands import simulate as _simulate; _simulate.register(app)  # noqa: E702
from .commands import odometry as _odometry; _odometry.register(app)  # noqa: E702
from .commands import grids as _grids; _grids.register(app)  # noqa: E702
from .commands import train as _train; _train.register(app)  # noqa: E702
from .commands import evaluate as _evaluate; _evaluate.register(app)  # noqa: E702
from .commands import report as _report; _report.register(app)  # noqa: E702
from .commands import compare as _compare; _compare.register(app)  # noqa: E702
from .commands import upgrade as _upgrade; _upgrade.register(app)  # noqa: E702


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
