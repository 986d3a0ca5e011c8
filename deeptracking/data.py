"""Where training windows come from: sequences, recordings and streamed varied worlds, mixed by weight.

A training run reads its data through one :class:`TrainingData`:

* :class:`SequenceSource`: one sequence (``trackcmp simulate`` or ``trackcmp grids`` output, so a
  real recording too), split by time into a training part and a validation part that never overlap
  (:func:`split_by_time`).
* :class:`WorldStream`: varied worlds (:mod:`trackcmp.simulate.worlds`), generated while training.
  Windows come from a pool of ``pool`` live worlds, each used for ``uses_per_world`` windows and then
  replaced by a fresh one, so that a batch holds windows of ``pool`` different worlds and a new world
  arrives every ``pool * uses_per_world / batch`` steps (``uses_per_world=1``: every window its own
  world).  Training worlds come only from the training seed range; validation uses the first
  ``val_worlds`` worlds of the validation range, never trained on.

Several sources are mixed by weight: each window of a batch picks its source at random with
probability proportional to the weights.  Every choice is a pure function of (seed, step), so the
batches of step k are the same in a fresh run, a resumed run and on any machine: resuming needs no
sampler state, and a prefetch thread can build batches ahead of the optimiser.

Windows are addressed by integer keys ``item << KEY_BITS | frame``: a source's frame, or a world's
frame, behind one :class:`WindowView` that looks like a :class:`~trackcmp.sequence.Sequence` to
:func:`deeptracking.batches.make_batch` (``.geometry`` and ``.window(key, length)``).

:class:`Prefetcher` builds the batches of the coming steps in a background thread (numpy, the
simulator and torch's tensor copies release the interpreter often enough for this to overlap the
optimiser's step on CPU and GPU alike); ``workers`` > 0 also generates upcoming worlds in worker
processes.
"""

from __future__ import annotations

import hashlib
import json
import queue
import threading
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trackcmp.geometry import GridGeometry
from trackcmp.sequence import Sequence, SequenceFormatError, Window
from trackcmp.validate import check_grid_values

KEY_BITS = 40  # frames per item: up to 2**40 (keys are Python ints: no upper limit on items)
SUB_BITS = 32  # an item is (source << SUB_BITS) | the source's own item (a world of a stream)


def make_key(item: int, frame: int) -> int:
    return (int(item) << KEY_BITS) | int(frame)


def split_key(key: int) -> tuple[int, int]:
    key = int(key)
    return key >> KEY_BITS, key & ((1 << KEY_BITS) - 1)


# ------------------------------------------------------------------------------------------------
# Splitting a sequence by time


def is_moving(seq: Sequence) -> bool:
    """Whether the sensor moves, by the evaluator's rule (:attr:`trackcmp.sequence.Sequence.sensor_moves`),
    so that a sequence is trained on the schedule it will be scored on."""
    return seq.sensor_moves


@dataclass
class Split:
    """Frame ranges [start, stop) of the training and validation parts."""

    train: tuple[int, int]
    val: tuple[int, int]

    def to_dict(self) -> dict:
        return {"train_frames": list(self.train), "val_frames": list(self.val)}


def split_by_time(frames: int, seq_len: int, val_fraction: float) -> Split:
    """Contiguous, non-overlapping train (first) and validation (last) frame ranges."""
    n_val = int(round(frames * val_fraction))
    n_train = frames - n_val
    if n_train < seq_len or n_val < seq_len:
        raise ValueError(
            f"a sequence of {frames} frames is too short: the training ({n_train}) and validation ({n_val}) parts "
            f"each need at least seq_len = {seq_len} frames; use a longer sequence, a shorter --seq-len or another --val-fraction"
        )
    return Split((0, n_train), (n_train, frames))


def validation_starts(split: Split, seq_len: int, n: int) -> list[int]:
    """Up to n evenly spaced, non-overlapping window starts in the validation part."""
    lo, hi = split.val
    fit = (hi - lo) // seq_len
    k = min(n, fit)
    slots = np.linspace(0, fit - 1, k).round().astype(int) if k > 1 else np.array([0])
    return [lo + int(s) * seq_len for s in np.unique(slots)]


# ------------------------------------------------------------------------------------------------
# Sources


