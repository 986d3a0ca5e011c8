"""Self-supervised training on the user's own data, then the comparison: ``compare --train``.

``trackcmp compare RECORDING --train`` splits the data with no overlap (by time for one recording:
the first ``1 - test_fraction`` of its frames train, the rest test; by file for a folder of
recordings: the last files, in name order, test), trains (or, with ``--init``, fine-tunes) a learned
tracker on the training part within a time budget (the trainer holds out the last part of it for
validation), then compares it against kalman, persistence and static on the test part.  No labels
are needed: the network learns to predict the occupancy it will observe.

The training run lives in the cache (``selftrain/NAME-...``), outside the report; run the same
command again and it continues from its last checkpoint (the same split, architecture and seed).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .sources import Echo, cache_dir, display_names, say, training_sequences


def part_name(test: Path, sequences: list[Path], names: dict[Path, str]) -> str:
    """The name of a test part: its recording's display name, with the frames for a part split by time
    (``walk-test-700-1000``), else the sequence's own."""
    if test in names:
        return names[test]
    stem = test.name.removesuffix(".tcseq")
    head, sep, frames = stem.rpartition("-test-")
    if sep and len(sequences) == 1 and sequences[0] in names:
        return f"{names[sequences[0]]}-test-{frames}"
    return stem


# ------------------------------------------------------------------------------------------------
# Splitting


@dataclass
class SplitPlan:
    train: list[Path]
    test: list[Path]
    how: str  # one line for the report


def occupied_cells(path: Path, chunk: int = 512) -> tuple[int, int]:
    """(frames, observed occupied cells over all frames) of a sequence, read in chunks."""
    from ..sequence import OCCUPANCY, Sequence

    seq = Sequence(path)
    total = 0
    for s in range(0, seq.frames, chunk):
        n = min(chunk, seq.frames - s)
        total += int(np.count_nonzero(seq.window(s, n).grids[:, OCCUPANCY]))
    return seq.frames, total


def write_part(src: Path, lo: int, hi: int, out: Path) -> Path:
    """Frames [lo, hi) of sequence ``src`` as their own sequence ``out`` (atomic; egomotion kept)."""
    from ..sequence import Sequence, SequenceWriter

    seq = Sequence(src)
    if (out / "meta.json").is_file():
        return out
    prov = {**(seq.provenance or {}), "part_of": str(Path(src).resolve()), "frames_of_source": [lo, hi]}
    with SequenceWriter(out, seq.geometry, frame_rate_hz=seq.frame_rate_hz, has_truth=seq.has_truth,
                        sensor=seq.sensor, provenance=prov, overwrite=True) as w:
        for s in range(lo, hi, 256):
            win = seq.window(s, min(256, hi - s))
            for k in range(len(win)):
                w.append(win.grids[k], float(win.times[k]), pose=win.poses[k],
                         egomotion=np.zeros(3) if s + k == lo else win.egomotion[k],
                         truth=win.truth[k] if win.truth is not None else None)
    return out


