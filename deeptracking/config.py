"""What a training run depends on: :class:`TrainConfig` (saved in every checkpoint) and the
shown / blanked schedule it trains on (:func:`resolve_schedule`: by default the one the evaluator
scores, by the sensor's motion)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from trackcmp.errors import BadField

from .crops import DEFAULT_MARGIN, check_croppable
from .data import is_moving
from .models import get_spec

STATIC_SCHEDULE = (10, 10)  # shown, hidden: static sensor at 8 Hz
MOVING_SCHEDULE = (5, 5)  # moving sensor at 10 Hz


@dataclass
class TrainConfig:
    """Everything a training run depends on (saved in every checkpoint).

    shown / hidden: frames shown then blanked, repeated over each window (None: 10 / 10 for a
        static sensor, 5 / 5 for a moving one).
    lr: learning rate (None: 1e-3 for Adam, 1e-2 for Adagrad as in the original).
    grad_clip: maximum global gradient norm (0 for none).
    predictable_mask: "auto" (on with the STM), "on" or "off".
    predictable_space: "visible" (cells visible in the last shown frame) or "grid" (its whole grid).
    val_every / checkpoint_every: in optimiser steps.
    threads: torch CPU threads (None: torch's default).
    bf16: bf16 convolutions; the training forward also keeps inputs and state in bf16 (float32
        master weights, float32 loss); validation runs as the filter does.  On hardware without
        native bf16 (no AMX / AVX512-BF16) the run uses float32 and says so
        (:func:`deeptracking.accel.resolve_bf16`).
    fused: train ConvGRU models through :mod:`deeptracking.fused` (hand-written backward, the same
        numbers as autograd; in bf16 one node per frame on channels-last maps with fused C kernels,
        the fastest bf16 path, 2026-12-25, issue 41); False: the reference autograd path; None
        (the default): fused where bf16 is on and ``compile`` is off, else the reference path
        (:attr:`use_fused`).
    compile: train through the model's step compiled by ``torch.compile``
        (:mod:`deeptracking.accel`: the elementwise work of forward and backward fused; ~20 s to
        compile; falls back to the eager step with a message where compilation fails).
    crop / crop_margin: train on random crop x crop windows (cells) of the grid, scoring only cells
        at least crop_margin inside an edge that is not the grid's (:mod:`deeptracking.crops`);
        None: the full grid.  Not for the bias-map architectures or the STM.
    dynamic_weight: loss weight of the occupied cells off the window's own static structure (cells
        occupied in at least STATIC_HIT_FRACTION of the window's frames that see them), relative to 1
        for every other cell: the moving objects the evaluator's headline scores, which walls and free
        space otherwise outnumber a hundredfold (:func:`.batches.dynamic_cells`; self-supervised, no labels).
        1: off, the plain masked BCE.  Validation F1 is scored unweighted either way.  Static sensors
        only (the structure is found in the grid's frame).
    f1_weight: weight of a soft-F1 term added to the BCE, ``f1_weight x (1 - soft F1)`` of each
        window's blanked frames on their scored cells (soft F1 = 2 sum(p y) / (sum(p) + sum(y)), the
        Dice loss of Milletari et al., V-Net, 2016): the BCE asks for calibrated probabilities, so a
        moving object whose place grows uncertain through the blanks is spread out under the
        evaluator's 0.5 threshold and lost, where the F1 term rewards committing to it.  0: off.
        The BCE's per-cell gradient is 1 / (frames x cells), the F1 term's about 1 / (occupied scored
        cells): 0.01-0.05 makes them comparable on 101 x 101 static worlds.
    f1_cells: the cells the F1 term scores: ``visible`` (every scored cell, the evaluator's all-visible
        score) or ``dynamic`` (those off the window's own static structure, :func:`.batches.static_structure`:
        what moves, the evaluator's headline; a static sensor's only).
    f1_pool: how the F1 term pools the blanked frames: ``window`` (one soft F1 over all of a window's
        blanked frames) or ``frame`` (the mean of each blanked frame's own soft F1, as the evaluator
        scores each horizon).  Per frame, a late frame's false positive costs in proportion to that
        frame's low F1, so the term presses harder to commit far ahead, where a window's pooled F1 is
        set by its confident early frames.
    prior_init: a fresh run (neither resumed nor ``--init``) starts its decoder's bias at the logit of
        the occupied share of the scored cells in its first batch, so that the output starts at the
        occupancy prior instead of 0.5 (:func:`.loss.init_output_prior`; self-supervised, from training
        data only).  Without it the decoder bias, moving by about the learning rate a step, is the slow
        way to the prior; the fast one is to saturate the last hidden layer into a constant, where the
        gradients vanish: on varied worlds (2-3 % of visible cells occupied) five of the seven
        architectures predicted that constant for 250+ steps (benchmarks/RESULTS.md).  The usual
        prior initialisation for rare positives (Lin et al., "Focal loss", ICCV 2017, section 4.1).
    """

    arch: str = "gru3dilconvbias_48"
    stm: bool = False
    seq_len: int = 40
    shown: int | None = None
    hidden: int | None = None
    batch: int = 4
    steps: int = 1000
    lr: float | None = None
    optimizer: str = "adam"
    grad_clip: float = 1.0
    val_fraction: float = 0.2
    val_every: int = 50
    val_windows: int = 16
    checkpoint_every: int = 50
    seed: int = 0
    device: str = "auto"
    bf16: bool | str = False
    loss_on_shown: bool = True
    predictable_mask: str = "auto"
    predictable_space: str = "visible"
    threads: int | None = None
    progress: bool = True
    fused: bool | None = None
    compile: bool = False
    crop: int | None = None
    crop_margin: int = DEFAULT_MARGIN
    time_budget_s: float | None = None  # stop cleanly (checkpointed) before this many seconds of this invocation
    prefetch: int = 2  # batches built ahead by the prefetch thread
    dynamic_weight: float = 1.0
    f1_weight: float = 0.0
    f1_cells: str = "visible"
    f1_pool: str = "window"
    prior_init: bool = True

    @property
    def use_fused(self) -> bool:
        """Whether the run steps through :mod:`deeptracking.fused` (``fused``, or by default where bf16 is on)."""
        bf16 = self.bf16 is True or self.bf16 == "on"  # "auto" is resolved by the run first (train(), _Ranks.start)
        return bool(self.fused) if self.fused is not None else bool(bf16 and not self.compile)

    def validate(self) -> "TrainConfig":
        """This config, or :class:`~trackcmp.errors.BadField` naming the field of a bad value (the
        command line names its option instead)."""
        try:
            get_spec(self.arch)
        except ValueError as e:
            raise BadField("arch", f": {e}") from None
        if self.optimizer not in ("adam", "adagrad"):
            raise BadField("optimizer", f"must be 'adam' or 'adagrad'; got {self.optimizer!r}")
        for name in ("seq_len", "batch", "steps", "val_every", "checkpoint_every", "val_windows"):
            if int(getattr(self, name)) < 1:
                raise BadField(name, f"must be at least 1; got {getattr(self, name)}")
        if not (0.0 < self.val_fraction < 1.0):
            raise BadField("val_fraction", f"must lie strictly between 0 and 1; got {self.val_fraction}")
        if self.lr is not None and not (self.lr > 0 and math.isfinite(self.lr)):
            raise BadField("lr", f"must be a positive number; got {self.lr}")
        if self.bf16 not in (True, False, "auto", "on", "off"):
            raise BadField("bf16", f"must be auto, on or off; got {self.bf16!r}")
        if self.grad_clip < 0:
            raise BadField("grad_clip", f"must be >= 0; got {self.grad_clip}")
        if self.predictable_mask not in ("auto", "on", "off"):
            raise BadField("predictable_mask", f"must be auto, on or off; got {self.predictable_mask!r}")
        if self.predictable_space not in ("visible", "grid"):
            raise BadField("predictable_space", f"must be visible or grid; got {self.predictable_space!r}")
        if self.device not in ("auto", "cpu", "cuda") and not self.device.startswith("cuda:"):
            raise BadField("device", f"must be auto, cpu or cuda; got {self.device!r}")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise BadField("time_budget_s", f"must be a positive number of seconds; got {self.time_budget_s}")
        if (self.shown is None) != (self.hidden is None):
            raise BadField(("shown", "hidden"), "go together: give both, or neither (for the defaults)")
        if self.shown is not None and (self.shown < 1 or self.hidden < 1):
            raise BadField(("shown", "hidden"), f"must be at least 1 frame; got {self.shown} / {self.hidden}")
        if self.crop is not None:
            check_croppable(get_spec(self.arch), None, int(self.crop), int(self.crop_margin), self.stm)
        if self.fused and self.compile:
            raise BadField(("fused", "compile"), "exclude each other: choose one")
        if not (self.dynamic_weight > 0 and math.isfinite(self.dynamic_weight)):
            raise BadField("dynamic_weight", f"must be a positive number; got {self.dynamic_weight}")
        if not (self.f1_weight >= 0 and math.isfinite(self.f1_weight)):
            raise BadField("f1_weight", f"must be a number >= 0; got {self.f1_weight}")
        if self.f1_cells not in ("visible", "dynamic"):
            raise BadField("f1_cells", f"must be visible or dynamic; got {self.f1_cells!r}")
        if self.f1_pool not in ("window", "frame"):
            raise BadField("f1_pool", f"must be window or frame; got {self.f1_pool!r}")
        return self

    @property
    def learning_rate(self) -> float:
        return self.lr if self.lr is not None else (1e-3 if self.optimizer == "adam" else 1e-2)

    @property
    def use_predictable_mask(self) -> bool:
        return self.predictable_mask == "on" or (self.predictable_mask == "auto" and self.stm)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        d = {"prior_init": False, **d}  # a run saved before prior_init existed started from the plain initialisation
        return cls(**{k: v for k, v in d.items() if k in known})


def resolve_schedule(cfg: TrainConfig, seq) -> tuple[int, int]:
    """(shown, hidden) of the config, or the default for the sensor's motion of ``seq`` (a Sequence, or
    anything with a ``moving`` flag such as :class:`deeptracking.data.TrainingData`)."""
    if cfg.shown is not None:
        return int(cfg.shown), int(cfg.hidden)
    moving = seq.moving if hasattr(seq, "moving") else is_moving(seq)
    return MOVING_SCHEDULE if moving else STATIC_SCHEDULE
