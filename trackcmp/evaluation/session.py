"""Glue shared by ``trackcmp evaluate`` and ``trackcmp compare``: build trackers, evaluate, save."""

from __future__ import annotations

import sys
from pathlib import Path

from ..geometry import GridGeometry
from ..sequence import Sequence
from .odometry import load_egomotion, odometry_section
from .protocol import EvaluationConfig
from .registry import TrackerUnavailable, available_trackers, build_tracker
from .results import save_results
from .runner import evaluate


def _json_safe(obj):
    """A copy of ``obj`` that json can store (unknown objects become their str)."""
    import json

    return json.loads(json.dumps(obj, default=str))


def training_overlap(checkpoint_data: dict | None, seq: Sequence) -> str | None:
    """Why a learned tracker's scores on ``seq`` may be in-sample, or None.

    checkpoint_data: the ``data`` provenance a deeptracking checkpoint keeps of its training
    sequence (its meta.json hash, its own provenance, the train/validation frames).
    """
    import hashlib

    if not isinstance(checkpoint_data, dict):
        return None
    sha = hashlib.sha256((seq.path / "meta.json").read_bytes()).hexdigest()
    train = checkpoint_data.get("train_frames")
    if checkpoint_data.get("meta_sha256") == sha:
        return f"it was trained on this very sequence (training frames {train}); score it with --split test for held-out frames"
    theirs = checkpoint_data.get("provenance") or {}
    ours = seq.provenance or {}
    if theirs.get("source") == ours.get("source") == "trackcmp.simulate" and theirs.get("scenario") == ours.get("scenario") \
            and theirs.get("seed") == ours.get("seed"):
        return (f"it was trained on the same simulated scenario and seed ({ours.get('scenario')}, seed {ours.get('seed')}), "
                "whose frames overlap these; simulate another seed for held-out data")
    return None


def probe(tracker, geometry: GridGeometry) -> None:
    """Run one shown and one blanked step on an empty grid, so an incompatible tracker (for example a
    checkpoint trained on another grid size) is found before the evaluation starts."""
    import numpy as np

    tracker.reset(geometry)
    tracker.step(np.zeros((2,) + geometry.shape, np.uint8), np.zeros(3))
    tracker.step(None, np.zeros(3))


def build_trackers(specs: list[str] | None, geometry: GridGeometry, *, skip_incompatible: bool, frame_rate_hz: float | None = None,
                   sequence: Sequence | None = None, bf16: str = "off") -> tuple[dict, dict, list[str]]:
    """Trackers by spec (or every available one when ``specs`` is None), their info, and notes.

    With ``skip_incompatible`` a tracker that fails to build or to run on this grid is left out
    and the reason recorded in the notes; otherwise the first failure is raised.
    """
    trackers, info, notes = {}, {}, []
    if specs is None:
        entries, notes = available_trackers()
        todo = [e.name for e in entries]
    else:
        todo = list(specs)
    for spec in todo:
        try:
            name, tr, meta = build_tracker(spec, geometry, frame_rate_hz, bf16=bf16)
        except (TrackerUnavailable, FileNotFoundError) as e:
            if not skip_incompatible:
                raise
            notes.append(f"tracker {spec!r} left out: {e}")
            continue
        except Exception as e:  # a bad argument, config or checkpoint
            if not skip_incompatible:
                raise ValueError(f"tracker {spec!r} could not be built: {type(e).__name__}: {e}") from e
            notes.append(f"tracker {spec!r} left out: it could not be built ({type(e).__name__}: {e})")
            continue
        try:
            probe(tr, geometry)
        except Exception as e:  # e.g. a checkpoint trained on another grid
            if not skip_incompatible:
                raise ValueError(f"tracker {spec!r} cannot run on this sequence's grid ({geometry.describe()}): {e}") from e
            notes.append(f"tracker {spec!r} left out: it cannot run on this grid ({type(e).__name__}: {e})")
            continue
        ckpt = getattr(tr, "checkpoint_info", None)
        if isinstance(ckpt, dict):  # a learned tracker: keep what it was trained on, for provenance
            meta["checkpoint"] = _json_safe({k: ckpt.get(k) for k in ("architecture", "stm", "step", "data", "code")})
            summary = getattr(tr, "training_summary", None)
            if isinstance(summary, dict):  # how much it was trained and whether its run converged, for the report
                meta["training"] = _json_safe(summary)
            if sequence is not None:
                overlap = training_overlap(ckpt.get("data"), sequence)
                if overlap:
                    notes.append(f"tracker {name!r}: {overlap}")
        if name in trackers:
            raise ValueError(f"two trackers are named {name!r}; give each a distinct spec")
        trackers[name] = tr
        info[name] = meta
    return trackers, info, notes


def precision_note(info: dict) -> str | None:
    """Which precision the learned trackers run in, and why (None without learned trackers)."""
    learned = sorted(n for n, m in info.items() if "precision" in m)
    if not learned:
        return None
    from deeptracking.accel import precision_line

    in_bf16 = [n for n in learned if info[n]["precision"] == "bf16"]
    return precision_line(bool(in_bf16), "cpu", what="the learned trackers (" + ", ".join(in_bf16 or learned) + ") run")


def evaluate_to_file(
    sequence_path,
    specs: list[str] | None,
    out,
    config: EvaluationConfig,
    *,
    progress: bool = True,
    skip_incompatible: bool = False,
    notes: list[str] | None = None,
    extra: dict | None = None,
    egomotion_file=None,
    amend=None,
) -> tuple[Path, dict]:
    """Open the sequence, build the trackers, evaluate them on the same windows, save atomically.

    egomotion_file: tell the trackers this egomotion (see :func:`load_egomotion`) instead of the sequence's.
    amend: called with the results (``extra`` merged in) before they are saved, to add what only the
    scores can tell (e.g. compare --train's warning that its model predicts nothing).
    """
    seq = Sequence(sequence_path)
    tracker_ego = load_egomotion(egomotion_file, seq.frames) if egomotion_file is not None else None
    trackers, info, build_notes = build_trackers(specs, seq.geometry, skip_incompatible=skip_incompatible, frame_rate_hz=seq.frame_rate_hz,
                                                 sequence=seq, bf16=config.bf16)
    all_notes = list(notes or []) + build_notes
    precision = precision_note(info)
    if precision:  # said at the start, and kept in the results
        all_notes.append(precision)
        if progress:
            print(precision, file=sys.stderr)
    if not trackers:
        raise ValueError("no tracker could be built" + (": " + "; ".join(all_notes) if all_notes else ""))
    if egomotion_file is not None:
        all_notes.append(f"the trackers were given the egomotion of {egomotion_file}, not the sequence's own; "
                         "masks and scores use the sequence's")
    results, examples = evaluate(seq, trackers, config, tracker_info=info, progress=progress, notes=all_notes,
                                 tracker_egomotion=tracker_ego)
    if egomotion_file is not None:
        results["protocol"]["tracker_egomotion"] = str(egomotion_file)
    odometry = odometry_section(seq, tracker_ego, source=str(egomotion_file) if egomotion_file is not None else None)
    if odometry is not None:
        results["odometry"] = odometry
    if extra:
        results.update(extra)
    if amend is not None:
        amend(results)
    path = save_results(out, results, examples)
    return path, results