def plan_split(sequences: list[Path], test_fraction: float, min_train_frames: int, min_test_frames: int, work: Path,
               names: dict[Path, str] | None = None) -> SplitPlan:
    """Split by file (several sequences) or by time (one), with no overlap; clear errors naming the numbers.
    ``names``: what to call each sequence in the plan's description (default its file name)."""
    label = (lambda p: names.get(p, p.name)) if names else (lambda p: p.name)
    if not 0 < test_fraction < 1:
        raise ValueError(f"--test-fraction must lie strictly between 0 and 1; got {test_fraction}")
    for p in sequences:
        frames, occ = occupied_cells(p)
        if occ == 0:
            raise ValueError(f"{p}: no visible occupancy in {frames} frames (0 occupied cells observed): nothing to learn "
                             "from or to score; check the recording's topic, range and --extent")
    if len(sequences) >= 2:
        n_test = max(1, int(round(len(sequences) * test_fraction)))
        n_test = min(n_test, len(sequences) - 1)
        train, test = sequences[:-n_test], sequences[-n_test:]
        return SplitPlan(train, test, f"by file: {len(train)} recordings train ({', '.join(map(label, train))}), "
                                      f"{len(test)} test ({', '.join(map(label, test))})")
    from ..sequence import Sequence

    src = sequences[0]
    frames = Sequence(src).frames
    n_test = int(round(frames * test_fraction))
    n_train = frames - n_test
    if n_train < min_train_frames or n_test < min_test_frames:
        raise ValueError(
            f"{src}: {frames} frames are too few to split by time: the training part ({n_train} frames) needs at least "
            f"{min_train_frames} (two windows of --seq-len, for training and validation) and the test part ({n_test}) at "
            f"least {min_test_frames} (one evaluation window); record longer, or pass a shorter --seq-len or another --test-fraction")
    stem = src.name.removesuffix(".tcseq")
    work = work / f"{stem}-{hashlib.sha256((src / 'meta.json').read_bytes()).hexdigest()[:10]}"  # a re-made source splits anew
    work.mkdir(parents=True, exist_ok=True)
    train = write_part(src, 0, n_train, work / f"{stem}-train-0-{n_train}.tcseq")
    test = write_part(src, n_train, frames, work / f"{stem}-test-{n_train}-{frames}.tcseq")
    return SplitPlan([train], [test], f"by time: frames 0-{n_train - 1} train, {n_train}-{frames - 1} test (of {frames})")


def run_name(plan: SplitPlan, cfg, init) -> str:
    """A stable name for the training run of this split, configuration and --init weights (so a re-run
    resumes it, and a run from other weights is not resumed as if it were the same)."""
    from ..cache import file_sha256

    key = {"train": [str(p.resolve()) for p in plan.train], "arch": cfg.arch, "seed": cfg.seed,
           "seq_len": cfg.seq_len, "batch": cfg.batch, "init": str(init) if init else None}
    if init and Path(init).is_file():  # by content too: a shipped model replaced under its name is another start
        key["init_sha256"] = file_sha256(Path(init))[:16]
    if cfg.lr is not None:  # only when given, so that runs at the default rate keep their names
        key["lr"] = float(cfg.lr)
    if cfg.dynamic_weight != 1.0:  # likewise
        key["dynamic_weight"] = float(cfg.dynamic_weight)
    if cfg.f1_weight > 0:  # likewise; the cells matter only with a weight
        key["f1"] = [float(cfg.f1_weight), cfg.f1_cells]
        if cfg.f1_pool != "window":  # likewise: the runs before per-frame pooling keep their names
            key["f1"].append(cfg.f1_pool)
    key = json.dumps(key, sort_keys=True)
    return f"{plan.train[0].name.removesuffix('.tcseq')}-{cfg.arch}-{hashlib.sha256(key.encode()).hexdigest()[:10]}"


def shipped_start(arch: str, stm: bool, geometry) -> Path | None:
    """The shipped checkpoint (``deeptracking/checkpoints/``) that compare --train fine-tunes by default:
    the first, by name, of architecture ``arch`` (with the STM or not, as ``stm``) on ``geometry``; None
    where none fits (then the run trains from scratch)."""
    from deeptracking.checkpoint import load_checkpoint

    from ..evaluation.registry import shipped_checkpoints
    from ..geometry import GridGeometry

    for p in shipped_checkpoints():
        try:
            ck = load_checkpoint(p)
        except (OSError, ValueError):
            continue  # an unreadable one is reported where it is built as a tracker
        if ck["architecture"] == arch and bool(ck["stm"]) == bool(stm) and GridGeometry.from_dict(ck["geometry"]) == geometry:
            return p
    return None


