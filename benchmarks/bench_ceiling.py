"""Bounds on the unseen test worlds: how well a tracker that knew more could score.

The evaluator scores a prediction against the laser's *next observation* of each visible cell, and that
observation is noisy: range noise moves a wall's return between neighbouring cells, dropout loses beams.
So no tracker scores 1, however well it knows the world.  This script measures how far up the scale
goes, and how much of it lies in knowing the map, the traffic's present and the traffic's future.  It
simulates the test worlds of ``bench_generalisation.py`` again ``--draws`` times with the same world and
the same traffic but fresh sensor noise (the simulator draws its noise from a stream of its own), and
so estimates, for every frame and cell, the probability that the observation finds the cell occupied
given that it sees it: ``p = occupied draws / visible draws`` (the truth where no draw sees the cell),
for four predictors (see :func:`noise_redraws`):

* ``clairvoyant``: knows the world at the predicted frame, traffic included (present and future);
* ``perfect-cv``: knows every agent's pose and velocity at the window's last shown frame and moves it on
  at constant velocity (a constant-velocity tracker with perfect detection and association);
* ``perfect-frozen``: the same agents, left where they were;
* ``clairvoyant-map``: knows the static world exactly and nothing of the traffic.

Each is a tracker of the evaluator's protocol, scored with the trackers given on the command line by the
shared evaluator on the same windows.  Thresholded at the evaluator's 0.5, ``p`` is, up to its
Monte-Carlo error (~1/sqrt(draws) near 0.5), the best per-cell decision for what that predictor knows;
the F1-optimal threshold of calibrated probabilities is F1/2 (Lipton et al. 2014), so
``--thresholds 0.45,0.55`` scores the clairvoyant at neighbouring thresholds too.

    python benchmarks/bench_ceiling.py -t deeptracking=deeptracking/checkpoints/worlds_gru3dilconv_48.pt \
        -t kalman -t persistence -t static [--draws 32] [--frames 200] [--out ceiling.json]
"""

from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path

import numpy as np

import bench_generalisation

SHOWN, HIDDEN = 10, 10  # the static-sensor windows of bench_generalisation.py


class ClairvoyantTracker:
    """Outputs a precomputed (frames, rows, cols) probability for the frame it is at.

    The Tracker protocol does not say which frame of the sequence a window starts at, so the first
    shown frame after a reset is looked up by its content among the sequence's frames (noisy scans do
    not repeat; a repeated one is refused rather than guessed).
    """

    name = "clairvoyant"

    def __init__(self, probabilities: np.ndarray, grids: np.ndarray):
        self.probabilities = probabilities
        index: dict[bytes, list[int]] = {}
        for i in range(len(grids)):
            index.setdefault(self._key(grids[i]), []).append(i)
        self._frame_of = index
        self._frame: int | None = None

    @staticmethod
    def _key(frame) -> bytes:
        return hashlib.blake2b(np.ascontiguousarray(frame, dtype=np.uint8).tobytes(), digest_size=16).digest()

    def reset(self, geometry) -> None:
        self._frame = None

    def step(self, frame, egomotion=None) -> np.ndarray:
        if self._frame is None:
            if frame is None:
                raise ValueError("the clairvoyant tracker must see a window's first frame to know where it is")
            found = self._frame_of.get(self._key(frame), [])
            if len(found) != 1:
                raise ValueError(f"a window's first frame is found at {len(found)} places of the sequence, not one")
            self._frame = found[0]
        else:
            self._frame += 1
        return self.probabilities[self._frame]