class SequenceSource:
    """One sequence, split by time: training frames ``split.train``, validation frames ``split.val``."""

    kind = "sequence"

    def __init__(self, path, weight: float = 1.0):
        self.path = Path(path)
        self.seq = Sequence(self.path)
        check_grid_values(self.seq.grids, str(self.seq.path))  # as the evaluator does: a grid of 2s or 255s is not a 0/1 grid
        self.weight = float(weight)
        self.geometry: GridGeometry = self.seq.geometry
        self.split = None  # set by prepare()

    def prepare(self, seq_len: int, val_fraction: float) -> None:
        try:
            self.split = split_by_time(self.seq.frames, seq_len, val_fraction)
        except ValueError as e:
            raise ValueError(f"{self.path}: {e}") from None

    @property
    def moving(self) -> bool:
        return is_moving(self.seq)

    def train_window(self, rng: np.random.Generator, window_number: int, seq_len: int) -> tuple[int, int]:
        lo, hi = self.split.train
        return 0, int(rng.integers(lo, hi - seq_len + 1))

    def window(self, sub: int, frame: int, length: int) -> Window:
        return self.seq.window(frame, length)

    def val_windows(self, seq_len: int, n: int) -> list[tuple[int, int]]:
        return [(0, s) for s in validation_starts(self.split, seq_len, n)]

    def provenance(self) -> dict:
        meta = (self.path / "meta.json").read_bytes()
        return {
            "kind": self.kind, "sequence": str(self.path.resolve()), "weight": self.weight,
            "meta_sha256": hashlib.sha256(meta).hexdigest(), "frames": self.seq.frames,
            "frame_rate_hz": self.seq.frame_rate_hz, "provenance": self.seq.provenance, "moving": self.moving,
            **(self.split.to_dict() if self.split else {}),
        }

    def fingerprint(self) -> str:
        return self.provenance()["meta_sha256"]


@dataclass
class WorldStreamConfig:
    """A stream of varied worlds (:mod:`trackcmp.simulate.worlds`).

    world_frames: frames simulated per world (after its warm-up); a window starts anywhere in them.
    pool / uses_per_world: see the module docstring.  val_worlds: validation worlds (the first of the
    validation seed range); each gives ``val_windows_per_world`` windows.  seed: the stream's seed
    (the run's seed when None).  cache_worlds: generated worlds kept in memory (the live pool, the next
    one being generated, the validation worlds).  workers: processes generating worlds ahead (0: the
    prefetch thread generates them).  ranges: the distributions training worlds are drawn from
    (:class:`trackcmp.simulate.world_spec.WorldRanges`; None: its defaults), for example worlds shaped like
    the user's own sensor and street, or busier traffic.  val_ranges: those of the validation worlds
    (None: the same as ``ranges``), so that a run can train on one distribution and be chosen on another.
    """

    world_frames: int = 120
    pool: int = 4
    uses_per_world: int = 4
    val_worlds: int = 16
    val_windows_per_world: int = 1
    seed: int | None = None
    cache_worlds: int = 12
    workers: int = 0
    weight: float = 1.0
    ranges: object = None  # trackcmp.simulate.world_spec.WorldRanges (None: its defaults)
    val_ranges: object = None  # the validation worlds' (None: as ranges)
    kind: str = "static"  # "static": varied static-laser worlds (101 x 101); "driving": varied drives (91 x 91)

    def validate(self, seq_len: int) -> "WorldStreamConfig":
        if self.world_frames < seq_len:
            raise ValueError(f"world_frames ({self.world_frames}) must be at least the window length seq_len ({seq_len})")
        for name in ("pool", "uses_per_world", "val_worlds", "val_windows_per_world", "cache_worlds"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"worlds: {name} must be at least 1; got {getattr(self, name)}")
        if self.kind not in ("static", "driving"):
            raise ValueError(f"worlds: kind must be static or driving; got {self.kind!r}")
        if self.workers < 0:
            raise ValueError(f"worlds: workers must be >= 0; got {self.workers}")
        if self.kind == "driving" and (self.ranges is not None or self.val_ranges is not None):
            raise ValueError("worlds: world ranges shape the static-laser worlds only; the driving worlds take none")
        return self