def choose_start(init: Path | None, from_scratch: bool, cfg, train_part: Path) -> tuple[Path | None, str]:
    """(the weights the run starts from, one line saying so): ``--init`` where given, else (unless
    ``--from-scratch``) the shipped model of the same architecture and grid, else none."""
    if init is not None:
        return Path(init), f"start: {init} (--init)"
    if from_scratch:
        return None, "start: random weights (--from-scratch)"
    from ..sequence import Sequence

    g = Sequence(train_part).geometry
    found = shipped_start(cfg.arch, cfg.stm, g)
    if found is None:
        return None, (f"start: random weights: no shipped {cfg.arch} model on this {g.rows} x {g.cols} grid at "
                      f"{g.resolution_m:g} m (a short budget from scratch may learn to predict nothing)")
    return found, f"start: the shipped {found.stem} (same architecture and grid; --from-scratch for random weights)"


def start_spec(start: Path | None, learned: str) -> str | None:
    """The tracker spec of the model a run starts from, compared beside it (so the report says whether
    training helped): a shipped model by its name, another checkpoint as deeptracking=PATH; None without
    a start or where its name is the trained model's (a run continued from its own export)."""
    if start is None:
        return None
    from ..evaluation.registry import shipped_checkpoints

    start = Path(start)
    if any(start.resolve() == p.resolve() for p in shipped_checkpoints()):
        return start.stem
    return None if start.stem == learned else f"deeptracking={start}"


def training_warnings(result, cfg, budget_s: float | None) -> list[str]:
    """What makes a trained model untrustworthy before it is scored: too few validations for the
    convergence verdict (the checkpoint kept is then the best of a handful)."""
    from deeptracking.runcontrol import MIN_VALIDATIONS

    n_val = sum(1 for row in result.history if "val_f1" in row)
    if n_val >= MIN_VALIDATIONS:
        return []
    budget = f"{budget_s:.0f} s budget" if budget_s else "run"
    return [f"the model was validated {n_val} time{'s' if n_val != 1 else ''} in {result.step} steps (the convergence verdict "
            f"needs {MIN_VALIDATIONS}): the {budget} is too short for --train-val-every {cfg.val_every}; give a longer "
            "--time-budget or a smaller --train-val-every"]


#: How to continue a compare --train run (``trackcmp info`` on its directory): compare has no --resume.
CONTINUE_SELFTRAIN = "continue it by running the same trackcmp compare --train command again: it resumes on its own"


def continue_hint(run_dir: Path) -> str | None:
    """How to continue the training run in ``run_dir``: :data:`CONTINUE_SELFTRAIN` for a compare --train
    run (it lives in the cache's ``selftrain/``), else None (a ``trackcmp train`` run: its --resume)."""
    return CONTINUE_SELFTRAIN if Path(run_dir).resolve().parent.name == "selftrain" else None


BASE_TRACKERS = ["kalman", "persistence", "static"]  # what compare --train always compares the learned tracker with


def check_trackers(specs: list[str], test: Path, learned: str) -> None:
    """Build every tracker of ``specs`` on the test part's grid (raising what would stop the comparison)
    and check that none takes the name ``learned``, the display name of the model still to be trained."""
    from ..evaluation.session import build_trackers
    from ..sequence import open_sequence

    seq = open_sequence(test)
    built, _, _ = build_trackers(specs, seq.geometry, skip_incompatible=False, frame_rate_hz=seq.frame_rate_hz)
    if learned in built:
        raise ValueError(f"tracker {learned!r} is the name of the model this command trains; rename the other checkpoint")


@dataclass
class SelfTraining:
    """What :func:`self_train` did: the report's files, the results file of each test part, the
    exported learned tracker, the training run's directory and its result."""

    report: dict
    results: list[Path]
    checkpoint: Path
    run_dir: Path
    training: object  # deeptracking.train.TrainResult


def check_train_options(source: Path | None, *, split: str = "all", frames: int | None = None) -> None:
    """``compare --train``'s own checks of compare's options (:class:`UserError` for one that does not apply)."""
    from ..errors import UserError

    if source is None:
        raise UserError("--train needs a SOURCE: your recording, a folder of recordings, or a sequence")
    if split != "all":
        raise UserError("--train splits SOURCE itself (see --test-fraction); leave --split at all")
    if frames is not None:
        raise UserError("--frames applies to simulation only")


