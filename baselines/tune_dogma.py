"""Tuning the dynamic occupancy grid (:mod:`baselines.dogma`) on a sequence's training split or on validation worlds.

A small seeded random search, as :mod:`baselines.tune` does for the Kalman baseline: trial 0 is the
given config, trials 1.. draw the parameters of :data:`SEARCH_SPACE`; each trial is scored by the
shared evaluator on the windows of one split (shown, then blanked frames), by the mean over the
blanked horizons of the window-mean F1 on one target (:func:`baselines.tune.evaluator_objective`):
by default the evaluator's headline (the moving-object F1 where the truth knows velocities, else
the dynamic cells: visible cells off the static structure), or ``moving``, ``dynamic`` or ``visible``.  Never pass the test split here: ``trackcmp track SEQ --tune --tracker dogma`` tunes on the
training split and reports on the test split; validation worlds (``trackcmp simulate worlds --split
val``) can be tuned on whole (``split="all"``)::

    python -m baselines.tune_dogma VAL.tcseq --split all --trials 20 --save-config dogma.json
"""

from __future__ import annotations

import numpy as np

from trackcmp.errors import BadField
from trackcmp.sequence import Sequence

from .dogma import DogmaConfig, DogmaTracker
from .tune import evaluator_objective, print_trial, report_search, sample, search_parser

# name -> (kind, low, high) as baselines.tune.sample draws them
SEARCH_SPACE: dict[str, tuple] = {
    "occupied_mass": ("uniform", 0.6, 0.95),
    "free_mass": ("uniform", 0.2, 0.9),
    "process_noise_accel": ("log", 0.3, 6.0),
    "birth_speed_std_mps": ("log", 0.8, 5.0),
    "static_transfer_s": ("log", 0.1, 2.0),
    "static_mahalanobis": ("log", 0.2, 4.0),
    "static_speed_mps": ("uniform", 0.1, 0.6),
    "free_half_life_s": ("log", 0.2, 5.0),
    "survival_half_life_s": ("log", 1.0, 30.0),
    "coast_object_mass": ("uniform", 0.1, 0.6),
    "unknown_occupancy": ("uniform", 0.0, 0.45),
    "birth_static_fraction": ("uniform", 0.0, 0.6),
    "combination": ("choice", ["dempster", "hit"]),
}

TARGETS = ("headline", "moving", "dynamic", "visible")


def config_for(seq: Sequence, config: DogmaConfig | None) -> DogmaConfig:
    """The config with the sequence's frame period, and egomotion required if the sensor moves."""
    base = config or DogmaConfig()
    moving = bool(np.any(np.abs(np.asarray(seq.egomotion[1:])) > 1e-9)) if seq.frames > 1 else False
    return base.model_copy(update={"frame_period_s": 1.0 / seq.frame_rate_hz, "require_egomotion": moving or base.require_egomotion})


def score(seq: Sequence, config: DogmaConfig, split: str = "train", train_fraction: float = 0.5, shown: int = 10,
          blanked: int = 10, target: str = "headline", max_windows: int | None = None) -> tuple[float, dict]:
    """Objective (higher is better) of one config on one split, and its parts (the target, F1 at +1 and +blanked)."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}; got {target!r}")
    return evaluator_objective(seq, "dogma", DogmaTracker(config), split, train_fraction, shown, blanked, target, max_windows)


def tune(
    seq: Sequence,
    base: DogmaConfig | None = None,
    trials: int = 20,
    seed: int = 0,
    split: str = "train",
    train_fraction: float = 0.5,
    shown: int = 10,
    blanked: int = 10,
    target: str = "headline",
    max_windows: int | None = None,
    space: dict = SEARCH_SPACE,
    progress=None,
) -> tuple[DogmaConfig, list[dict]]:
    """Random search on ``split`` (``train`` or, for validation data, ``all``); returns (best config, all trials best-first)."""
    if trials < 1:
        raise BadField("trials", f"must be at least 1; got {trials}")
    if split == "test":
        raise ValueError("tuning on the test split would report a tuned score as unseen: tune on train (or on validation worlds, all)")
    base = config_for(seq, base)
    rng = np.random.default_rng(seed)
    results = []
    for k in range(trials):
        params = {} if k == 0 else sample(rng, space)
        cfg = DogmaConfig(**{**base.model_dump(), **params})
        value, parts = score(seq, cfg, split, train_fraction, shown, blanked, target, max_windows)
        results.append({"trial": k, "objective": value, **parts, "params": params, "config": cfg})
        if progress:
            progress(k, value, {**parts, "params": params})
    results.sort(key=lambda r: -r["objective"])
    return results[0]["config"], results


def main(argv=None) -> None:
    ap = search_parser("dogma tracker")
    ap.add_argument("--target", default="headline", choices=TARGETS)
    ap.add_argument("--max-windows", type=int, default=None)
    ap.add_argument("--particles", type=int, default=None, help="particle count of every trial (default: the config's)")
    args = ap.parse_args(argv)
    seq = Sequence(args.sequence)
    base = DogmaConfig.from_json(args.config) if args.config else DogmaConfig()
    if args.particles:
        base = base.model_copy(update={"particles": args.particles})
    best, results = tune(seq, base, args.trials, args.seed, args.split, args.train_fraction, target=args.target,
                         max_windows=args.max_windows, progress=print_trial)
    report_search(best, results, args.save_config, top=5)

if __name__ == "__main__":
    main()