def noise_redraws(seq, draws: int, seed: int, shown: int, hidden: int) -> dict[str, np.ndarray]:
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
    world (the evaluator's plan for these sequences; :func:`main` checks it).  Checks that every run's
    truth equals the sequence's, i.e. that the noise stream leaves the world and the traffic as they were.
    """
    from dataclasses import replace

    from trackcmp.simulate.sensor import apply_scan_noise
    from trackcmp.simulate.worlds import World, WorldSimulator

    shape = (seq.frames,) + seq.geometry.shape
    names = ("clairvoyant", "perfect-cv", "perfect-frozen")
    occupied = {n: np.zeros(shape, np.uint16) for n in names}
    visible = {n: np.zeros(shape, np.uint16) for n in names}
    static_p = np.zeros(shape, np.float32)
    truth = seq.truth
    period, dt = shown + hidden, 1.0 / seq.frame_rate_hz
    for wi, entry in enumerate(seq.provenance["worlds"]):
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
            assert f.index == hi - lo - 1, (f.index, lo, hi)
        print(f"  world {wi + 1}/{len(seq.provenance['worlds'])} ({world.seed}): {draws} noise draws", flush=True)
    out = {n: np.where(visible[n] > 0, occupied[n] / np.maximum(visible[n], 1), truth > 0).astype(np.float32) for n in names}
    out["clairvoyant-map"] = static_p
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-t", "--tracker", action="append", default=[], help="tracker spec (as trackcmp evaluate -t)")
    ap.add_argument("--worlds", type=int, default=None, help="consecutive test worlds (default: one of each layout)")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--frames", type=int, default=200, help="frames per world (a multiple of 20)")
    ap.add_argument("--draws", type=int, default=32, help="noise re-draws of every world")
    ap.add_argument("--seed", type=int, default=1, help="seed of the re-draws' noise streams")
    ap.add_argument("--thresholds", default="", help="other thresholds of the clairvoyant to compare, e.g. 0.45,0.55")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=None, help="results.json (default: in the cache)")
    args = ap.parse_args()
    thresholds = [float(x) for x in args.thresholds.split(",") if x.strip() and float(x) != 0.5]

    from trackcmp.evaluation import EvaluationConfig
    from trackcmp.evaluation.protocol import plan_windows
    from trackcmp.evaluation.results import save_results
    from trackcmp.evaluation.runner import evaluate
    from trackcmp.evaluation.session import build_trackers
    from trackcmp.sequence import Sequence

    path = bench_generalisation.test_sequence("static", args.worlds, args.first, args.frames)
    seq = Sequence(path)
    config = EvaluationConfig(shown=SHOWN, hidden=HIDDEN, split="all", bootstrap=args.bootstrap)
    starts = plan_windows(seq, config).starts
    if not np.array_equal(starts % (SHOWN + HIDDEN), np.zeros_like(starts)):
        raise SystemExit("the evaluator's windows do not start at multiples of shown + hidden: the bounds assume they do")
    t = time.perf_counter()
    predictions = noise_redraws(seq, args.draws, args.seed, SHOWN, HIDDEN)
    print(f"{args.draws} noise draws of {len(seq.provenance['worlds'])} worlds in {time.perf_counter() - t:.0f} s")

    trackers, info, notes = build_trackers(args.tracker, seq.geometry, skip_incompatible=False,
                                           frame_rate_hz=seq.frame_rate_hz, sequence=seq)
    oracles = {}
    for name, p in predictions.items():
        oracles[name] = ClairvoyantTracker(p, seq.grids)
        info[name] = {"family": "reference", "description": f"{name}: a bound ({args.draws} noise draws; "
                      "see benchmarks/bench_ceiling.py)"}
    for th in thresholds:  # the evaluator thresholds at 0.5: shift p so that th maps onto 0.5
        p = predictions["clairvoyant"]
        name = f"clairvoyant@{th:g}"
        oracles[name] = ClairvoyantTracker(np.where(p >= th, np.maximum(p, 0.5), np.minimum(p, 0.49)).astype(np.float32), seq.grids)
        info[name] = {"family": "reference", "description": f"clairvoyant thresholded at {th:g}"}
    t = time.perf_counter()
    res, examples = evaluate(seq, {**oracles, **trackers}, config, tracker_info=info, progress=False, notes=notes)
    out = args.out or path.parent / f"{path.stem}-ceiling.json"
    save_results(out, res, examples)
    print(f"evaluated {len(res['trackers'])} trackers on {res['protocol']['windows']} windows in "
          f"{time.perf_counter() - t:.0f} s; results {out}")

    names = list(res["trackers"])
    h = res["trackers"][names[0]]["metrics"]["visible"]["horizon"]
    show = [i for i, x in enumerate(h) if x in (1, 2, 3, 5, 10)]
    width = max(len(n) for n in names) + 2
    for target in ("visible", "dynamic"):
        if target not in res["trackers"][names[0]]["metrics"]:
            continue
        print(f"F1 on {target} cells at horizons " + ", ".join(f"+{h[i]}" for i in show))
        for n in names:
            v = res["trackers"][n]["metrics"][target]
            print(f"  {n:<{width}} " + "  ".join(f"{v['f1_mean'][i]:.3f}" for i in show))
    last = show[-1]
    ceiling = res["trackers"]["clairvoyant"]["metrics"]["visible"]["f1_mean"][last]
    for n in names:
        v = res["trackers"][n]["metrics"]["visible"]["f1_mean"][last]
        print(f"  {n}: {v:.3f} at +{h[last]}, {ceiling - v:+.3f} below the clairvoyant")


if __name__ == "__main__":
    main()
