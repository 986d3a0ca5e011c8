"""A/B of the evaluator's cost: an old checkout against this one, interleaved per tracker.

    python benchmarks/ab_evaluate.py --old-root OLD [--trackers trivial,persistence,static,kalman,kalman-imm,learned]
                                     [--repeats 3] [--workdir DIR]

OLD is a copy of an older commit (``git archive COMMIT | tar -x -C OLD``).  Each (version, tracker) runs
in its own process on the 4,800-frame sequence that *that version's* ``benchmarks/bench_evaluate.py``
writes, old and new alternating so both see the same load; the figure is the process CPU time of
``evaluate`` (less affected by a shared machine than wall time), median over the repeats.
"""
import argparse, json, os, statistics, subprocess, sys, tempfile
from pathlib import Path

ap = argparse.ArgumentParser()
ap.add_argument("--old-root", required=True)
ap.add_argument("--trackers", default="trivial,persistence,static,kalman,kalman-imm,learned")
ap.add_argument("--repeats", type=int, default=3)
ap.add_argument("--workdir", default=None)
args = ap.parse_args()
work = Path(args.workdir or tempfile.mkdtemp(prefix="ab-evaluate-"))
ROOTS = {"old": str(Path(args.old_root).resolve()), "new": str(Path(__file__).resolve().parents[1])}
PY = sys.executable
SEQ = {"old": str(work / "old.tcseq"), "new": str(work / "new.tcseq")}
CHILD = r'''
import sys, time, json
sys.path.insert(0, "benchmarks")
import bench_evaluate as b
from pathlib import Path
from trackcmp.sequence import Sequence
from trackcmp.evaluation import EvaluationConfig, evaluate
p = Path(sys.argv[1]); name = sys.argv[2]
if not (p / "meta.json").is_file():
    b.make_sequence(p, 4800)
seq = Sequence(p)
mw = None
if name == "trivial":
    tr = b.Trivial()
elif name == "learned":
    from deeptracking.filter import load_tracker
    from trackcmp.evaluation.registry import shipped_checkpoints
    tr = load_tracker([c for c in shipped_checkpoints() if "worlds" in c.name][0]); mw = 12
else:
    import baselines
    tr = baselines.make_tracker(name, None, frame_period_s=0.125)
t0, c0 = time.perf_counter(), time.process_time()
res, _ = evaluate(seq, {name: tr}, EvaluationConfig(bootstrap=1000, max_windows=mw, batched="off"), progress=False)
print(json.dumps({"wall": time.perf_counter() - t0, "cpu": time.process_time() - c0,
                  "scoring": res["trackers"][name]["timing"]["scoring_seconds"], "windows": res["protocol"]["windows"]}))
'''
names = args.trackers.split(",")
repeats = args.repeats
out = {}
for r in range(repeats):
    for n in names:
        for v in (("old", "new") if r % 2 == 0 else ("new", "old")):
            env = dict(os.environ, PYTHONPATH=ROOTS[v])
            done = subprocess.run(["nice", PY, "-c", CHILD, SEQ[v], n], cwd=ROOTS[v], env=env, capture_output=True, text=True)
            if done.returncode:
                print(v, n, done.stderr[-1500:]); continue
            d = json.loads(done.stdout.strip().splitlines()[-1])
            out.setdefault((n, v), []).append(d)
            print(f"repeat {r} {n:12s} {v}: cpu {d['cpu']:.2f} s wall {d['wall']:.2f} s scoring {d['scoring']:.2f} s  load {open('/proc/loadavg').read().split()[0]}", flush=True)
print("\nmedian CPU seconds (wall):")
for n in names:
    o = [d["cpu"] for d in out.get((n, "old"), [])]; w = [d["cpu"] for d in out.get((n, "new"), [])]
    ow = [d["wall"] for d in out.get((n, "old"), [])]; nw = [d["wall"] for d in out.get((n, "new"), [])]
    if o and w:
        print(f"{n:12s} old {statistics.median(o):6.2f} ({statistics.median(ow):6.2f})  new {statistics.median(w):6.2f} ({statistics.median(nw):6.2f})  ratio cpu {statistics.median(w)/statistics.median(o):.2f} wall {statistics.median(nw)/statistics.median(ow):.2f}")
