#!/usr/bin/env bash
# moving-driving: the paper's Figure 5 analogue on the simulator's driving scenario (moving 32-ring
# lidar, 10 Hz).  The STM model and BaselineDT (the same gru3dilconv_48 without the spatial
# transformer) shipped in deeptracking/checkpoints (varied drives), and the one-drive pair (seed 12)
# they were fine-tuned from, against the Kalman
# tracker and the references on an unseen drive (seed 7, 1,200 frames, 120 windows of 5 + 5), twice:
# told the simulator's true egomotion, and told KISS-ICP's estimate from the raw clouds.  Masks and
# scores are the same in both (the sequence's own).
# Run from the repository root:  bash reports/moving-driving/make.sh
set -euo pipefail
here=reports/moving-driving
work="${TRACKCMP_CACHE:-$HOME/.cache/trackcmp}/moving-driving"
mkdir -p "$work"
seq="$work/driving-f1200-s7-raw.tcseq"
[ -d "$seq" ] || trackcmp simulate driving --frames 1200 --seed 7 --raw --out "$seq" --no-progress
# --max-elevation 1: without the up-looking rings, which bias KISS-ICP's pitch on facades; --min-z -1.5:
# without the ground, whose sensor-fixed ring traces pull ICP toward zero motion on straight streets
# (both chosen on other seeds; benchmarks/RESULTS.md, simulator odometry)
odo="$work/odometry-elev1-minz1.5"
[ -f "$odo/egomotion.txt" ] || trackcmp odometry "$seq" --out "$odo" --max-elevation 1 --min-z -1.5 --no-progress
# the shipped pair (varied drives, converged) first; the one-drive pair it started from beside it
shipped=deeptracking/checkpoints
ck=reports/moving-driving/checkpoints
trackers=(-t "deeptracking=$shipped/drives_stm_gru3dilconv_48.pt" -t "deeptracking=$shipped/drives_baselinedt_gru3dilconv_48.pt"
          -t "deeptracking=$ck/driving_stm_gru3dilconv_48.pt" -t "deeptracking=$ck/driving_baselinedt_gru3dilconv_48.pt"
          -t kalman -t kalman-imm -t dogma -t persistence -t static)
trackcmp evaluate "$seq" "${trackers[@]}" -o "$here/true-egomotion.json" --no-progress --overwrite
trackcmp evaluate "$seq" "${trackers[@]}" --egomotion "$odo/egomotion.txt" -o "$here/kiss-icp-egomotion.json" --no-progress --overwrite
cp "$odo/metrics.json" "$here/kiss-icp-odometry-metrics.json"
trackcmp report "$here/true-egomotion.json" "$here/kiss-icp-egomotion.json" --out "$here" --overwrite --link-figures \
  --title "moving-driving: STM against BaselineDT with true and KISS-ICP egomotion"
