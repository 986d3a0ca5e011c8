"""Checkpoints of learned trackers: atomic saves, exact resume, metadata, clear errors.

A checkpoint is one ``torch.save`` file holding a dict:

* ``format`` / ``version``: :data:`FORMAT_NAME` and :data:`FORMAT_VERSION`;
* ``architecture`` (a name of :data:`deeptracking.models.ARCHITECTURES`), ``stm`` (bool),
  ``geometry`` (:meth:`GridGeometry.to_dict`), ``model`` (state dict);
* for resuming: ``optimizer`` (state dict), ``rng`` (torch CPU/CUDA and sampler generator states),
  ``step`` (optimiser steps done), ``history`` (metrics so far);
* ``config`` (the training config), ``data`` (provenance of the training sequence and the
  train/validation split), ``code`` (trackcmp version and git commit).

It is loaded with ``weights_only=True``: only tensors and plain Python values, never code.
Saves go to a temporary file in the same directory, are flushed to disk, then ``os.replace``d into
place, so an interruption never leaves a half-written checkpoint under the real name.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import torch

from trackcmp.errors import UserError
from trackcmp.geometry import GridGeometry

from .history import best_validation
from .models import ARCHITECTURES, build_model

FORMAT_NAME = "trackcmp-deeptracking-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(UserError):
    """A file that is not a usable DeepTracking checkpoint (corrupt, truncated, foreign, newer)."""


def code_version() -> dict:
    """trackcmp's version and, when the code lives in a git work tree, its commit."""
    import trackcmp

    info = {"trackcmp": getattr(trackcmp, "__version__", "unknown"), "torch": str(torch.__version__), "git_commit": None}
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            info["git_commit"] = out.stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=here, capture_output=True, text=True, timeout=5)
            info["git_dirty"] = bool(dirty.stdout.strip()) if dirty.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def save_checkpoint(path, payload: dict) -> Path:
    """Write ``payload`` (adding format and version) atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **payload}
    from trackcmp.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:  # a unique temporary name, fsynced, renamed in
        torch.save(data, fh)
    return path


def load_checkpoint(path, map_location="cpu") -> dict:
    """Read and check a checkpoint; raises :class:`CheckpointError` saying what is wrong with it."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (path / name).is_file():
                path = path / name
                break
        else:
            raise FileNotFoundError(f"{path}: no checkpoint (best.pt or last.pt) in this directory")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch.load fails on garbage in many ways (IndexError, KeyError, UnpicklingError, ...)
        # Not torch's own message: it advises weights_only=False, which would run a stranger's pickle.
        raise CheckpointError(f"{path} is not a readable checkpoint (corrupt, truncated or not a torch file; {type(e).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path} is not a DeepTracking checkpoint of trackcmp (format {found!r}, expected {FORMAT_NAME!r})")
    if data.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint version {data.get('version')!r}; this trackcmp reads version {FORMAT_VERSION}")
    for key in ("architecture", "stm", "geometry", "model"):
        if key not in data:
            raise CheckpointError(f"{path} lacks the field {key!r}")
    if data["architecture"] not in ARCHITECTURES:
        raise CheckpointError(f"{path}: unknown architecture {data['architecture']!r} (known: {', '.join(ARCHITECTURES)})")
    data["path"] = str(path)
    return data


def weights_mismatch(e: BaseException, limit: int = 400) -> str:
    """torch's several-line ``load_state_dict`` error (missing keys, unexpected keys, a size mismatch
    per tensor) as one line, cut at ``limit`` characters: a message, not a dump."""
    parts = [ln.strip().rstrip(".") for ln in str(e).splitlines() if ln.strip()]
    parts = [p for p in parts if not p.startswith("Error(s) in loading state_dict")] or parts
    text = "; ".join(parts)
    return text if len(text) <= limit else text[: limit - 3].rstrip() + "..."


def model_from_checkpoint(data: dict) -> tuple[torch.nn.Module, GridGeometry, bool]:
    """(model with the checkpoint's weights, its grid geometry, whether it uses the STM)."""
    geometry = GridGeometry.from_dict(data["geometry"])
    model = build_model(data["architecture"], geometry.shape)
    try:
        model.load_state_dict(data["model"])
    except (RuntimeError, KeyError) as e:
        raise CheckpointError(f"{data.get('path', 'checkpoint')}: weights do not fit architecture {data['architecture']!r}: "
                              f"{weights_mismatch(e)}") from None
    return model, geometry, bool(data["stm"])


def export_checkpoint(src, dst, run: dict | None = None) -> Path:
    """Write an inference-only copy of checkpoint ``src`` to ``dst`` (for shipping in the package).

    Keeps the weights and every piece of metadata (architecture, STM, geometry, config, data
    provenance, code version, history) but drops the optimiser and RNG states, which only resuming
    needs (they triple the size of an Adam-trained model).

    run: the verdict of the whole run the checkpoint came from (``RUN_DIR/convergence.json``: steps
    run, converged, gain, reason, frames seen), since a best checkpoint's own ``convergence`` is the
    verdict at its own step.  By default the ``convergence.json`` beside ``src`` is taken when it
    covers at least ``src``'s step.
    """
    import json

    data = load_checkpoint(src)
    keep = {k: v for k, v in data.items() if k not in ("format", "version", "optimizer", "rng", "recent_losses", "path")}
    keep["exported_from"] = {"path": str(data["path"]), "step": data.get("step")}
    if run is None:
        beside = Path(src).parent / "convergence.json"
        try:
            found = json.loads(beside.read_text())
        except (OSError, ValueError):
            found = None
        if isinstance(found, dict) and int(found.get("steps") or 0) >= int(data.get("step") or 0):
            run = found
    if run is not None:
        keep["run"] = {k: run.get(k) for k in ("steps", "converged", "gain", "reason", "frames_seen", "stopped") if k in run}
    return save_checkpoint(dst, keep)