def training_config(training: dict, *, shown: int | None, hidden: int | None, budget: str, progress: bool = True):
    """``compare --train``'s :class:`~deeptracking.config.TrainConfig`: the user's ``--train-*`` options
    (``training``, by field name: arch, steps, seed, lr, ...) on the evaluation's schedule (``shown``,
    ``hidden``), within the time ``budget`` (``"10m"``), checkpointing every 50 steps."""
    from deeptracking.config import TrainConfig

    from ..validate import duration

    return TrainConfig(**training, shown=shown, hidden=hidden, time_budget_s=duration(budget, "time_budget_s"),
                       progress=progress, checkpoint_every=50).validate()


def self_train(source: Path, cfg, *, out: Path | None = None, overwrite: bool = False, cache: Path | None = None,
               grids_options=(), init: Path | None = None, from_scratch: bool = False, test_fraction: float = 0.3, trackers=None,
               shown: int | None = None, hidden: int | None = None, max_windows: int | None = None, bootstrap: int = 1000,
               bf16: str = "auto", gif: bool = True, embed_figures: bool = True, progress: bool = True, echo: Echo = say) -> SelfTraining:
    """``compare --train`` (see the module docstring): split ``source``, train ``cfg`` (a TrainConfig,
    e.g. :func:`training_config`) on the training part, compare it with :data:`BASE_TRACKERS` and
    ``trackers`` (comma-separated specs) on the test part, and write the report into ``out``
    (default reports/<source name>-selftrained, whose earlier generated report is replaced)."""
    from ..outputs import REPORT, check_files_output, check_results_output

    cache = Path(cache) if cache else cache_dir()
    name = Path(source).name.removesuffix(".tcseq")
    out_dir = Path(out) if out else Path("reports") / f"{name}-selftrained"
    # The output policy, before any conversion or training: as plain compare, the default folder's
    # own earlier report is replaced; an explicit --out needs --overwrite for that.
    option = "--out" if out else "the default report folder"  # how refusals name it
    check_files_output(out_dir, REPORT, inputs=[source, init], overwrite=overwrite or out is None, option=option)
    extra = [t.strip() for t in trackers.split(",")] if isinstance(trackers, str) else list(trackers or [])
    sequences = training_sequences(source, cache / "grids", list(grids_options), progress=progress, echo=echo)
    names = display_names(source, sequences)
    eval_len = (shown or 10) + (hidden or 10)
    plan = plan_split(sequences, test_fraction, 2 * cfg.seq_len, eval_len, cache / "splits", names)
    echo(f"split {plan.how}")
    # The comparison's trackers are built and probed on the test grid before training (and built again
    # for the evaluation: cheap), so that a bad --trackers spec (a missing checkpoint, another grid, a
    # clashing name) is refused now, not after the training budget is spent.
    learned = f"selftrained-{cfg.arch}"
    init, start_line = choose_start(init, from_scratch, cfg, plan.train[0])
    echo(start_line)
    start = start_spec(init, learned)  # the model it starts from is compared too: did training help?
    specs = list(dict.fromkeys(BASE_TRACKERS + ([start] if start else []) + [t for t in extra if t]))  # a spec given twice runs once
    check_trackers(specs, plan.test[0], learned)
    # The results files of the test parts (and their examples files) are named only now, by the
    # split: the same policy as the report's, before the training budget is spent.
    for test in plan.test:
        check_results_output(out_dir / f"{part_name(test, sequences, names)}.json", inputs=[source, init],
                             overwrite=overwrite or out is None, option=option)
    run_dir, result, ckpt = _train_part(plan, cfg, init, cache, learned, echo)
    warnings = training_warnings(result, cfg, cfg.time_budget_s)
    for w in warnings:
        echo(f"warning: {w}")
    from ..evaluation import EvaluationConfig
    from ..report import render_report, staged_report

    config = EvaluationConfig(shown=shown, hidden=hidden, split="all", max_windows=max_windows, bootstrap=bootstrap, bf16=bf16)
    title = f"trackcmp compare --train: {Path(source).name} ({plan.how.split(':')[0]})"
    # Results and report built together and swapped in whole only when all are complete (as plain compare).
    with staged_report(out_dir) as stage:
        staged = _evaluate_parts(plan, [f"deeptracking={ckpt}"] + specs, config, stage, sequences, names, result, ckpt,
                                 progress, echo, warnings=warnings, start=init)
        results_paths = [out_dir / p.name for p in staged]
        paths = render_report(staged, out_dir, stage, shown_as=results_paths, title=title, gif=gif, embed_figures=embed_figures)
    return SelfTraining(report=paths, results=results_paths, checkpoint=ckpt, run_dir=run_dir, training=result)


