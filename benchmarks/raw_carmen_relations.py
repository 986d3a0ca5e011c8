"""Relations for the raw CARMEN logs of ``../shared/data/carmen-raw/`` from the corrected logs' poses.

The corrected log's scans are matched to the raw log's by the raw FLASER's logger timestamp (its last
field) = the corrected FLASER's timestamp (as ``../shared/data/README.md`` says); the relations between
corrected poses at most 2 s apart (steps of 1, 2, 3, 5, 10 scans) are written with the raw scans' own
stamps, for ``trackcmp odometry RAW.clf.bz2 --relations OUT``:

    python benchmarks/raw_carmen_relations.py OUT_DIR   # writes OUT_DIR/intel_rel.txt, OUT_DIR/fr079_rel.txt
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from trackcmp.odometry.relations import relations_from_poses, write_relations
from trackcmp.readers.carmen import open_text

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
LOGS = (("intel.clf.bz2", "intel-corrected.log.gz", "intel"), ("fr079.clf.bz2", "freiburg-079-corrected.log.gz", "fr079"))


def flaser_tail(path) -> np.ndarray:
    """(N, 5) x y theta ipc_timestamp logger_timestamp of each FLASER line."""
    out = []
    with open_text(path) as fh:
        for line in fh:
            if line.startswith("FLASER "):
                v = line.split()
                rest = v[2 + int(v[1]):]
                out.append([float(x) for x in rest[0:3]] + [float(rest[6]), float(rest[8])])
    return np.array(out)


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    out.mkdir(parents=True, exist_ok=True)
    for raw, cor, name in LOGS:
        R, C = flaser_tail(DATA / "carmen-raw" / raw), flaser_tail(DATA / "carmen-corrected" / cor)
        order = np.argsort(R[:, 4], kind="stable")
        logger, ipc = R[order, 4], R[order, 3]
        j = np.clip(np.searchsorted(logger, C[:, 3]), 1, len(logger) - 1)
        j = np.where(np.abs(logger[j - 1] - C[:, 3]) < np.abs(logger[j] - C[:, 3]), j - 1, j)
        ok = np.abs(logger[j] - C[:, 3]) < 0.005
        t, P = ipc[j[ok]], C[ok, :3]
        keep = np.r_[True, np.diff(t) > 0]
        rel = relations_from_poses(t[keep], P[keep], steps=(1, 2, 3, 5, 10))
        rel = rel[np.abs(rel[:, 1] - rel[:, 0]) <= 2.0]
        write_relations(out / f"{name}_rel.txt", rel)
        print(f"{name}: {ok.sum()} of {len(C)} corrected scans matched, {len(rel)} relations <= 2 s -> {out / f'{name}_rel.txt'}")


if __name__ == "__main__":
    main()
