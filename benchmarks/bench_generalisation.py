"""Generalisation to unseen worlds: pooled F1 of trackers on test worlds no training run ever draws.

Simulates the first test world of each layout (crossing, T-junction, straight street, plaza), or
``--worlds N`` consecutive ones from ``--first``, of the test seed range (:mod:`trackcmp.simulate.worlds`), ``--frames``
frames each (a multiple of the window, so that no window spans two worlds), into one sequence in the
cache, evaluates every tracker on the same windows with the shared evaluator (window bootstrap
intervals, pooled over all worlds) and prints F1 at each blanked horizon, the paired difference of
each learned tracker against kalman at the last one, and the recall of what moves there by ground speed.

    python benchmarks/bench_generalisation.py -t deeptracking=deeptracking/checkpoints/X.pt \
        -t kalman -t persistence -t static [--worlds 5 --first 0] [--frames 200] [--out results.json]

``--kind driving`` does the same for the moving trackers on unseen varied drives
(:func:`trackcmp.simulate.world_sequences.write_driving_worlds_sequence`; default 4 drives, windows of 5 + 5,
the predictable-space mask and the true egomotion, as ``trackcmp compare --scenario driving``).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def test_sequence(kind: str, worlds: int | None, first: int, frames: int) -> Path:
    """The pooled test worlds (or drives) as one sequence in the cache, simulated on first use."""
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.world_sequences import pooled_world_indices, write_driving_worlds_sequence, write_worlds_sequence

    driving = kind == "driving"
    cache = Path(os.environ.get("TRACKCMP_CACHE", Path.home() / ".cache" / "trackcmp")) / "worlds"
    cache.mkdir(parents=True, exist_ok=True)
    indices = pooled_world_indices("test", kind, worlds, first)
    seq = cache / f"test-{'drives-' if driving else ''}{'-'.join(map(str, indices))}-f{frames}.tcseq"

    def usable(path) -> bool:  # cached before the static map was stored: rebuild (the dynamic cells need it)
        try:
            return Sequence(path).static_map is not None
        except (OSError, ValueError):
            return False

    if not (seq / "meta.json").is_file() or not usable(seq):
        t = time.perf_counter()
        write = write_driving_worlds_sequence if driving else write_worlds_sequence
        write(seq, "test", indices, frames, overwrite=True)
        print(f"simulated test worlds {indices} x {frames} frames in {time.perf_counter() - t:.1f} s -> {seq}")
    return seq


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-t", "--tracker", action="append", required=True, help="tracker spec (as trackcmp evaluate -t)")
    ap.add_argument("--kind", choices=("static", "driving"), default="static", help="static-laser worlds or varied drives")
    ap.add_argument("--worlds", type=int, default=None, help="consecutive test worlds, pooled (default: one of each layout; 4 drives)")
    ap.add_argument("--first", type=int, default=0, help="index of the first test world")
    ap.add_argument("--frames", type=int, default=200, help="frames per world (a multiple of shown + hidden)")
    ap.add_argument("--shown", type=int, default=None, help="default 10 static, 5 driving")
    ap.add_argument("--hidden", type=int, default=None, help="default 10 static, 5 driving")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=None, help="results.json (default: in the cache)")
    args = ap.parse_args()
    driving = args.kind == "driving"
    args.shown = args.shown or (5 if driving else 10)
    args.hidden = args.hidden or (5 if driving else 10)
    if args.frames % (args.shown + args.hidden):
        ap.error(f"--frames ({args.frames}) must be a multiple of shown + hidden ({args.shown + args.hidden})")

    from trackcmp.evaluation import EvaluationConfig
    from trackcmp.evaluation.session import evaluate_to_file

    seq = test_sequence(args.kind, args.worlds, args.first, args.frames)
    out = args.out or seq.parent / f"{seq.stem}-results.json"
    t = time.perf_counter()
    config = EvaluationConfig(shown=args.shown, hidden=args.hidden, split="all", bootstrap=args.bootstrap)
    _, res = evaluate_to_file(seq, args.tracker, out, config, progress=False)
    print(f"evaluated {len(res['trackers'])} trackers on {res['protocol']['windows']} windows in {time.perf_counter() - t:.0f} s "
          f"(load {open('/proc/loadavg').read().split()[0]}); results {out}")
    names = list(res["trackers"])
    h = res["trackers"][names[0]]["metrics"]["visible"]["horizon"]
    blanked = [i for i, x in enumerate(h) if x > 0]
    show = [blanked[0], blanked[len(blanked) // 2 - 1], blanked[-1]]
    width = max(len(n) for n in names) + 2
    print("pooled F1 (95% window-bootstrap interval) at horizons " + ", ".join(f"+{h[i]}" for i in show))
    for n in names:
        v = res["trackers"][n]["metrics"]["visible"]
        cells = "  ".join(f"{v['f1_mean'][i]:.3f} [{v['f1_ci_low'][i]:.3f}, {v['f1_ci_high'][i]:.3f}]" for i in show)
        print(f"  {n:<{width}} {cells}")
    paired = res.get("paired_f1", {}).get("visible", {})
    last = blanked[-1]
    for n in names:
        if res["trackers"][n].get("family") != "learned":
            continue
        for ref in ("kalman", "static", "persistence"):
            d = paired.get(f"{n}|{ref}")
            sign = 1
            if d is None and f"{ref}|{n}" in paired:
                d, sign = paired[f"{ref}|{n}"], -1
            if d is None:
                continue
            lo, hi = sorted((sign * d["ci_low"][last], sign * d["ci_high"][last]))
            print(f"  {n} - {ref} at +{h[last]}: {sign * d['mean'][last]:+.3f} [{lo:+.3f}, {hi:+.3f}]")
    from trackcmp.evaluation.results import speed_recall_lines

    for line in speed_recall_lines(res, width + 2):
        print("  " + line)


if __name__ == "__main__":
    main()
