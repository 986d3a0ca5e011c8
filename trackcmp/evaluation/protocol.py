"""The evaluation protocol: which windows of a sequence are scored, how long they are shown and blanked.

A test window is ``shown`` consecutive frames fed to the tracker followed by ``hidden`` frames whose
input is blanked (``step(None, egomotion)``); the tracker's outputs on the blanked frames are its
predictions 1..hidden frames ahead.  The paper's defaults are 10 shown / 10 hidden at 8 Hz for a
static sensor (1.25 s) and 5 / 5 at 10 Hz for a moving one; trackcmp picks by whether the sensor
moves (:attr:`trackcmp.sequence.Sequence.sensor_moves`: ``"moving"`` in the sequence's sensor metadata, else
a pose more than half a cell from the first; the trainer uses the same rule).

The window list is computed once per evaluation from the sequence and this configuration alone,
so every tracker sees exactly the same windows.

Splits are by time: ``test`` keeps the last ``test_fraction`` of the frames, ``train`` the rest,
``all`` everything (the same boundary as the trainer's held-out part).  A window never straddles
the split boundary.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import BadField
from ..sequence import Sequence

SPLITS = ("all", "train", "test")
STATIC_DEFAULT = (10, 10)  # shown, hidden: the paper's static sensor at 8 Hz
MOVING_DEFAULT = (5, 5)  # the paper's moving vehicle at 10 Hz
#: An object at least this fast (m/s, ground speed in the world frame) is moving (``--moving-speed``).
DEFAULT_MOVING_SPEED_MPS = 0.5


@dataclass
class EvaluationConfig:
    """How to evaluate.  ``None`` means: choose from the sequence (see the module docstring).

    shown, hidden: frames per window fed to the tracker / blanked and predicted.
    stride: frames between the starts of consecutive windows (default shown + hidden: no overlap).
    split: ``all``, ``train`` or ``test`` (by time; the last ``test_fraction`` of the frames).
    threshold: probability at or above which a cell counts as predicted occupied.
    predictable_mask: ``auto`` (on for a moving sensor), ``on`` or ``off``: also restrict the
        self-supervised score of blanked frames to cells visible in the last shown frame.
    bootstrap: resamples of windows for the confidence interval; confidence: its level.
    seed: seeds the bootstrap (the only randomness of an evaluation).
    examples: how many windows keep their full predictions for qualitative figures.
    max_windows: evaluate at most this many windows, spread evenly (None: all).
    chunk_frames: frames read from disk at a time (windows of one chunk are shared by all trackers).
    batched: ``auto``, ``on`` or ``off``: run many windows per call through a tracker's
        ``predict_windows(grids, shown, egomotion)`` where it has one (it must give the numbers
        stepping would).  ``auto`` batches a tracker on an accelerator (its ``device`` is not the
        CPU) and steps one on the CPU: on the 2-core CPU, gru3dilconvbias_48 stepped at 59 ms per
        frame against 69 ms batched at load ~4 (the batch's maps fall out of cache), though
        batching won under heavy oversubscription (25-60 against 110-160 ms at load ~9).
    static_share: on data without the simulator's static map, a cell occupied in more than this share
        of the frames in which it is visible is static structure, left out of the headline
        ``dynamic`` score (:mod:`trackcmp.evaluation.background`); static_margin_cells: static
        structure is grown by this many cells first (range noise around walls).
    episode_near_m: a hidden object counts as still predicted ("near") in a frame when a cell predicted
        occupied lies within this many metres of one of its visible-surface cells (:mod:`.episodes`).
    moving_speed_mps: an object at least this fast (ground speed, m/s) is *moving*: its cells are the
        positives of the ``moving`` score, and the footprints of slower objects are left out of it.
    bf16: the learned trackers' precision: ``auto`` (bf16 where the hardware computes it natively,
        as the commands default to), ``on`` or ``off`` (float32); each tracker's info records the one it ran in.
    """

    shown: int | None = None
    hidden: int | None = None
    stride: int | None = None
    split: str = "all"
    test_fraction: float = 0.2
    threshold: float = 0.5
    predictable_mask: str = "auto"
    bootstrap: int = 1000
    confidence: float = 0.95
    seed: int = 0
    examples: int = 3
    max_windows: int | None = None
    chunk_frames: int = 2048
    batched: str = "auto"
    static_share: float = 0.5
    static_margin_cells: int = 1
    episode_near_m: float = 1.0
    moving_speed_mps: float = DEFAULT_MOVING_SPEED_MPS
    bf16: str = "off"

    def __post_init__(self):
        for name in ("shown", "hidden", "stride", "max_windows"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, (int, np.integer)) or v < 1):
                unit = "windows" if name == "max_windows" else "frames"
                raise BadField(name, f"must be a positive whole number of {unit}; got {v!r}")
        if self.split not in SPLITS:
            raise BadField("split", f"must be one of {SPLITS}; got {self.split!r}")
        if not (0.0 < self.test_fraction < 1.0):
            raise BadField("test_fraction", f"must lie strictly between 0 and 1; got {self.test_fraction}")
        if not (0.0 < self.threshold < 1.0):
            raise BadField("threshold", f"must lie strictly between 0 and 1; got {self.threshold}")
        if self.predictable_mask not in ("auto", "on", "off"):
            raise BadField("predictable_mask", f"must be auto, on or off; got {self.predictable_mask!r}")
        if self.bootstrap < 0:
            raise BadField("bootstrap", f"must be >= 0 resamples; got {self.bootstrap}")
        if not (0.0 < self.confidence < 1.0):
            raise BadField("confidence", f"must lie strictly between 0 and 1; got {self.confidence}")
        if self.examples < 0:
            raise BadField("examples", f"must be >= 0; got {self.examples}")
        if self.batched not in ("auto", "on", "off"):
            raise BadField("batched", f"must be auto, on or off; got {self.batched!r}")
        if self.bf16 not in ("auto", "on", "off"):
            raise BadField("bf16", f"must be auto, on or off; got {self.bf16!r}")
        if not (0.0 < self.static_share < 1.0):
            raise BadField("static_share", f"must lie strictly between 0 and 1; got {self.static_share}")
        if self.static_margin_cells < 0:
            raise BadField("static_margin_cells", f"must be >= 0; got {self.static_margin_cells}")
        if not (self.episode_near_m >= 0):
            raise BadField("episode_near_m", f"must be >= 0 metres; got {self.episode_near_m}")
        if not (np.isfinite(self.moving_speed_mps) and self.moving_speed_mps > 0):
            raise BadField("moving_speed_mps", f"must be a positive speed in m/s; got {self.moving_speed_mps}")
        if self.chunk_frames < 1:
            raise BadField("chunk_frames", f"must be >= 1; got {self.chunk_frames}")

    def to_dict(self) -> dict:
        return asdict(self)


def sensor_moves(seq: Sequence) -> bool:
    """Whether the sensor moves (:attr:`Sequence.sensor_moves`: the metadata's flag, else its poses
    leave the first one by more than half a cell): moving sensors get the moving defaults."""
    return seq.sensor_moves


def split_frames(frames: int, split: str, test_fraction: float) -> tuple[int, int]:
    """Frames ``[first, stop)`` of a split: test = the last ``round(frames * test_fraction)`` frames.

    This is the boundary :func:`deeptracking.data.split_by_time` draws between its training part
    and its held-out part (``val_fraction``), so ``--split test`` with the same fraction scores a
    learned tracker only on frames it was not trained on.  Frames are evenly timed, so the split
    is by time.
    """
    n_test = int(round(frames * test_fraction))
    if split == "all":
        return 0, frames
    return (frames - n_test, frames) if split == "test" else (0, frames - n_test)


@dataclass
class WindowPlan:
    """The resolved protocol of one evaluation: the same for every tracker."""

    shown: int
    hidden: int
    stride: int
    moving: bool
    predictable: bool
    split: str
    split_frames: tuple[int, int]
    starts: np.ndarray = field(repr=False)  # (windows,) first frame of each window

    @property
    def length(self) -> int:
        return self.shown + self.hidden

    @property
    def horizons(self) -> np.ndarray:
        """Label of each step: shown frames -shown+1..0 (0 = last shown), blanked 1..hidden."""
        return np.arange(self.length) - (self.shown - 1)

    @property
    def blanked(self) -> np.ndarray:
        return self.horizons >= 1

    def to_dict(self) -> dict:
        return {
            "shown": self.shown,
            "hidden": self.hidden,
            "stride": self.stride,
            "moving_sensor": self.moving,
            "predictable_mask": self.predictable,
            "split": self.split,
            "split_frames": list(self.split_frames),
            "windows": int(len(self.starts)),
            "starts": self.starts.tolist(),
        }


def plan_windows(seq: Sequence, config: EvaluationConfig) -> WindowPlan:
    """Resolve the defaults against the sequence and list the windows; errors name what is short."""
    moving = sensor_moves(seq)
    d_shown, d_hidden = MOVING_DEFAULT if moving else STATIC_DEFAULT
    shown = config.shown or d_shown
    hidden = config.hidden or d_hidden
    stride = config.stride or (shown + hidden)
    length = shown + hidden
    first, stop = split_frames(seq.frames, config.split, config.test_fraction)
    available = stop - first
    if available < length:
        where = "" if config.split == "all" else f" in the {config.split!r} split (frames {first}..{stop - 1})"
        raise ValueError(
            f"{seq.path}: {available} frames{where} are too few for one window of {shown} shown + "
            f"{hidden} blanked = {length} frames"
        )
    starts = np.arange(first, stop - length + 1, stride, dtype=np.int64)
    if config.max_windows is not None and len(starts) > config.max_windows:
        pick = np.unique(np.linspace(0, len(starts) - 1, config.max_windows).round().astype(np.int64))
        starts = starts[pick]
    predictable = {"auto": moving, "on": True, "off": False}[config.predictable_mask]
    return WindowPlan(shown, hidden, stride, moving, predictable, config.split, (first, stop), starts)
