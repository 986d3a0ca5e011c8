"""Tuning the Kalman baseline's parameters on the *training* split of a sequence, never its test split.

A small random search (seeded, reproducible): trial 0 is the given config, trials 1.. draw the
parameters below from their ranges; each trial is scored by the shared evaluator on the training
frames' windows (shown, then blanked frames; :func:`baselines.run.occupancy_f1`), by the mean
occupancy F1 over the blanked frames, by default against the real observation of each blanked frame
on its visible cells (the paper's self-supervised score; ``against="truth"`` scores against the
unoccluded truth instead, which on the simulator also counts building interiors no sensor ever sees).
Optionally MOTA is added to the objective where ground-truth objects exist.  The best config is
returned (and can be written as JSON for ``trackcmp track --config``); the caller then reports it
on the test split.

    trackcmp track RUN.tcseq --tune --trials 30 --save-config best.json

or from Python::

    from baselines.tune import tune
    best, trials = tune(Sequence("run.tcseq"), trials=30)
"""

from __future__ import annotations

import numpy as np

from trackcmp.sequence import Sequence

from .config import TrackerConfig
from .run import config_for, mot_of_run, occupancy_f1, run_tracker, split_range
from .tracker import KalmanOccupancyTracker

# name -> (kind, low, high) ; "log" draws log-uniformly, "int" uniformly among integers, "choice" from a list
SEARCH_SPACE: dict[str, tuple] = {
    "process_noise_accel": ("log", 0.2, 6.0),
    "measurement_noise_m": ("log", 0.05, 0.5),
    "cluster_distance_m": ("uniform", 0.25, 1.2),
    "gate_probability": ("choice", [0.99, 0.999, 0.9999]),
    "min_hits": ("int", 1, 3),
    "max_age": ("int", 1, 8),
    "spread_scale": ("uniform", 0.0, 1.2),
    "background_hit_fraction": ("uniform", 0.6, 0.95),
    "background_min_observations": ("uniform", 2.0, 8.0),
    "initial_speed_std": ("log", 0.5, 5.0),
}


# Entries in metres that are really about cells: the ranges above are for 0.2 m cells and scale with the grid's.
CELL_SCALED = ("measurement_noise_m", "cluster_distance_m")


def space_for_resolution(space: dict, resolution_m: float) -> dict:
    """The search space with its cell-scaled ranges (:data:`CELL_SCALED`) scaled from 0.2 m cells to ``resolution_m``."""
    k = resolution_m / TrackerConfig.TUNED_RESOLUTION_M
    return {n: ((spec[0], spec[1] * k, spec[2] * k) if n in CELL_SCALED and spec[0] in ("log", "uniform") else spec) for n, spec in space.items()}


def sample(rng: np.random.Generator, space: dict = SEARCH_SPACE) -> dict:
    out = {}
    for name, spec in space.items():
        kind = spec[0]
        if kind == "log":
            out[name] = float(np.exp(rng.uniform(np.log(spec[1]), np.log(spec[2]))))
        elif kind == "uniform":
            out[name] = float(rng.uniform(spec[1], spec[2]))
        elif kind == "int":
            out[name] = int(rng.integers(spec[1], spec[2] + 1))
        elif kind == "choice":
            out[name] = spec[1][int(rng.integers(len(spec[1])))]
        else:
            raise ValueError(f"unknown search kind {kind!r} for {name}")
    return out


def score(
    seq: Sequence, config: TrackerConfig, train_fraction: float, shown: int, blanked: int, mota_weight: float, against: str = "observed"
) -> tuple[float, dict]:
    """Objective (higher is better) of one config on the training split, and its parts."""
    if against not in ("observed", "truth"):
        raise ValueError(f"against must be 'observed' or 'truth'; got {against!r}")
    occ = occupancy_f1(seq, {"kalman": KalmanOccupancyTracker(config)}, "train", train_fraction, shown, blanked)["kalman"]
    if f"f1_vs_{against}" not in occ:
        raise ValueError(f"{seq.path} has no unoccluded truth to tune against")
    f1 = occ[f"f1_vs_{against}"]
    parts = {"mean_blanked_f1": float(np.nanmean(f1)) if len(f1) else float("nan"), "f1_against": against}
    value = parts["mean_blanked_f1"]
    if mota_weight > 0 and seq.has_objects:
        start, stop = split_range(seq.frames, "train", train_fraction)
        shown_run = run_tracker(seq, KalmanOccupancyTracker(config), start, stop)
        m = mot_of_run(seq, shown_run)
        parts["mota"] = m["mota"]
        value = value + mota_weight * (m["mota"] if np.isfinite(m["mota"]) else -1.0)
    return (value if np.isfinite(value) else -np.inf), parts


def tune(
    seq: Sequence,
    base: TrackerConfig | None = None,
    trials: int = 20,
    seed: int = 0,
    train_fraction: float = 0.5,
    shown: int = 10,
    blanked: int = 10,
    mota_weight: float = 0.0,
    against: str = "observed",
    space: dict = SEARCH_SPACE,
    progress=None,
) -> tuple[TrackerConfig, list[dict]]:
    """Random search on the training split; returns (best config, all trials best-first)."""
    if trials < 1:
        raise ValueError(f"trials must be at least 1; got {trials}")
    start, stop = split_range(seq.frames, "train", train_fraction)
    if stop - start < shown + blanked:
        raise ValueError(f"the training split ({stop - start} frames) is shorter than one shown+blanked cycle ({shown + blanked})")
    base = config_for(seq, base)
    space = space_for_resolution(space, seq.geometry.resolution_m)
    rng = np.random.default_rng(seed)
    results = []
    for k in range(trials):
        params = {} if k == 0 else sample(rng, space)
        try:
            cfg = TrackerConfig(**{**base.model_dump(), **params})
        except ValueError:  # e.g. a max_age above max_coast_frames: not a valid point, skip it
            continue
        value, parts = score(seq, cfg, train_fraction, shown, blanked, mota_weight, against)
        results.append({"trial": k, "objective": value, **parts, "params": params, "config": cfg})
        if progress:
            progress(k, value, parts)
    results.sort(key=lambda r: -r["objective"])
    return results[0]["config"], results
