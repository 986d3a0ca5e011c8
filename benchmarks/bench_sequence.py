"""Streaming storage: write a long sequence frame by frame, read it back window by window, and
report peak memory against the sequence's size.

    python benchmarks/bench_sequence.py [--frames 36000] [--dir /tmp]

Issue 2 target: a 36,000-frame (75 min at 8 Hz) 101 x 101 sequence with ground truth written and
read back window by window with peak memory far below its size.  Each phase runs in its own
process so that its peak resident memory (ru_maxrss) is its own.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write(path: Path, frames: int) -> None:
    from trackcmp.geometry import GridGeometry
    from trackcmp.sequence import SequenceWriter

    g = GridGeometry.static_default()
    rng = np.random.default_rng(0)
    base = (rng.random((8, 2, 101, 101)) < 0.3).astype(np.uint8)
    base[:, 1] &= base[:, 0]
    with SequenceWriter(path, g, frame_rate_hz=8.0, has_truth=True) as w:
        for i in range(frames):
            f = base[i % 8]
            w.append(f, i / 8.0, pose=(0.0, 0.0, 0.0), truth=f[1])


def read(path: Path) -> None:
    from trackcmp.sequence import Sequence

    seq = Sequence(path)
    total = 0
    for win in seq.windows(40):
        total += int(win.grids[:, 1].sum()) + int(win.truth.sum())
    print(f"checksum {total}")


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=36_000)
    ap.add_argument("--dir", default=tempfile.gettempdir())
    ap.add_argument("--phase", choices=["write", "read"])
    ap.add_argument("--path")
    args = ap.parse_args()
    if args.phase:
        t0 = time.perf_counter()
        (write if args.phase == "write" else read)(*((Path(args.path), args.frames) if args.phase == "write" else (Path(args.path),)))
        print(f"{args.phase} {time.perf_counter() - t0:.1f} s peak_rss {peak_mb():.0f} MB")
        return
    work = Path(tempfile.mkdtemp(dir=args.dir))
    path = work / "long.tcseq"
    try:
        for phase in ("write", "read"):
            out = subprocess.run(
                [sys.executable, __file__, "--phase", phase, "--path", str(path), "--frames", str(args.frames)],
                check=True, capture_output=True, text=True,
            ).stdout
            print(out.strip().splitlines()[-1])
        size = sum(p.stat().st_size for p in path.iterdir())
        print(f"sequence: {args.frames} frames, {size / 1e6:.0f} MB on disk")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