def _train_part(plan: SplitPlan, cfg, init, cache: Path, learned: str, echo: Echo):
    """Train (or continue training) on the plan's training part; (run directory, TrainResult, the
    best checkpoint exported for inference as ``learned``.pt)."""
    from deeptracking.checkpoint import export_checkpoint
    from deeptracking.train import train as run_training

    from .training import with_precision

    cfg = with_precision(cfg, echo)  # --bf16 auto|on|off resolved, and said
    run_dir = cache / "selftrain" / run_name(plan, cfg, init)
    resume = (run_dir / "last.pt").is_file()
    echo(("continuing" if resume else "training") + f" {cfg.arch} on the training part for at most "
         f"{cfg.time_budget_s:.0f} s ({'fine-tuning ' + str(init) if init else 'from scratch'}); run {run_dir}")
    result = run_training(plan.train, run_dir, cfg, resume=resume, init=init)
    ckpt = result.best_checkpoint or result.checkpoint
    if ckpt is None:
        raise RuntimeError(f"training on {plan.how} saved no checkpoint")
    ckpt = export_checkpoint(ckpt, run_dir / f"{learned}.pt")  # named for the report; inference only
    echo(f"trained {result.step} steps ({result.frames_seen:,} frames seen; stopped: {result.stopped}); {result.convergence.get('reason')}")
    return run_dir, result, ckpt


def _evaluate_parts(plan: SplitPlan, specs: list[str], config, out_dir: Path, sequences, names, result, ckpt,
                    progress: bool, echo: Echo, warnings: list[str] = (), start: Path | None = None) -> list[Path]:
    """Evaluate ``specs`` on each test part into ``out_dir/<part name>.json``, noting how the learned one
    was trained and, in ``self_training.warnings``, ``warnings`` and whether it predicts nothing there."""
    from ..evaluation.session import evaluate_to_file

    def amend(results: dict) -> None:
        own = [n for n, t in results["trackers"].items() if t.get("source") == str(ckpt)]
        found = list(warnings) + [
            f"{n} predicts nothing on this test part: no occupied cell at any blanked frame"
            + (f" (trained from scratch, {result.step} steps: fine-tune a shipped model or give a longer --time-budget)"
               if start is None else "") for n in own if results["trackers"][n].get("predicts_nothing")]
        results["self_training"]["warnings"] = found
        results["self_training"]["start"] = str(start) if start else None
        for w in found[len(warnings):]:
            echo(f"warning: {w}")

    note = (f"compare --train: the learned tracker {ckpt} was trained self-supervised on {plan.how}; "
            f"{result.step} steps, {result.frames_seen:,} frames seen, {result.convergence.get('reason')}")
    results_paths = []
    for test in plan.test:
        name = part_name(test, sequences, names)
        path, results = evaluate_to_file(test, specs, out_dir / f"{name}.json", config, progress=progress, notes=[note], amend=amend,
                                         extra={"sequence_name": name, "self_training": {"split": plan.how, "checkpoint": str(ckpt),
                                                                  "steps": result.step, "frames_seen": result.frames_seen,
                                                                  "convergence": result.convergence}})
        results_paths.append(path)
        echo(f"evaluated {', '.join(results['trackers'])} on {results['protocol']['windows']} windows of {test}")
    return results_paths
