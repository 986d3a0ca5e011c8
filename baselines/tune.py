"""Tuning the Kalman baseline's parameters on the *training* split of a sequence, never its test split.

A small random search (seeded, reproducible): trial 0 is the given config, trials 1.. draw the
parameters below from their ranges; each trial is scored by the shared evaluator on the training
frames' windows (shown, then blanked frames), by the mean F1 over the blanked frames of one
``objective`` (:data:`OBJECTIVES`).  The default, ``headline``, is what the evaluator leads with: the
moving-object F1 where the truth knows the objects' velocities, else the dynamic cells, else all
visible cells (against the observation: the paper's self-supervised score, all a real recording
without truth offers).  ``moving`` / ``dynamic`` / ``visible`` name one target (window-mean F1, as the
reports give it); ``observed`` and ``truth`` are the older pooled scores (:func:`baselines.run.occupancy_f1`:
the observation's visible cells, or the full-footprint truth, which on the simulator also counts
building interiors no sensor ever sees).  Optionally MOTA is added where ground-truth objects exist.  The best config is
returned (and can be written as JSON for ``trackcmp track --config``); the caller then reports it
on the test split.

    trackcmp track RUN.tcseq --tune --trials 30 --save-config best.json

or from Python::

    from baselines.tune import tune
    best, trials = tune(Sequence("run.tcseq"), trials=30)
"""

from __future__ import annotations

import numpy as np

from trackcmp.errors import BadField
from trackcmp.evaluation import EvaluationConfig, evaluate
from trackcmp.evaluation.results import TARGET_TITLES, headline_target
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


#: What a trial can be scored by: the evaluator's headline or one of its targets (window-mean F1), or the
#: older pooled scores against the observation or the full-footprint truth.
OBJECTIVES = ("headline", "moving", "dynamic", "visible", "observed", "truth")


def evaluator_objective(seq: Sequence, name: str, tracker, split: str, train_fraction: float, shown: int, blanked: int,
                        objective: str = "headline", max_windows: int | None = None) -> tuple[float, dict]:
    """Mean over blanked frames 1..``blanked`` of the window-mean F1 on one evaluator target, and its parts
    (the target scored, F1 at +1 and at +``blanked``): ``objective`` is ``headline`` (the target the
    evaluator leads with on this sequence) or a target name.  The objective of every classical tuner."""
    if objective not in ("headline", "moving", "dynamic", "visible"):
        raise BadField("objective", f"must be headline, moving, dynamic or visible here; got {objective!r}")
    ev = EvaluationConfig(shown=shown, hidden=blanked, split=split, test_fraction=1.0 - train_fraction, bootstrap=0,
                          examples=0, max_windows=max_windows)
    results, _ = evaluate(seq, {name: tracker}, ev, progress=False)
    target = headline_target(results) if objective == "headline" else objective
    metrics = results["trackers"][name]["metrics"]
    if target not in metrics:
        why = {"moving": "no object velocities in its truth", "dynamic": "no static structure to tell dynamic cells by"}
        raise ValueError(f"{seq.path} gives no {TARGET_TITLES[target]} score ({why.get(target, 'no such target')}): "
                         f"tune by another objective ({', '.join(OBJECTIVES)})")
    m = metrics[target]
    by_h = dict(zip(m["horizon"], m["f1_mean"]))
    f1 = np.array([by_h[h] for h in range(1, blanked + 1)], float)
    value = float(np.nanmean(f1)) if np.isfinite(f1).any() else float("nan")
    parts = {"target": target, "mean_blanked_f1": value, "f1_+1": float(f1[0]), f"f1_+{blanked}": float(f1[-1])}
    return (value if np.isfinite(value) else -np.inf), parts