def world_arrays(seed: int, frames: int, ranges=None, kind: str = "static") -> tuple[np.ndarray, np.ndarray]:
    """(grids (frames, 2, rows, cols) uint8, egomotion (frames, 3)) of world ``seed``: a varied static
    world, or (``kind="driving"``) a varied drive."""
    from trackcmp import se2
    from trackcmp.simulate import make_simulator
    from trackcmp.simulate.worlds import draw_driving, draw_world

    config = draw_driving(seed, frames=frames) if kind == "driving" else draw_world(seed, frames=frames, ranges=ranges)
    grids, poses = [], []
    for f in make_simulator(config).frames():
        grids.append(f.grid)
        poses.append(f.pose)
    return np.stack(grids), se2.egomotion_from_poses(np.asarray(poses))


class WorldStream:
    """Varied worlds generated on demand and cached (see :class:`WorldStreamConfig`).

    Items: ``2 * i`` is training world ``i`` of the stream, ``2 * i + 1`` validation world ``i``.
    """

    kind = "worlds"

    def __init__(self, config: WorldStreamConfig, run_seed: int):
        from trackcmp.simulate import DrivingConfig
        from trackcmp.simulate.world_spec import FRAME_RATE_HZ

        self.config = config
        self.seed = int(run_seed if config.seed is None else config.seed)
        self.weight = float(config.weight)
        driving = config.kind == "driving"
        self.geometry = GridGeometry.moving_default() if driving else GridGeometry.static_default()
        self.moving = driving
        self.frame_rate_hz = DrivingConfig().frame_rate_hz if driving else FRAME_RATE_HZ
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self._pool = ProcessPoolExecutor(config.workers) if config.workers > 0 else None
        self._futures: dict[int, object] = {}
        self.generated = 0
        self.generation_s = 0.0

    def prepare(self, seq_len: int, val_fraction: float) -> None:
        self.config.validate(seq_len)
        self.seq_len = seq_len

    def world_seed_of(self, sub: int) -> int:
        from trackcmp.simulate.worlds import training_world_seed, world_seed

        i = sub // 2
        return world_seed("val", i) if sub % 2 else training_world_seed(self.seed, i)

    def ranges_of(self, sub: int):
        """The WorldRanges item ``sub`` is drawn from (None: the defaults)."""
        c = self.config
        return (c.ranges if c.val_ranges is None else c.val_ranges) if sub % 2 else c.ranges

    def train_window(self, rng: np.random.Generator, window_number: int, seq_len: int) -> tuple[int, int]:
        c = self.config
        block = window_number // (c.pool * c.uses_per_world)
        world = block * c.pool + window_number % c.pool
        if self._pool is not None:  # start the next block's worlds in the workers
            for w in range((block + 1) * c.pool, (block + 2) * c.pool):
                self._submit(2 * w)
        return 2 * world, int(rng.integers(0, c.world_frames - seq_len + 1))

    def _submit(self, sub: int) -> None:
        with self._lock:
            if sub in self._cache or sub in self._futures:
                return
            self._futures[sub] = self._pool.submit(world_arrays, self.world_seed_of(sub), self.config.world_frames,
                                                 self.ranges_of(sub), self.config.kind)

    def _arrays(self, sub: int) -> tuple[np.ndarray, np.ndarray]:
        import time

        with self._lock:
            if sub in self._cache:
                self._cache.move_to_end(sub)
                return self._cache[sub]
            fut = self._futures.pop(sub, None)
        t = time.perf_counter()
        arrays = fut.result() if fut is not None else world_arrays(self.world_seed_of(sub), self.config.world_frames,
                                                                   self.ranges_of(sub), self.config.kind)
        with self._lock:
            self.generated += 1
            self.generation_s += time.perf_counter() - t
            self._cache[sub] = arrays
            keep = self.config.cache_worlds + self.config.val_worlds
            while len(self._cache) > keep:
                old = next(k for k in self._cache if k % 2 == 0)  # evict the oldest training world
                del self._cache[old]
        return arrays

    def window(self, sub: int, frame: int, length: int) -> Window:
        grids, ego = self._arrays(sub)
        if frame < 0 or frame + length > len(grids):
            raise IndexError(f"window {frame}..{frame + length - 1} lies outside world frames 0..{len(grids) - 1}")
        ego = ego[frame: frame + length].copy()  # ego[0] is T_{start,start-1}, as Sequence.window gives it
        return Window(start=frame, grids=grids[frame: frame + length], times=np.arange(frame, frame + length) / self.frame_rate_hz,
                      poses=np.zeros((length, 3)), egomotion=ego)

    def val_windows(self, seq_len: int, n: int) -> list[tuple[int, int]]:
        c = self.config
        out = []
        span = c.world_frames - seq_len
        for i in range(c.val_worlds):
            for k in range(c.val_windows_per_world):
                start = 0 if c.val_windows_per_world == 1 else int(round(k * span / (c.val_windows_per_world - 1)))
                out.append((2 * i + 1, start))
        return out

    def provenance(self) -> dict:
        from trackcmp.simulate.world_spec import WorldRanges
        from trackcmp.simulate.worlds import SEED_RANGES

        skip = ("workers", "cache_worlds", "ranges", "val_ranges")
        out = {
            "kind": self.kind, "weight": self.weight, "stream_seed": self.seed,
            "config": {k: v for k, v in self.config.__dict__.items() if k not in skip},
            "ranges": (self.config.ranges or WorldRanges()).model_dump(mode="json"), "seed_ranges": SEED_RANGES,
            "frame_rate_hz": self.frame_rate_hz, "moving": self.moving,
        }
        if self.config.val_ranges is not None:  # only then: the runs before val_ranges existed keep their fingerprint
            out["val_ranges"] = self.config.val_ranges.model_dump(mode="json")
        return out

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.provenance(), sort_keys=True).encode()).hexdigest()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


