"""``trackcmp info PATH``: a summary of a sequence, a learned tracker's checkpoint or a training run."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import fail


def info(path: Path = typer.Argument(..., help="A sequence directory (NAME.tcseq), a learned tracker's checkpoint (MODEL.pt) or a training run's directory.")) -> None:
    """Print a summary of a sequence (frames, rate, grid, ground truth, provenance), of a checkpoint, or of a
    training run (training now or not, its last checkpoint, the step best.pt holds)."""
    from deeptracking.runcontrol import is_run_dir

    from ..sequence import Sequence

    run = is_run_dir(path)
    if run or (path.suffix == ".pt" and not path.is_dir()):
        return _summarise_learned(path, run)
    try:
        seq = Sequence(path)
    except (OSError, ValueError) as e:
        fail(e)
    typer.echo(seq.summary())


def _summarise_learned(path: Path, run: bool) -> None:
    """Print deeptracking's summary of a run directory (``run``) or a checkpoint (torch is needed only here)."""
    try:
        from deeptracking.checkpoint import checkpoint_summary
        from deeptracking.runcontrol import run_summary

        from ..workflows.selftrain import continue_hint

        hint = continue_hint(path) if run else None
        text = (run_summary(path, hint) if hint else run_summary(path)) if run else checkpoint_summary(path)
    except ImportError as e:
        fail(f"{path}: reading {'a training run' if run else 'a checkpoint'} needs the deeptracking package and torch ({e})")
    except (OSError, ValueError, KeyError) as e:
        fail(e)
    typer.echo(text)
