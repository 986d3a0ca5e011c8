#!/usr/bin/env bash
# real-static-laser: self-supervised training on the user's own recordings (the paper's point: no
# labels), tested on recordings it never trained on.  ../shared/data/laser-static-people holds 7 ROS1
# bags of a static 2D laser watching people (/scan, 7.5 Hz).  `trackcmp compare --train` splits the
# folder by file (the last 30 %: positive_6 and positive_7 are the test bags), fine-tunes the shipped
# varied-world model on the training bags (each split by time into training and validation parts)
# for the time budget, and compares it on the test bags against the same model before fine-tuning
# (simulator only), the one-crossing bias-memory model, the Kalman trackers and the references;
# windows of 10 shown + 10 blanked frames on grids of 101 x 101 cells of 0.2 m.  A second stage
# continues the converged fine-tune at half the learning rate (--init its model, --train-lr 0.0005)
# and writes the report again with that model.
# Run from the repository root:
#   bash reports/real-static-laser/make.sh [DATA_DIR] [TRAIN_BUDGET] [SECOND_BUDGET] [VAL_EVERY] [SECOND_VAL_EVERY] [STEPS] [SECOND_STEPS]
# (each stage's training run is kept in the trackcmp cache and continued, not repeated, by a second call;
# VAL_EVERY, default 25 and 10 steps: the convergence verdict needs 5 validations, so a stage of a few
# minutes validates often; STEPS / SECOND_STEPS cap each stage's optimiser steps, so that a remake on
# a slower or faster CPU trains as many steps as the run it repeats, whatever its budget allows)
# TRAIN_OPTS (environment, default none): more `compare --train` options for both stages' training, such
# as "--train-f1-weight 0.03 --train-f1-cells dynamic"; they name a training run of their own.  OUT
# (environment, default reports/real-static-laser): the folder the report is written to.
# report.html links figures/ (--link-figures) rather than embedding them: this report is re-made
# often, and each re-made one then adds its figures to git once, not twice.
set -euo pipefail
data="${1:-../shared/data/laser-static-people}"
budget="${2:-30m}"
budget2="${3:-30m}"
val_every="${4:-25}"
val_every2="${5:-10}"
steps="${6:-100000}"
steps2="${7:-100000}"
read -r -a train_opts <<< "${TRAIN_OPTS:-}"
out="${OUT:-reports/real-static-laser}"
ck=deeptracking/checkpoints
others="deeptracking=$ck/worlds_gru3dilconv_48.pt,deeptracking=reports/static-intersection/checkpoints/intersection_gru3dilconvbias_48.pt,kalman-imm"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
trackcmp compare "$data" --train --egomotion none --init "$ck/worlds_gru3dilconv_48.pt" --train-budget "$budget" --train-val-every "$val_every" --train-steps "$steps" "${train_opts[@]}" \
  --test-fraction 0.3 --trackers "$others" --out "$out" --overwrite --no-progress --link-figures | tee "$log"
model=$(sed -n 's/^model: //p' "$log")
trackcmp compare "$data" --train --egomotion none --init "$model" --train-lr 0.0005 --train-budget "$budget2" --train-val-every "$val_every2" --train-steps "$steps2" "${train_opts[@]}" \
  --test-fraction 0.3 --trackers "$others" --out "$out" --overwrite --no-progress --link-figures
