#!/usr/bin/env bash
# static-intersection: the paper's Figure 3 analogue, redone on varied worlds (issue 12).
# The seven DeepTracking architectures, each trained by train.sh beside this script at equal effort
# (the same stream of varied static-laser worlds, seed, batches and learning rate: STAGE steps of
# 4 windows x 40 frames), against the Kalman trackers and the references, on unseen test worlds (the
# first world of each layout of the test seed range, 400 frames each, 80 windows of 10 + 10 pooled).
#
#   bash reports/static-intersection/make.sh RUNS [STAGE]
#
# STAGE defaults to the last stage that every architecture has reached.
# RUNS/<arch>/best-s<STAGE>.pt (the best validation checkpoint of the run's first STAGE steps) is
# exported with the run's verdict at STAGE (from its metrics.csv) to RUNS/exports-s<STAGE>/worlds-<arch>-s<STAGE>.pt; those
# under 2 MB are also copied into checkpoints/ here (the bias-memory models, 6 MB each, stay out of git).
# Run from the repository root.  OUT (default: this folder) and FRAMES (per test world, default 400)
# change where the report goes and how long the test worlds are (for a quick check of the script).
# report.html links figures/ (--link-figures) rather than embedding them: this report is re-made
# often, and each re-made one then adds its figures to git once, not twice.
set -euo pipefail
runs=$1
here=${OUT:-reports/static-intersection}
frames=${FRAMES:-400}
archs="rnn16 rnn48 gru3_16_a gru3dilconv_16 gru3dilconv_48 gru3dilconvbias_16 gru3dilconvbias_48"
if [ $# -ge 2 ]; then
  stage=$2
else
  stage=""
  for s in $(ls "$runs"/rnn16/best-s*.pt 2>/dev/null | sed 's/.*best-s\([0-9]*\)\.pt/\1/' | sort -n); do
    all=1
    for arch in $archs; do [ -f "$runs/$arch/best-s$s.pt" ] || all=0; done
    [ "$all" = 1 ] && stage=$s
  done
  [ -n "$stage" ] || { echo "no stage that all seven architectures have reached in $runs" >&2; exit 2; }
  echo "stage $stage: the last that all seven architectures have reached"
fi
exports="$runs/exports-s$stage"
mkdir -p "$exports"
python - "$runs" "$stage" "$exports" $archs <<'EOF'
import csv, sys
from pathlib import Path
from deeptracking.checkpoint import export_checkpoint, frames_seen, load_checkpoint
from deeptracking.runcontrol import convergence

runs, stage, exports, archs = Path(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3]), sys.argv[4:]
for arch in archs:
    src = runs / arch / f"best-s{stage}.pt"
    if not src.is_file():
        sys.exit(f"{src} is missing: run train.sh to stage {stage} first")
    rows = [r for r in csv.DictReader(open(runs / arch / "metrics.csv")) if int(r["step"]) <= stage]
    hist = [{"step": int(r["step"]), **({"val_f1_last": float(r["val_f1_last"])} if r["val_f1_last"] else {})} for r in rows]
    frames = frames_seen({"step": stage, "config": load_checkpoint(src)["config"]})  # the run's batch x window, not a copy of train.sh's
    run = {**convergence(hist), "steps": stage, "frames_seen": frames, "stopped": f"stage {stage}"}
    export_checkpoint(src, exports / f"worlds-{arch}-s{stage}.pt", run=run)
    print(f"{arch}: {run['reason']}")
EOF
test=$(mktemp -d)/test-worlds.tcseq
trackcmp simulate worlds --out "$test" --frames "$frames" --no-progress
trackers=""
for arch in $archs; do
  ckpt="$exports/worlds-$arch-s$stage.pt"
  trackers+="deeptracking=$ckpt,"
  if [ "$(stat -c %s "$ckpt")" -lt 2000000 ]; then mkdir -p "$here/checkpoints" && cp "$ckpt" "$here/checkpoints/"; fi
done
trackcmp compare "$test" --out "$here" --overwrite --no-progress --link-figures \
  --trackers "${trackers}deeptracking=deeptracking/checkpoints/worlds_gru3dilconv_48.pt,kalman,kalman-imm,persistence,static"
rm -rf "$(dirname "$test")"