def score(
    seq: Sequence, config: TrackerConfig, train_fraction: float, shown: int, blanked: int, mota_weight: float,
    objective: str = "headline", split: str = "train",
) -> tuple[float, dict]:
    """Objective (higher is better) of one config on ``split`` (train, or all for validation worlds), and its parts."""
    if objective not in OBJECTIVES:
        raise BadField("objective", f"must be one of {', '.join(OBJECTIVES)}; got {objective!r}")
    if split not in ("train", "all"):
        raise ValueError(f"tune on the train split (or on validation worlds, all), never on {split!r}")
    tracker = KalmanOccupancyTracker(config)
    if objective in ("observed", "truth"):
        occ = occupancy_f1(seq, {"kalman": tracker}, split, train_fraction, shown, blanked)["kalman"]
        if f"f1_vs_{objective}" not in occ:
            raise ValueError(f"{seq.path} has no unoccluded truth to tune against")
        f1 = occ[f"f1_vs_{objective}"]
        parts = {"target": objective, "mean_blanked_f1": float(np.nanmean(f1)) if len(f1) else float("nan")}
    else:
        _, parts = evaluator_objective(seq, "kalman", tracker, split, train_fraction, shown, blanked, objective)
    value = parts["mean_blanked_f1"]
    if mota_weight > 0 and seq.has_objects:
        start, stop = split_range(seq.frames, split, train_fraction)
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
    objective: str = "headline",
    space: dict = SEARCH_SPACE,
    progress=None,
    split: str = "train",
) -> tuple[TrackerConfig, list[dict]]:
    """Random search on ``split`` (the training split, or ``all`` of a validation sequence); returns (best
    config, all trials best-first)."""
    if trials < 1:
        raise BadField("trials", f"must be at least 1; got {trials}")
    if split not in ("train", "all"):
        raise ValueError(f"tune on the train split (or on validation worlds, all), never on {split!r}: a tuned score reported as unseen")
    start, stop = split_range(seq.frames, split, train_fraction)
    if stop - start < shown + blanked:
        raise ValueError(f"the {split} split ({stop - start} frames) is shorter than one shown+blanked cycle ({shown + blanked})")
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
        value, parts = score(seq, cfg, train_fraction, shown, blanked, mota_weight, objective, split)
        results.append({"trial": k, "objective": value, **parts, "params": params, "config": cfg})
        if progress:
            progress(k, value, parts)
    results.sort(key=lambda r: -r["objective"])
    return results[0]["config"], results



def trial_line(k: int, value: float, parts: dict) -> str:
    """One trial of a search, as every tuner prints it."""
    return f"trial {k:3d}: objective {value:.4f}  {parts}"


def search_parser(what: str):
    """The command line both tuners share (``python -m baselines.tune`` / ``baselines.tune_dogma``): the
    sequence, its split, the search's size and seed, the base config and where the best one goes."""
    import argparse

    ap = argparse.ArgumentParser(description=f"Random search of the {what}'s parameters on validation data or a training split.")
    ap.add_argument("sequence")
    ap.add_argument("--split", default="train", choices=("train", "all"), help="all: the whole sequence (validation worlds only)")
    ap.add_argument("--train-fraction", type=float, default=0.5)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None, help="base config JSON (trial 0)")
    ap.add_argument("--save-config", default=None)
    return ap


def print_trial(k: int, value: float, parts: dict) -> None:
    print(trial_line(k, value, parts), flush=True)


def report_search(best, results: list[dict], save_config: str | None, top: int = 0) -> None:
    """The best trial (and the ``top`` best), and the best config written to ``save_config`` where given."""
    print(f"best trial {results[0]['trial']}: objective {results[0]['objective']:.4f} params {results[0]['params']}")
    for r in results[:top]:
        print(f"  trial {r['trial']:3d} {r['objective']:.4f} {r['params']}")
    if save_config:
        best.to_json(save_config)
        print(f"wrote {save_config}")


def main(argv=None) -> None:
    """``python -m baselines.tune VAL.tcseq --split all --trials 16 --save-config kalman.json``: the random search
    on validation worlds (whole) or a sequence's training split, as ``python -m baselines.tune_dogma`` for dogma."""
    ap = search_parser("Kalman baseline")
    ap.add_argument("--objective", default="headline", choices=OBJECTIVES)
    args = ap.parse_args(argv)
    base = TrackerConfig.from_json(args.config) if args.config else None
    best, results = tune(Sequence(args.sequence), base, args.trials, args.seed, args.train_fraction, objective=args.objective,
                         split=args.split, progress=print_trial)
    report_search(best, results, args.save_config)

if __name__ == "__main__":
    main()