# ------------------------------------------------------------------------------------------------
# The mixture


class WindowView:
    """Train or validation windows of a :class:`TrainingData` behind a Sequence-like interface."""

    def __init__(self, data: "TrainingData"):
        self.data = data
        self.geometry = data.geometry

    def window(self, key: int, length: int) -> Window:
        item, frame = split_key(key)
        return self.data.sources[item >> SUB_BITS].window(item & ((1 << SUB_BITS) - 1), frame, length)


def expand_paths(paths) -> list[Path]:
    """Sequences named by ``paths``: each a sequence, or a folder holding ``*.tcseq`` sequences."""
    out = []
    for p in paths:
        p = Path(p)
        if (p / "meta.json").is_file() or p.suffix == ".tcseq":
            out.append(p)
        elif p.is_dir():
            found = sorted(q for q in p.iterdir() if (q / "meta.json").is_file())
            if not found:
                raise ValueError(f"{p}: a folder with no trackcmp sequences (*.tcseq) in it")
            out.extend(found)
        else:
            raise FileNotFoundError(f"{p}: no such sequence or folder")
    return out


@dataclass
class TrainingData:
    """The sources of a run, mixed by weight (see the module docstring)."""

    sources: list
    seed: int
    geometry: GridGeometry = field(init=False)

    def __post_init__(self):
        if not self.sources:
            raise ValueError("no training data: give at least one sequence, recording folder or --worlds")
        geoms = {s.geometry for s in self.sources}
        if len(geoms) > 1:
            names = "; ".join(f"{getattr(s, 'path', 'worlds')}: {s.geometry.rows} x {s.geometry.cols} at {s.geometry.resolution_m} m"
                              for s in self.sources)
            raise ValueError(f"the training sources have different grids ({names}); train on one grid at a time")
        self.geometry = self.sources[0].geometry
        motion = {bool(s.moving) for s in self.sources}
        if len(motion) > 1:
            raise ValueError("the training sources mix a moving and a static sensor; train them separately")
        self.moving = motion.pop()
        w = np.array([s.weight for s in self.sources], float)
        if np.any(w <= 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"source weights must be positive numbers; got {w.tolist()}")
        self.probabilities = w / w.sum()
        self.train_view = WindowView(self)
        self.val_view = self.train_view

    def prepare(self, seq_len: int, val_fraction: float) -> None:
        for s in self.sources:
            s.prepare(seq_len, val_fraction)

    def starts_for_step(self, step: int, batch: int, seq_len: int) -> list[int]:
        """Keys of the ``batch`` training windows of optimiser step ``step`` (0-based): a pure function
        of (seed, step)."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(step), 0xDA7A]))
        keys = []
        for b in range(batch):
            k = int(rng.choice(len(self.sources), p=self.probabilities)) if len(self.sources) > 1 else 0
            sub, frame = self.sources[k].train_window(rng, step * batch + b, seq_len)
            keys.append(make_key((k << SUB_BITS) | sub, frame))
        return keys

    def val_starts(self, seq_len: int, n: int) -> list[int]:
        """Validation window keys: ``n`` spread over the sources (a world stream gives its own count)."""
        per = max(1, n // len(self.sources))
        out = []
        for k, s in enumerate(self.sources):
            out += [make_key((k << SUB_BITS) | sub, frame) for sub, frame in s.val_windows(seq_len, per)]
        return out

    def provenance(self) -> dict:
        parts = [s.provenance() for s in self.sources]
        d = {"sources": parts, "moving": self.moving, "fingerprint": self.fingerprint()}
        if len(self.sources) == 1 and self.sources[0].kind == "sequence":
            d.update(parts[0])  # single-sequence runs keep their flat provenance (sequence, meta_sha256, split)
        return d

    def fingerprint(self) -> str:
        parts = [f"{s.kind}:{s.weight}:{s.fingerprint()}" for s in self.sources]
        return hashlib.sha256("|".join(parts).encode()).hexdigest()

    def matches(self, saved_sources) -> bool:
        """True when a checkpoint's saved source provenance describes these sources.  Fields added to
        the provenance since are filled with the defaults that older runs had (a world stream's
        ``kind`` was always "static" before driving worlds existed), so those runs still resume."""
        if not isinstance(saved_sources, list) or len(saved_sources) != len(self.sources):
            return False
        for s, old in zip(self.sources, saved_sources):
            old = json.loads(json.dumps(old, default=str))
            if isinstance(old, dict) and old.get("kind") == "worlds" and isinstance(old.get("config"), dict):
                old["config"].setdefault("kind", "static")
            now = json.loads(json.dumps(s.provenance(), default=str))
            if json.dumps(old, sort_keys=True) != json.dumps(now, sort_keys=True):
                return False
        return True

    def describe(self) -> str:
        out = []
        for s in self.sources:
            out.append(f"{s.path}" if s.kind == "sequence" else f"varied worlds (stream seed {s.seed})")
            if len(self.sources) > 1:
                out[-1] += f" x{s.weight:g}"
        return ", ".join(out)

    def stats(self) -> dict:
        return {s.kind: {"worlds_generated": s.generated, "generation_s": round(s.generation_s, 2)}
                for s in self.sources if s.kind == "worlds"}

    def close(self) -> None:
        for s in self.sources:
            if hasattr(s, "close"):
                s.close()


def open_training_data(data, seed: int) -> TrainingData:
    """A :class:`TrainingData` from what ``train()`` was given.

    data: a path (sequence, or a folder of sequences), a list of paths or ``(path, weight)`` pairs,
    a :class:`WorldStreamConfig` (or one inside the list), or a TrainingData as is.
    """
    if isinstance(data, TrainingData):
        return data
    items = data if isinstance(data, (list, tuple)) else [data]
    sources = []
    for item in items:
        if isinstance(item, WorldStreamConfig):
            sources.append(WorldStream(item, seed))
            continue
        path, weight = (item if isinstance(item, tuple) else (item, 1.0))
        for p in expand_paths([path]):
            try:
                sources.append(SequenceSource(p, weight))
            except SequenceFormatError as e:
                raise SequenceFormatError(f"{p}: {e}") from None
    return TrainingData(sources, seed)


# ------------------------------------------------------------------------------------------------
# Prefetching


class Prefetcher:
    """Builds ``make(step)`` for steps ``first, first + 1, ...`` (below ``stop``) in a background
    thread, ``depth`` ahead; :meth:`get` returns them in order and re-raises the thread's errors."""

    _DONE = object()

    def __init__(self, make, first: int, stop: int, depth: int = 2):
        self._make = make
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, depth))
        self._stop = threading.Event()
        self._next = first
        self._thread = threading.Thread(target=self._run, args=(first, stop), daemon=True, name="trackcmp-prefetch")
        self._thread.start()

    def _run(self, first: int, stop: int) -> None:
        try:
            for step in range(first, stop):
                item = (step, self._make(step), None)
                while not self._stop.is_set():
                    try:
                        self._queue.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except BaseException as e:  # handed to the consumer
            self._queue.put((None, None, e))

    def get(self):
        step, item, err = self._queue.get()
        if err is not None:
            raise err
        if step != self._next:
            raise RuntimeError(f"prefetch out of order: expected step {self._next}, got {step}")
        self._next += 1
        return item

    def close(self) -> None:
        self._stop.set()
        try:
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        self._thread.join(timeout=5)
