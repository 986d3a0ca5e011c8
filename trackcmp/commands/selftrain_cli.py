"""The command-line side of ``trackcmp compare --train`` (checks its options, runs :mod:`.selftrain`)."""

from __future__ import annotations

import time
from pathlib import Path

import typer


def compare_train(*, source: Path | None, out: Path | None, overwrite: bool, cache: Path, grids_options: list[str],
                  trackers: str | None, shown: int | None, hidden: int | None, max_windows: int | None, bootstrap: int,
                  gif: bool, progress: bool, train_budget: str, init: Path | None, test_fraction: float, split: str,
                  frames: int | None, training: dict[str, object], embed_figures: bool = True) -> None:
    """``compare --train``.  ``training`` holds the :class:`~deeptracking.train.TrainConfig` fields the
    user's ``--train-*`` options set (arch, steps, seed, lr, ...), by field name, so that an option
    added to train reaches this command by one entry in compare's mapping, not a new keyword here."""
    from deeptracking.checkpoint import CheckpointError
    from deeptracking.runcontrol import parse_duration
    from deeptracking.train import TrainConfig, TrainingDiverged

    from ..cli import fail
    from ..outputs import REPORT, check_files_output
    from ..evaluation.registry import TrackerUnavailable
    from ..sequence import SequenceFormatError
    from .evaluate import print_summary
    from .selftrain import train_and_compare

    t0 = time.perf_counter()
    if source is None:
        fail("--train needs a SOURCE: your recording, a folder of recordings, or a sequence")
    if split != "all":
        fail("--train splits SOURCE itself (see --test-fraction); leave --split at all")
    if frames is not None:
        fail("--frames applies to simulation only")
    try:
        # The schedule is the evaluation's too (--shown / --hidden); the rest is the user's --train-* options.
        cfg = TrainConfig(**training, shown=shown, hidden=hidden, time_budget_s=parse_duration(train_budget),
                          progress=progress, checkpoint_every=50).validate()
        opts = list(grids_options)
        name = Path(source).name.removesuffix(".tcseq")
        out_dir = out or Path("reports") / f"{name}-selftrained"
        # The output policy, before any conversion or training: as plain compare, the default folder's
        # own earlier report is replaced; an explicit --out needs --overwrite for that.
        check_files_output(out_dir, REPORT, inputs=[source, init], overwrite=overwrite or out is None)
        extra = [t.strip() for t in trackers.split(",")] if trackers else None
        done = train_and_compare(source, cache=cache, out_dir=out_dir, grids_options=opts, cfg=cfg, init=init,
                                 test_fraction=test_fraction, trackers=extra, shown=shown, hidden=hidden,
                                 max_windows=max_windows, bootstrap=bootstrap, gif=gif, embed_figures=embed_figures,
                                 progress=progress, echo=typer.echo)
    except TrainingDiverged as e:
        fail(str(e))
    except (OSError, ValueError, TypeError, RuntimeError, TrackerUnavailable, CheckpointError, SequenceFormatError) as e:
        fail(str(e))
    from ..evaluation.results import load_results

    for p in done["results"]:
        print_summary(load_results(p))
    typer.echo(f"report: {done['report']['html']}\n        {done['report']['markdown']}\nmodel: {done['checkpoint']}")
    typer.echo(f"compare --train finished in {time.perf_counter() - t0:.1f} s")
