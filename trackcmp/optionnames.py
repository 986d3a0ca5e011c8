"""Which command-line option sets each config field, command by command.

The typed configs (:class:`deeptracking.config.TrainConfig`, :class:`trackcmp.evaluation.EvaluationConfig`,
:class:`trackcmp.gridding.GridConfig`, :class:`trackcmp.odometry.OdometryConfig`, ...) refuse a bad value
with a :class:`trackcmp.errors.BadField` that names the field (``shown``), as a library user sets it.
A command that fills a config from its options reports that error with :func:`trackcmp.errors.fail`
and its key here (``fail(e, "train")``), and the one line names the option the user typed instead
(``trackcmp: error: --shown and --hidden must be at least 1 frame; got 0 / 10``).

The same field may be set by differently named options in different commands (``compare --train``
sets TrainConfig's ``steps`` with ``--train-steps``; its own ``--seed`` seeds the simulation, not the
training), hence one table per command.  A field missing from a command's table keeps its own name
(no option of that command sets it).  tests/test_option_errors.py checks every option named here
against the command's own options.
"""

from __future__ import annotations


def _dashed(*fields: str) -> dict[str, str]:
    """Fields set by the option of the same name: ``seq_len`` by ``--seq-len``."""
    return {f: "--" + f.replace("_", "-") for f in fields}


_TRAIN_SAME = _dashed("arch", "stm", "seq_len", "shown", "hidden", "batch", "steps", "lr", "optimizer", "grad_clip",
                      "val_fraction", "val_every", "checkpoint_every", "seed", "device", "bf16", "crop", "crop_margin",
                      "fused", "predictable_mask", "predictable_space", "threads", "prefetch", "dynamic_weight",
                      "f1_weight", "f1_cells", "f1_pool", "prior_init")
_ODOMETRY = {"deskew": "--deskew", "min_z_m": "--min-z", "max_elevation_deg": "--max-elevation",
             "voxel_size_m": "--voxel-size", "on_failure": "--on-failure"}

#: By command (as typed after ``trackcmp``, and ``compare --train``): config field -> option.
OPTIONS: dict[str, dict[str, str]] = {
    # TrainConfig
    "train": {**_TRAIN_SAME, "time_budget_s": "--time-budget", "compile": "--compile"},
    # EvaluationConfig (its bootstrap seed is not compare's --seed, which seeds the simulation)
    "compare": _dashed("shown", "hidden", "split", "max_windows", "bootstrap", "bf16"),
    # TrainConfig of compare's --train-* options, on the evaluation's --shown / --hidden
    "compare --train": {**_dashed("arch", "seq_len", "batch", "shown", "hidden"), "steps": "--train-steps",
                        "seed": "--train-seed", "lr": "--train-lr", "dynamic_weight": "--train-dynamic-weight",
                        "f1_weight": "--train-f1-weight", "f1_cells": "--train-f1-cells", "f1_pool": "--train-f1-pool",
                        "val_every": "--train-val-every", "time_budget_s": "--time-budget", "bf16": "--bf16"},
    # EvaluationConfig
    "evaluate": {**_dashed("shown", "hidden", "stride", "split", "test_fraction", "threshold", "bootstrap", "seed",
                           "examples", "max_windows", "batched", "static_share", "bf16"),
                 "predictable_mask": "--predictable", "moving_speed_mps": "--moving-speed"},
    # GridConfig and OdometryConfig
    "grids": {"extent_m": "--extent", "resolution_m": "--resolution", "sensor_height_m": "--sensor-height",
              "band_m": "--band", "cloud_max_range_m": "--max-range", "egomotion": "--egomotion", "noise_xy_m": "--noise-xy",
              "noise_yaw_rad": "--noise-yaw", "noise_seed": "--seed", "store_raw": "--raw", **_ODOMETRY},
    # OdometryConfig
    "odometry": {**_ODOMETRY, "max_range_m": "--max-range", "min_range_m": "--min-range", "max_speed_mps": "--max-speed",
                 "max_yaw_rate_rad_s": "--max-yaw-rate"},
    # IntersectionConfig / DrivingConfig and their NoiseConfig (pydantic: the fields of its errors' locations)
    "simulate intersection": {"frames": "--frames", "seed": "--seed", "range_noise_m": "--range-noise", "dropout": "--dropout",
                              "pedestrian_rate_hz": "--pedestrian-rate", "car_rate_hz": "--car-rate"},
    "simulate driving": {"frames": "--frames", "seed": "--seed", "range_noise_m": "--range-noise", "dropout": "--dropout",
                         "rings": "--rings", "azimuths": "--azimuths", "mean_speed_mps": "--speed", "vehicles": "--vehicles",
                         "pedestrians": "--pedestrians"},
    # DetectorNoise
    "simulate detections": {"seed": "--seed", "view": "--view", "position_std_m": "--position-std",
                            "detect_probability": "--detect-probability", "false_positives_per_frame": "--false-positives"},
    # the baselines' run and search settings (baselines.run, baselines.tune, baselines.mot.KittiRules)
    "track": {**_dashed("split", "train_fraction", "trials", "objective", "seed", "match", "min_iou"), "max_distance_m": "--max-distance"},
}


def option_of(command: str, field: str) -> str:
    """The option of ``command`` (a key of :data:`OPTIONS`) that sets ``field``; the field itself where none does."""
    return OPTIONS[command].get(field, field)
