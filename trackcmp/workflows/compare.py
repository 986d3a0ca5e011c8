"""The main job: a source -> its (cached) sequence -> every tracker evaluated on the same windows -> a report.

With no source: simulate the default ``intersection`` scenario (seeded, a few minutes of frames,
cached), build every tracker that is available (shipped learned checkpoints, the Kalman baseline,
the reference baselines), evaluate them on the same windows and write ``reports/<scenario>/``
(results.json, report.md, report.html).  With a sequence (``trackcmp grids`` output) or a recording
path, the same on the user's data.  Families that are missing are said so, in the notes and in the
report; nothing is faked.  ``trackcmp compare`` is this function's command line::

    from trackcmp.workflows import compare
    done = compare(frames=48, trackers="persistence,static", out="reports/mine")
    done.results["trackers"], done.report["html"]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .sources import DEFAULT_SEED, SCENARIOS, Echo, cache_dir, name_options, say, sequence_from_source, simulate_cached, source_name


@dataclass
class Comparison:
    """What :func:`compare` did: the run's name, the sequence it evaluated, the results (the file and
    its document) and the report's files (``markdown``, ``html``, ...)."""

    name: str
    sequence: Path
    results_path: Path
    results: dict
    report: dict


def tracker_listing() -> list[str]:
    """``compare --list-trackers``: a line per tracker that can be built, a note per family that cannot."""
    from ..evaluation.registry import available_trackers

    entries, notes = available_trackers()
    return ([f"{e.name:<24} {e.family:<10} {e.description}" for e in entries] + [f"note: {n}" for n in notes]
            + ["also: deeptracking=CHECKPOINT.pt, or module:Class[=ARG] for any Tracker class"])


def default_out(source, scenario, opts) -> Path:
    """compare's report folder when no --out is given: reports/<scenario or recording name>."""
    return Path("reports") / (scenario if source is None else source_name(source, name_options(opts)))


def tracker_specs(trackers) -> list[str] | None:
    """Tracker specs from a comma-separated string (or a list of them); None: every available tracker."""
    if not trackers:
        return None
    text = trackers if isinstance(trackers, str) else ",".join(trackers)
    return [s.strip() for s in text.split(",") if s.strip()]


#: How refusals name the report folder that the user did not give (no --out).
DEFAULT_FOLDER = "the default report folder"


def check_outputs(out_dir: Path, source, trackers, overwrite, option: str = "--out") -> None:
    """The output policy for compare's report directory: results.json and the report files.
    ``option``: how messages name the folder (``--out``, or :data:`DEFAULT_FOLDER`)."""
    from ..outputs import REPORT, check_files_output, check_results_output

    text = trackers if isinstance(trackers, str) or not trackers else ",".join(trackers)
    specs = [t.strip() for t in text.split(",")] if text else []
    check_results_output(out_dir / "results.json", inputs=[source, *specs], overwrite=overwrite, option=option)
    check_files_output(out_dir, REPORT, inputs=[source], overwrite=overwrite, option=option)


def compared_sequence(source: Path | None, *, scenario: str = "intersection", frames: int | None = None,
                      seed: int = DEFAULT_SEED, grids_options=(), cache: Path | None = None, progress: bool = True,
                      refresh: bool = False, echo: Echo = say) -> tuple[Path, str]:
    """(the sequence, the run's name) of a comparison: ``scenario`` simulated into the cache when
    there is no ``source``, else the source itself or its conversion (:func:`sequence_from_source`)."""
    cache = Path(cache) if cache else cache_dir()
    opts = list(grids_options)
    if source is None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
        n = frames or SCENARIOS[scenario]
        return simulate_cached(scenario, n, seed, cache / "sim", progress=progress, refresh=refresh, echo=echo), scenario
    if frames is not None:
        raise ValueError("--frames applies to simulation only; it cannot be combined with a SOURCE")
    seq_path = sequence_from_source(Path(source), cache / "grids", opts, progress=progress, refresh=refresh, echo=echo)
    return seq_path, source_name(Path(source), name_options(opts))


def compare(source: Path | None = None, *, scenario: str = "intersection", frames: int | None = None,
            seed: int = DEFAULT_SEED, out: Path | None = None, trackers=None, grids_options=(), split: str = "all",
            shown: int | None = None, hidden: int | None = None, max_windows: int | None = None, bootstrap: int = 1000,
            bf16: str = "auto", gif: bool = True, embed_figures: bool = True, cache: Path | None = None, progress: bool = True,
            refresh: bool = False, overwrite: bool = False, echo: Echo = say) -> Comparison:
    """Compare every available tracker (or ``trackers``, comma-separated specs) on ``source`` (default:
    the ``scenario`` simulated with ``frames`` and ``seed``) and write the report into ``out``; the learned
    trackers run in ``bf16`` (auto: bf16 where the hardware computes it natively).

    Without ``out`` the report goes to its default folder, reports/<name>/, whose earlier *generated*
    report it replaces (the main job, re-run, regenerates it); an explicit ``out`` needs ``overwrite``
    for that.  ``grids_options``: ``trackcmp grids`` arguments for a recording (:func:`grids_args`).
    Raises ValueError (OutputRefused, bad options), OSError, RuntimeError or TrackerUnavailable.
    """
    from ..evaluation import EvaluationConfig
    from ..evaluation.registry import learned_entries
    from ..evaluation.session import evaluate_to_file
    from ..report import render_report, staged_report

    from ..errors import UserError

    if frames is not None and frames < 1:  # 0 read as "not given" simulated 1440 frames; -3 failed in the child
        raise UserError(f"--frames must be at least 1; got {frames}")
    opts = list(grids_options)
    out_dir = Path(out) if out else default_out(source, scenario, opts)
    check_outputs(out_dir, source, trackers, overwrite or out is None, "--out" if out else DEFAULT_FOLDER)  # before simulating or converting
    seq_path, name = compared_sequence(source, scenario=scenario, frames=frames, seed=seed, grids_options=opts, cache=cache,
                                       progress=progress, refresh=refresh, echo=echo)
    specs = tracker_specs(trackers)
    if specs is None:
        # The note also goes into the results (and the report) through the tracker build notes.
        _, learned_note = learned_entries()
        if learned_note:
            echo(f"note: {learned_note}; comparing the classical and reference trackers only")
    config = EvaluationConfig(shown=shown, hidden=hidden, split=split, max_windows=max_windows, bootstrap=bootstrap, bf16=bf16)
    # A converted recording's section and figures are named after the recording, not the cache entry's hash-keyed name.
    converted = source is not None and Path(seq_path) != Path(source)
    extra = {"sequence_name": Path(source).stem if Path(source).is_file() else Path(source).resolve().name} if converted else None
    # The results and the report are built together in a new folder beside out_dir and swapped in
    # whole only when both are complete: a killed or failed run leaves the old results.json beside
    # the old report, never the new results beside the old report.
    with staged_report(out_dir) as stage:
        staged, results = evaluate_to_file(seq_path, specs, stage / "results.json", config, progress=progress,
                                           skip_incompatible=specs is None, extra=extra)
        echo(f"evaluated {', '.join(results['trackers'])} on {results['protocol']['windows']} windows of {seq_path}")
        path = out_dir / "results.json"
        paths = render_report([staged], out_dir, stage, shown_as=[path], title=f"trackcmp compare: {name}", gif=gif,
                              embed_figures=embed_figures)
    return Comparison(name=name, sequence=seq_path, results_path=path, results=results, report=paths)
