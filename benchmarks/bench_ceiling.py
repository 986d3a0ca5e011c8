"""Bounds on the unseen test worlds: how well a tracker that knew more could score.

The evaluator scores a prediction against the laser's *next observation* of each visible cell, and that
observation is noisy: range noise moves a wall's return between neighbouring cells, dropout loses beams.
So no tracker scores 1, however well it knows the world.  This script measures how far up the scale
goes, and how much of it lies in knowing the map, the traffic's present and the traffic's future.  It
simulates the test worlds of ``bench_generalisation.py`` again ``--draws`` times with the same world and
the same traffic but fresh sensor noise (the simulator draws its noise from a stream of its own), and
so estimates, for every frame and cell, the probability that the observation finds the cell occupied
given that it sees it: ``p = occupied draws / visible draws`` (the truth where no draw sees the cell),
for four predictors (:func:`trackcmp.simulate.bounds.bound_predictions`):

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

``--kind driving`` does the same on the unseen varied drives (windows of 5 + 5, the moving trackers,
every bound cast from the ego's true pose and body tilt).  ``--warped`` adds, for a drive, what the STM's
resampling costs a perfect map: ``clairvoyant-map`` as it stood at the window's last shown frame, carried
through the blanked frames with the sequence's egomotion as the STM carries its hidden state (one
bilinear resample a frame, ``map-warped``; nearest-cell, ``map-warped-nearest``; or the egomotion
chained into one resample, ``map-warped-once``), scored beside the map cast at each frame.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import bench_generalisation

WINDOWS = {"static": (10, 10), "driving": (5, 5)}  # shown, hidden: bench_generalisation.py's windows


def warped_from_last_shown(p: np.ndarray, egomotion: np.ndarray, geometry, shown: int, hidden: int, mode: str,
                           once: bool) -> np.ndarray:
    """(frames, rows, cols) predictions: each window's last shown frame of ``p`` carried into its blanked
    frames with the egomotion (T_{t,t-1} per frame), frame by frame as the STM warps its state, or in
    one resample of the chained motion (``once``); shown frames keep ``p``.  Windows start at every
    multiple of shown + hidden, as the caller checks."""
    import torch

    from deeptracking.stm import chain_egomotion, warp_maps

    out = p.copy()
    for start in range(0, len(p) - shown, shown + hidden):
        last = start + shown - 1
        source = torch.from_numpy(p[last])[None, None]
        current = source
        for t in range(last + 1, min(start + shown + hidden, len(p))):
            if once:
                out[t] = warp_maps(source, chain_egomotion(egomotion, last, t)[None], geometry, mode=mode)[0, 0].numpy()
            else:
                current = warp_maps(current, egomotion[t][None], geometry, mode=mode)
                out[t] = current[0, 0].numpy()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-t", "--tracker", action="append", default=[], help="tracker spec (as trackcmp evaluate -t)")
    ap.add_argument("--kind", choices=("static", "driving"), default="static", help="static-laser worlds or varied drives")
    ap.add_argument("--worlds", type=int, default=None, help="consecutive test worlds (default: one of each layout; 4 drives)")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--frames", type=int, default=200, help="frames per world (a multiple of the window)")
    ap.add_argument("--draws", type=int, default=32, help="noise re-draws of every world")
    ap.add_argument("--seed", type=int, default=1, help="seed of the re-draws' noise streams")
    ap.add_argument("--thresholds", default="", help="other thresholds of the clairvoyant to compare, e.g. 0.45,0.55")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=None, help="results.json (default: in the cache)")
    ap.add_argument("--warped", action="store_true", help="also the map carried through the blanked frames by the STM's warp")
    args = ap.parse_args()
    thresholds = [float(x) for x in args.thresholds.split(",") if x.strip() and float(x) != 0.5]
    shown, hidden = WINDOWS[args.kind]
    if args.frames % (shown + hidden):
        ap.error(f"--frames ({args.frames}) must be a multiple of {shown + hidden}, so that no window spans two worlds")

    from trackcmp.evaluation import EvaluationConfig
    from trackcmp.evaluation.protocol import plan_windows
    from trackcmp.evaluation.results import save_results
    from trackcmp.evaluation.runner import evaluate
    from trackcmp.evaluation.session import build_trackers
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.bounds import FrameLookupTracker, bound_predictions

    path = bench_generalisation.test_sequence(args.kind, args.worlds, args.first, args.frames)
    seq = Sequence(path)
    config = EvaluationConfig(shown=shown, hidden=hidden, split="all", bootstrap=args.bootstrap)
    starts = plan_windows(seq, config).starts
    if not np.array_equal(starts % (shown + hidden), np.zeros_like(starts)):
        raise SystemExit("the evaluator's windows do not start at multiples of shown + hidden: the bounds assume they do")
    t = time.perf_counter()
    predictions = bound_predictions(seq, args.draws, args.seed, shown, hidden, progress=True)
    print(f"{args.draws} noise draws of {len(seq.provenance['worlds'])} worlds in {time.perf_counter() - t:.0f} s")

    trackers, info, notes = build_trackers(args.tracker, seq.geometry, skip_incompatible=False,
                                           frame_rate_hz=seq.frame_rate_hz, sequence=seq)
    oracles = {}
    for name, p in predictions.items():
        oracles[name] = FrameLookupTracker(p, seq.grids, name)
        info[name] = {"family": "reference", "description": f"{name}: a bound ({args.draws} noise draws; "
                      "see benchmarks/bench_ceiling.py)"}
    if args.warped:
        for name, mode, once in (("map-warped", "bilinear", False), ("map-warped-nearest", "nearest", False),
                                 ("map-warped-once", "bilinear", True)):
            p = warped_from_last_shown(predictions["clairvoyant-map"], seq.egomotion, seq.geometry, shown, hidden, mode, once)
            oracles[name] = FrameLookupTracker(p, seq.grids, name)
            info[name] = {"family": "reference", "description": f"clairvoyant-map of the last shown frame, warped ({mode}"
                          f"{', once' if once else ', frame by frame'})"}
    for th in thresholds:  # the evaluator thresholds at 0.5: shift p so that th maps onto 0.5
        p = predictions["clairvoyant"]
        name = f"clairvoyant@{th:g}"
        oracles[name] = FrameLookupTracker(np.where(p >= th, np.maximum(p, 0.5), np.minimum(p, 0.49)).astype(np.float32), seq.grids, name)
        info[name] = {"family": "reference", "description": f"clairvoyant thresholded at {th:g}"}
    t = time.perf_counter()
    res, examples = evaluate(seq, {**oracles, **trackers}, config, tracker_info=info, progress=False, notes=notes)
    out = args.out or path.parent / f"{path.stem}-ceiling.json"
    save_results(out, res, examples)
    print(f"evaluated {len(res['trackers'])} trackers on {res['protocol']['windows']} windows in "
          f"{time.perf_counter() - t:.0f} s; results {out}")

    names = list(res["trackers"])
    h = res["trackers"][names[0]]["metrics"]["visible"]["horizon"]
    show = [i for i, x in enumerate(h) if x in (1, 2, 3, 5, 10) and x <= hidden]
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
