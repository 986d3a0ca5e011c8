"""Bounds on what a tracker could score on generated static worlds, from the simulator itself.

The evaluator scores a prediction against the sensor's next *observation* of each visible cell, and the
observation is noisy, so no tracker scores 1 however well it knows the world.  The simulator draws its
sensor noise from a random stream of its own (world and traffic have theirs), so a world can be run
again with the same traffic and fresh noise; over many such runs, the share of runs whose scan finds a
cell occupied, among those that see it, is the probability a predictor that knows the world's state
would give it.  :func:`bound_predictions` estimates it for four predictors that know ever less (the
clairvoyant, perfect constant-velocity tracking, frozen agents, the map alone), and
:class:`FrameLookupTracker` serves such precomputed predictions through the Tracker protocol, so that
the shared evaluator scores them beside real trackers.  ``benchmarks/bench_ceiling.py`` runs them on
the unseen test worlds.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np

from .sensor import apply_scan_noise
from .world import Shapes
from .world_simulator import WorldSimulator
from .world_spec import World


class FrameLookupTracker:
    """A tracker (the :mod:`trackcmp.tracker` protocol) that outputs a precomputed (frames, rows, cols)
    probability for the frame of the sequence it is at.

    The protocol does not say which frame of the sequence a window starts at, so the tracker finds it
    from the shown frames' content: the places of the sequence where the frames shown so far occur in
    that order.  A window whose shown frames occur at more than one place (a scene that did not change
    while shown) is refused at its first blanked frame rather than guessed.
    """

    def __init__(self, probabilities: np.ndarray, grids: np.ndarray, name: str = "clairvoyant"):
        if len(probabilities) != len(grids):
            raise ValueError(f"{len(probabilities)} predicted frames for a sequence of {len(grids)}")
        self.name = name
        self.probabilities = probabilities
        self._keys = [self._key(g) for g in grids]
        self._places: dict[bytes, list[int]] = {}
        for i, k in enumerate(self._keys):
            self._places.setdefault(k, []).append(i)
        self._candidates: list[int] | None = None
        self._offset = 0

    @staticmethod
    def _key(frame) -> bytes:
        return hashlib.blake2b(np.ascontiguousarray(frame, dtype=np.uint8).tobytes(), digest_size=16).digest()

    def reset(self, geometry) -> None:
        self._candidates, self._offset = None, 0

    def step(self, frame, egomotion=None) -> np.ndarray:
        if self._candidates is None:
            if frame is None:
                raise ValueError(f"{self.name}: the tracker must see a window's first frame to know where it is")
            self._candidates = list(self._places.get(self._key(frame), []))
        else:
            self._offset += 1
            if frame is not None:
                key, n = self._key(frame), len(self._keys)
                self._candidates = [c for c in self._candidates if c + self._offset < n and self._keys[c + self._offset] == key]
            elif len(self._candidates) > 1:
                raise ValueError(f"{self.name}: the shown frames occur at {len(self._candidates)} places of the sequence")
        if not self._candidates:
            raise ValueError(f"{self.name}: the shown frames are not frames of this sequence")
        return self.probabilities[self._candidates[0] + self._offset]


def bound_predictions(seq, draws: int, seed: int, shown: int, hidden: int, *, progress: bool = False) -> dict[str, np.ndarray]:
    """Per frame and cell, the probability that the observation finds the cell occupied given that it
    sees it, over ``draws`` fresh-noise runs of the worlds in ``seq`` (static worlds written by
    ``write_worlds_sequence`` or drives by ``write_driving_worlds_sequence``), for four predictors that
    know ever less:

    * ``clairvoyant``: the world as it is at that frame (static world and traffic);
    * ``perfect-cv``: the traffic as it was at the window's last shown frame, every agent moved on at its
      true velocity (a constant-velocity tracker with perfect detection and association, which sees
      no agent that arrives while the input is blanked); on a drive the sensor's own motion is known, as
      the egomotion is to every tracker;
    * ``perfect-frozen``: the same agents left where they were at the last shown frame;
    * ``clairvoyant-map``: the static world alone, no traffic.

    Windows of ``shown + hidden`` frames are taken to start at every multiple of that length within a
    world (the evaluator's plan for such sequences; the caller checks it against
    :func:`trackcmp.evaluation.protocol.plan_windows`).  Every run's truth is checked against the
    sequence's, i.e. that the noise stream left the world and the traffic as they were.
    """
    from tqdm import tqdm

    scenario, worlds = seq.provenance.get("scenario"), seq.provenance.get("worlds")
    if scenario not in ("worlds", "driving-worlds") or not worlds or seq.truth is None:
        raise ValueError("bounds need a sequence of generated worlds with truth (trackcmp simulate worlds, or "
                         "trackcmp.simulate.world_sequences.write_driving_worlds_sequence)")
    shape = (seq.frames,) + seq.geometry.shape
    occupied = {n: np.zeros(shape, np.uint16) for n in BOUNDS}
    visible = {n: np.zeros(shape, np.uint16) for n in BOUNDS}
    truth = seq.truth
    period, dt = shown + hidden, 1.0 / seq.frame_rate_hz
    runner = _world_runs if scenario == "worlds" else _drive_runs
    bar = tqdm(total=len(worlds) * draws, desc="noise re-draws", unit="run", disable=not progress, leave=False)
    for entry in worlds:
        lo, hi = entry["frames"]
        runs, fixed_map = runner(entry, draws, seed, shown, period, dt)
        if fixed_map is not None:  # a static sensor's map view, the same in every frame
            visible["clairvoyant-map"][lo:hi] += fixed_map[0]
            occupied["clairvoyant-map"][lo:hi] += fixed_map[1]
        for frames in runs:
            index = -1
            for index, f_truth, grids in frames:
                if not np.array_equal(f_truth, truth[lo + index]):
                    raise RuntimeError(f"world {entry['seed']}, frame {index}: a noise re-draw changed the truth")
                for n, g in grids.items():
                    visible[n][lo + index] += g[0] > 0
                    occupied[n][lo + index] += g[1] > 0
            if index != hi - lo - 1:
                raise RuntimeError(f"world {entry['seed']}: {index + 1} frames simulated, the sequence holds {hi - lo}")
            bar.update(1)
    bar.close()
    # Where no run sees a cell (it is scored only against the truth, never as visible), the clairvoyant
    # gives the truth; the others give the map's part of it (their agents are not rasterised).
    static = seq.static_map if seq.static_map is not None else np.zeros_like(truth)
    unseen = {n: static for n in BOUNDS}
    unseen["clairvoyant"] = truth
    return {n: np.where(visible[n] > 0, occupied[n] / np.maximum(visible[n], 1), unseen[n] > 0).astype(np.float32)
            for n in BOUNDS}


BOUNDS = ("clairvoyant", "perfect-cv", "perfect-frozen", "clairvoyant-map")


def _moved(shapes, motion, seconds: float):
    return replace(shapes, x=shapes.x + motion["vx"] * seconds, y=shapes.y + motion["vy"] * seconds)


def _world_runs(entry, draws, seed, shown, period, dt):
    """Static worlds: (the ``draws`` runs, each yielding (index, truth, {bound: grid}) per frame, and the
    map's (visible, occupied) counts, drawn once as the sensor does not move)."""
    world = World.model_validate(entry["world"])
    rng = np.random.default_rng(np.random.SeedSequence([seed, world.seed, 0x57A71C]))
    sim = WorldSimulator(world)
    noise, max_range = sim.config.noise, sim.config.max_range_m

    def scan(agents_world):  # the scan of the static world and these agents, with fresh noise
        hits = sim.scanner.cast_each(agents_world.in_frame(sim.pose))
        ranges = sim.static_ranges.copy()
        np.minimum.at(ranges, hits[1], hits[2])
        return sim.tracer.trace(apply_scan_noise(ranges, noise.range_noise_m, noise.dropout, rng), max_range)

    # The sensor does not move, so the map's view is the same in every frame: many draws of it, once
    # (before the runs, which draw from the same stream).
    map_visible = np.zeros(sim.geometry.shape, np.uint16)
    map_occupied = np.zeros_like(map_visible)
    for _ in range(8 * draws):
        g = scan(Shapes.empty())
        map_visible += g[0] > 0
        map_occupied += g[1] > 0

    def frames(d):
        run = WorldSimulator(world)
        # the noise stream alone is replaced: world, traffic and every true range stay as they were
        run.rng_noise = np.random.default_rng(np.random.SeedSequence([seed, world.seed, d]))
        for f in run.frames():  # at each yield, run.agents is the state of frame f
            grids = {"clairvoyant": f.grid}
            at = f.index % period
            if at == shown - 1:  # the window's last shown frame: what a perfect tracker knows
                last, motion = run.agents.shapes(), run.agents.objects()
            if at >= shown:
                grids["perfect-cv"] = scan(_moved(last, motion, (at - shown + 1) * dt))
                grids["perfect-frozen"] = scan(last)
            else:  # shown frames: the present is known to both
                grids["perfect-cv"] = grids["perfect-frozen"] = f.grid
            yield f.index, f.truth, grids

    return (frames(d) for d in range(draws)), (map_visible, map_occupied)


def _drive_runs(entry, draws, seed, shown, period, dt):
    """Drives: as :func:`_world_runs`, with the map cast in every frame from the ego's true pose and body
    tilt, as every bound is (so no fixed map)."""
    from .config import DrivingConfig
    from .driving import DrivingSimulator

    config = DrivingConfig.model_validate(entry["config"])
    rng = np.random.default_rng(np.random.SeedSequence([seed, config.seed, 0xD41BE]))

    def frames(d):
        run = DrivingSimulator(config)
        run.rng_noise = np.random.default_rng(np.random.SeedSequence([seed, config.seed, d]))
        for f in run.frames():
            roll, pitch = f.tilt
            grids = {"clairvoyant": f.grid}
            at = f.index % period
            if at == shown - 1:
                last, motion = run.other_agents()
            if at >= shown:
                grids["perfect-cv"] = run.lidar_scan(_moved(last, motion, (at - shown + 1) * dt), f.pose, roll, pitch, rng)[0]
                grids["perfect-frozen"] = run.lidar_scan(last, f.pose, roll, pitch, rng)[0]
            else:
                grids["perfect-cv"] = grids["perfect-frozen"] = f.grid
            grids["clairvoyant-map"] = run.lidar_scan(Shapes.empty(), f.pose, roll, pitch, rng)[0]
            yield f.index, f.truth, grids

    return (frames(d) for d in range(draws)), None
