#!/usr/bin/env bash
# real-kitti: self-supervised F1 on the 22 real KITTI raw frames in ../shared/data/kitti-raw-pcd-22
# (Velodyne HDL-64E on a moving car, 10 Hz, no reference poses): grids from the clouds' height band,
# egomotion from KISS-ICP on the same clouds, the driving models trained on the simulator only
# (sim-to-real), the Kalman tracker and the references.  22 frames hold 2 disjoint windows of
# 5 shown + 5 blanked frames, so windows start every frame (12 overlapping windows): the intervals
# are over correlated windows of one short drive.
# Run from the repository root:  bash reports/real-kitti/make.sh [DATA_DIR]
set -euo pipefail
here=reports/real-kitti
data="${1:-../shared/data/kitti-raw-pcd-22}"
work="${TRACKCMP_CACHE:-$HOME/.cache/trackcmp}/real-kitti"
mkdir -p "$work"
seq="$work/kitti-raw-pcd-22.tcseq"
[ -d "$seq" ] || trackcmp grids "$data" --egomotion kiss-icp --out "$seq" --no-progress
shipped=deeptracking/checkpoints  # the shipped pair (varied drives); the one-drive pair beside it
ck=reports/moving-driving/checkpoints
trackcmp evaluate "$seq" -t "deeptracking=$shipped/drives_stm_gru3dilconv_48.pt" -t "deeptracking=$shipped/drives_baselinedt_gru3dilconv_48.pt" \
  -t "deeptracking=$ck/driving_stm_gru3dilconv_48.pt" -t "deeptracking=$ck/driving_baselinedt_gru3dilconv_48.pt" \
  -t kalman -t kalman-imm -t dogma -t persistence -t static --stride 1 -o "$here/kitti-raw-pcd-22.json" --no-progress --overwrite
trackcmp report "$here/kitti-raw-pcd-22.json" --out "$here" --overwrite --title "real-kitti: 22 KITTI raw frames, KISS-ICP egomotion"
