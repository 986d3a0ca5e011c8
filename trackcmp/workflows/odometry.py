"""``trackcmp odometry``'s files: a run's poses (KITTI, TUM), its SE(2) egomotion, its metrics (the
evaluation against the reference or the wheels, and the relations' scores) and its trajectory plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_text
from ..odometry import write_kitti, write_tum
from ..odometry.relations import relation_errors


def relation_scores(result, relations, tolerance_s: float) -> dict:
    """The run's errors on the relations (Kuemmerle et al. 2009), and the wheels' where the recording has
    them and the run did not use them alone; ValueError where the relations do not fit the run."""
    scores = {result.method: relation_errors(result.times_s, result.poses, relations, tolerance_s=tolerance_s)}
    if result.odometry is not None and result.method != "odometry" and not np.isnan(result.odometry).any():
        scores["wheel odometry"] = relation_errors(result.times_s, result.odometry, relations, tolerance_s=tolerance_s)
    return scores


def write_outputs(out: Path, source: Path, format: str, reader, config, result, relation_scores: dict | None = None) -> list[str]:
    """Write the poses, egomotion, metrics and trajectory plot into ``out``; returns the names written."""
    from ..odometry.evaluation import evaluate, plot_trajectories

    written = []
    if format in ("kitti", "both"):
        write_kitti(out / "poses_kitti.txt", result.poses)
        written.append("poses_kitti.txt")
    if format in ("tum", "both"):
        write_tum(out / "poses_tum.txt", result.poses, result.times_s)
        written.append("poses_tum.txt")
    from ..odometry.quality import assess, frame_quality

    inliers, bad = frame_quality(result)
    with atomic_path(out / "quality.txt") as tmp:
        np.savetxt(tmp, np.column_stack([result.times_s, result.valid.astype(int), inliers, bad.astype(int),
                                         [s.get("source_points", 0) for s in result.frame_stats] if len(result.frame_stats) == len(result) else np.zeros(len(result))]),
                   fmt="%.9f %d %.4f %d %d",
                   header="time_s valid inlier_fraction bad source_points  # per-frame registration quality (trackcmp.odometry.quality)")
    written.append("quality.txt")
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
        "still_check": result.still.to_dict() if result.still is not None else None,
    }
    # Only a reference is "the truth"; the wheels are another estimate, compared as such.
    # Where the recording has reference poses the comparison is always made: on the frames that have one.
    against = None
    has = (lambda P: ~np.isnan(P).reshape(len(P), -1).any(axis=1)) if len(result) else None
    if result.reference is not None and has(result.reference).sum() > 1:
        against = ("reference", result.reference, has(result.reference))
    elif result.odometry is not None and result.method != "odometry" and has(result.odometry).sum() > 1:
        against = ("wheel odometry", result.odometry, has(result.odometry))
    if against is not None:
        name, P, keep = against
        metrics["evaluation"] = {"against": name, "frames_compared": int(keep.sum()),
                                 **evaluate(P[keep], result.poses[keep], result.valid[keep])}
        plot_trajectories(out / "trajectory.png", result.poses[keep], P[keep], title=str(source.name), labels=(result.method, name))
    else:
        plot_trajectories(out / "trajectory.png", result.poses, title=str(source.name), labels=(result.method, ""))
    metrics["quality"] = assess(result, metrics.get("evaluation")).to_dict()
    if relation_scores is not None:
        metrics["relations"] = relation_scores
    write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=float))
    return written


def write_run(out: Path, source: Path, format: str, reader, config, result, relation_scores: dict | None = None) -> dict:
    """Write a run's files into ``out`` (built aside and moved in only when complete, the files of an
    earlier run that this one does not write removed); its metrics as written."""
    from ..outputs import ODOMETRY, remove_stale, staged_files

    # The files an earlier run wrote: its own record (older runs kept none: then all of odometry's names).
    previous = json.loads((out / "metrics.json").read_text()).get("files", ODOMETRY.files) if ODOMETRY.recognise(out) else []
    with staged_files(out) as stage:  # built aside, moved into --out only when complete
        written = write_outputs(stage, source, format, reader, config, result, relation_scores)
    remove_stale(out, previous, written, ODOMETRY)  # e.g. poses_tum.txt of an earlier --format both
    return json.loads((out / "metrics.json").read_text())


def run_lines(metrics: dict, result, out: Path) -> list[str]:
    """What ``trackcmp odometry`` says of a run: frames, method and rate, the marked frames, the
    evaluation against the reference (or the wheels) and the relations' scores."""
    from ..odometry.relations import format_relation_errors

    lines = [f"{len(result)} frames by {result.method} at {result.rate_hz:.1f} Hz (registration alone {result.register_rate_hz:.1f} Hz) -> {out}"]
    if result.still is not None and result.still.still:
        lines.append(result.still.describe())
    if result.failures:
        lines.append(f"{len(result.failures)} frames are marked (first: frame {result.failures[0][0]}: {result.failures[0][1]})")
    if "evaluation" in metrics:
        ev = metrics["evaluation"]
        part = f" (on the {ev['frames_compared']} of {len(result)} frames that have one)" if ev.get("frames_compared", len(result)) < len(result) else ""
        lines.append(f"vs {ev['against']}{part}: relative translation {ev['relative_translation_pct']:.2f} %, rotation "
                     f"{ev['relative_rotation_deg_per_m']:.4f} deg/m, ATE {ev['ate_m']:.3f} m, drift {ev['drift_pct']:.2f} % "
                     f"(planar {ev['planar_drift_pct']:.2f} %) of {ev['reference_path_m']:.1f} m")
    q = metrics.get("quality")
    if q and q["unreliable"]:
        from ..odometry.quality import warning

        lines.append(warning(q, len(result)) + " (per frame: quality.txt)")
    for label, r in metrics.get("relations", {}).items():
        lines.append(f"relations ({r['relations']} used, {r['unmatched']} unmatched):")
        lines.append(format_relation_errors(r, label))
    return lines


def estimate_and_write(source: Path, out: Path, config, *, egomotion: str = "auto", relations: Path | None = None,
                       relation_tolerance_s: float = 0.05, format: str = "both", topic: str | None = None,
                       odom_topic: str | None = None, carmen_log: str = "auto", max_frames: int | None = None,
                       keep_partial: bool = False, progress: bool = True):
    """``trackcmp odometry`` as a function: the egomotion of ``source`` by ``config``
    (:class:`trackcmp.odometry.OdometryConfig`), scored on ``relations`` where given, written to ``out``.
    Returns (the run, its metrics); raises :class:`UserError` where nothing could be written, OSError or
    ValueError for a bad recording."""
    from ..errors import UserError
    from ..odometry import run_odometry
    from ..odometry.relations import read_relations
    from ..readers import open_source

    rel = read_relations(relations) if relations is not None else None
    reader = open_source(source, topic=topic, max_frames=max_frames, max_range_m=config.max_range_m, odom_topic=odom_topic,
                         carmen_log=carmen_log)
    result = run_odometry(reader, config, progress=progress, egomotion=egomotion)
    if len(result) == 0:
        raise UserError(result.error or f"{source}: no frames")
    if result.source_damaged and not keep_partial:
        raise UserError(f"{result.error}; nothing written (--keep-partial keeps the {len(result)} frames before the damage)")
    try:  # scored before anything is written, so a bad relations file writes nothing
        scores = relation_scores(result, rel, relation_tolerance_s) if rel is not None else None
    except ValueError as e:
        raise UserError(f"{relations}: {e}") from None
    return result, write_run(out, source, format, reader, config, result, scores)
