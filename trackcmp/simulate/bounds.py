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
from .worlds import World, WorldSimulator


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
    sees it, over ``draws`` fresh-noise runs of the worlds in ``seq`` (written by ``write_worlds_sequence``),
    for four predictors that know ever less:

    * ``clairvoyant``: the world as it is at that frame (static world and traffic);
    * ``perfect-cv``: the traffic as it was at the window's last shown frame, every agent moved on at its
      true velocity (a constant-velocity tracker with perfect detection and association, which sees
      no agent that arrives while the input is blanked);
    * ``perfect-frozen``: the same agents left where they were at the last shown frame;
    * ``clairvoyant-map``: the static world alone, no traffic.

    Windows of ``shown + hidden`` frames are taken to start at every multiple of that length within a
    world (the evaluator's plan for such sequences; the caller checks it against
    :func:`trackcmp.evaluation.protocol.plan_windows`).  Every run's truth is checked against the
    sequence's, i.e. that the noise stream left the world and the traffic as they were.
    """
    from tqdm import tqdm

    worlds = seq.provenance.get("worlds")
    if not worlds or seq.truth is None:
        raise ValueError("bounds need a sequence of generated worlds with truth (trackcmp simulate worlds)")
    shape = (seq.frames,) + seq.geometry.shape
    names = ("clairvoyant", "perfect-cv", "perfect-frozen")
    occupied = {n: np.zeros(shape, np.uint16) for n in names}
    visible = {n: np.zeros(shape, np.uint16) for n in names}
    static_p = np.zeros(shape, np.float32)
    truth = seq.truth
    period, dt = shown + hidden, 1.0 / seq.frame_rate_hz
    bar = tqdm(total=len(worlds) * draws, desc="noise re-draws", unit="run", disable=not progress, leave=False)
    for entry in worlds:
        world = World.model_validate(entry["world"])
        lo, hi = entry["frames"]
        rng = np.random.default_rng(np.random.SeedSequence([seed, world.seed, 0x57A71C]))
        sim = WorldSimulator(world)
        noise, max_range = sim.config.noise, sim.config.max_range_m

        def scan(agents_world):  # the scan of the static world and these agents, with fresh noise
            hits = sim.scanner.cast_each(agents_world.in_frame(sim.pose))
            ranges = sim.static_ranges.copy()
            np.minimum.at(ranges, hits[1], hits[2])
            return sim.tracer.trace(apply_scan_noise(ranges, noise.range_noise_m, noise.dropout, rng), max_range)

        occ_s = np.zeros(seq.geometry.shape, np.int64)
        vis_s = np.zeros_like(occ_s)
        for _ in range(8 * draws):  # the static world's scans alone: noise on its true ranges, traced
            g = sim.tracer.trace(apply_scan_noise(sim.static_ranges, noise.range_noise_m, noise.dropout, rng), max_range)
            vis_s += g[0] > 0
            occ_s += g[1] > 0
        static_p[lo:hi] = np.where(vis_s > 0, occ_s / np.maximum(vis_s, 1), sim.static_truth > 0)
        for d in range(draws):
            sim = WorldSimulator(world)
            # the noise stream alone is replaced: world, traffic and every true range stay as they were
            sim.rng_noise = np.random.default_rng(np.random.SeedSequence([seed, world.seed, d]))
            for f in sim.frames():  # at each yield, sim.agents is the state of frame f
                k = lo + f.index
                if not np.array_equal(f.truth, truth[k]):
                    raise RuntimeError(f"world {world.seed}, frame {f.index}: a noise re-draw changed the truth")
                grids = {"clairvoyant": f.grid}
                at = f.index % period
                if at == shown - 1:  # the window's last shown frame: what a perfect tracker knows
                    last = sim.agents.shapes()
                    motion = sim.agents.objects()
                if at >= shown:
                    ahead = (at - shown + 1) * dt
                    grids["perfect-cv"] = scan(replace(last, x=last.x + motion["vx"] * ahead, y=last.y + motion["vy"] * ahead))
                    grids["perfect-frozen"] = scan(last)
                else:  # shown frames: the present is known to all three
                    grids["perfect-cv"] = grids["perfect-frozen"] = f.grid
                for n, g in grids.items():
                    visible[n][k] += g[0] > 0
                    occupied[n][k] += g[1] > 0
            if f.index != hi - lo - 1:
                raise RuntimeError(f"world {world.seed}: {f.index + 1} frames simulated, the sequence holds {hi - lo}")
            bar.update(1)
    bar.close()
    out = {n: np.where(visible[n] > 0, occupied[n] / np.maximum(visible[n], 1), truth > 0).astype(np.float32) for n in names}
    out["clairvoyant-map"] = static_p
    return out