def frames_seen(meta: dict) -> int | None:
    """Training frames behind a checkpoint's steps: its recorded ``frames_seen``, else steps x windows x
    frames per window from its config (checkpoints written before the count was kept); None if unknown."""
    frames = meta.get("frames_seen")
    cfg = meta.get("config") or {}
    if frames is None and meta.get("step") is not None and cfg.get("batch") and cfg.get("seq_len"):
        frames = int(meta["step"]) * int(cfg["batch"]) * int(cfg["seq_len"])
    return frames


def training_summary(meta: dict) -> dict:
    """How much a checkpoint was trained and whether its run converged, from its metadata (for reports).

    Returns ``architecture``, ``stm``, ``step`` (the model's optimiser steps), ``frames_seen`` (training
    frames behind those steps, this run only), ``init`` (the checkpoint it was fine-tuned from, with
    ``init_frames_seen`` where that is recorded, else None), ``run_steps`` (steps the whole run took;
    the model may be its best validation checkpoint from earlier), ``converged`` (the run's verdict,
    else the verdict at the model's own step; None where neither is recorded), ``convergence`` (the
    verdict's one line) and ``trained_on`` (a short description of the data).
    """
    step = meta.get("step")
    run = meta.get("run") or {}
    own = meta.get("convergence") or {}
    verdict = run if "converged" in run else own
    init = meta.get("init") or None
    data = meta.get("data") or {}
    names = []  # one sequence (a single-source run keeps it as the data dict itself) or several sources
    for src in data.get("sources") or ([data] if data.get("sequence") else []):
        if src.get("kind") == "worlds":
            names.append(f"varied {((src.get('config') or {}).get('kind') or 'static')} worlds")
            continue
        prov = src.get("provenance") if isinstance(src.get("provenance"), dict) else {}
        origin = prov["source"].get("path") if isinstance(prov.get("source"), dict) else None
        where = origin or src.get("sequence") or src.get("path")  # the recording it was gridded from, else the sequence
        names.append(Path(str(where)).name if where else (src.get("kind") or "?"))
    names = list(dict.fromkeys(names))
    trained_on = (", ".join(names) if len(names) <= 3 else f"{', '.join(names[:3])} and {len(names) - 3} more") or None
    return {
        "architecture": meta.get("architecture"),
        "stm": meta.get("stm"),
        "step": step,
        "frames_seen": frames_seen(meta),
        "init": Path(str(init["path"])).name if isinstance(init, dict) and init.get("path") else None,
        "init_frames_seen": init.get("frames_seen") if isinstance(init, dict) else None,
        "run_steps": run.get("steps", step),
        "converged": verdict.get("converged"),
        "convergence": verdict.get("reason"),
        "trained_on": trained_on,
    }


def describe_checkpoint(path_or_meta) -> str:
    """One line on a checkpoint (a path, or its loaded dict) for tracker listings: architecture, grid,
    data, training frames, verdict."""
    meta = path_or_meta if isinstance(path_or_meta, dict) else load_checkpoint(path_or_meta)
    t = training_summary(meta)
    g = GridGeometry.from_dict(meta["geometry"])
    frames = ("?" if t["frames_seen"] is None else f"{t['frames_seen']:,}") + " frames"
    if t["init"]:
        frames += f" (after {t['init_frames_seen']:,} of {t['init']})" if t["init_frames_seen"] else f" (fine-tuned from {t['init']})"
    verdict = {True: "converged", False: "not converged", None: "convergence not recorded"}[t["converged"]]
    return (f"{t['architecture']}{' + STM' if t['stm'] else ''} for {g.rows} x {g.cols} cells of {g.resolution_m:g} m; "
            f"trained on {t['trained_on'] or '?'}, {frames}, {verdict}")


def checkpoint_summary(path) -> str:
    """A few lines on a checkpoint for ``trackcmp info MODEL.pt``: what it is, its training and validation."""
    meta = load_checkpoint(path)
    t = training_summary(meta)
    lines = [f"{Path(path).name}: {describe_checkpoint(meta)}"]
    vals = [h for h in meta.get("history") or [] if "val_f1" in h]
    if vals:
        best = best_validation(vals) or vals[-1]  # training's rule for best.pt (all NaN: the last)
        lines.append(f"validation F1 (blanked frames, pooled / at the last): best {best['val_f1']:.3f} / "
                     f"{best.get('val_f1_last', float('nan')):.3f} at step {best['step']}, {len(vals)} validations")
    lines.append(f"step {t['step']} of a run of {t['run_steps']} steps; "
                 f"{t['convergence'] or 'no convergence verdict recorded'}")
    cfg = meta.get("config") or {}
    if cfg:
        lines.append("training: " + ", ".join(f"{k} {cfg[k]}" for k in ("batch", "seq_len", "lr", "optimizer") if k in cfg)
                     + (" (bf16)" if cfg.get("bf16") else ""))
    prior = meta.get("prior")
    if isinstance(prior, dict) and prior.get("occupied_share") is not None:
        lines.append(f"started at the occupancy prior: {100 * prior['occupied_share']:.2f} % of the first batch's scored cells "
                     f"occupied (decoder bias {prior['decoder_bias']:.2f})")
    code = meta.get("code") or {}
    if code:
        lines.append(f"code: trackcmp {code.get('trackcmp')}, torch {code.get('torch')}, commit {code.get('git_commit') or '?'}"
                     + (" (uncommitted changes)" if code.get("git_dirty") else ""))
    return "\n".join(lines)
