#!/usr/bin/env bash
# static-intersection: the paper's Figure 3 analogue on the simulator's static-laser intersection.
# Every DeepTracking checkpoint in checkpoints/ beside this script (the seven architectures after
# the same number of training steps, and the longer-trained ones, named ARCH-sSTEPS; trained on
# seed 11 by the commands in checkpoints/README.md) against the
# Kalman tracker and the references, on an unseen scene: seed 7, 2,400 frames = 5 min at 8 Hz,
# 120 windows of 10 shown + 10 blanked frames.
# Run from the repository root:  bash reports/static-intersection/make.sh
set -euo pipefail
here=reports/static-intersection
trackers=""
for ckpt in "$here"/checkpoints/*.pt; do
  trackers+="deeptracking=$ckpt,"
done
trackcmp compare --scenario intersection --frames 2400 --seed 7 --out "$here" --overwrite --no-progress \
  --trackers "${trackers}kalman,kalman-imm,persistence,static"
