#!/usr/bin/env bash
# real-static-laser: self-supervised F1 on real recordings of a static 2D laser watching people
# (../shared/data/laser-static-people: 7 ROS1 bags, /scan, 7.5 Hz).  Learned models trained on the
# simulator's intersection only (sim-to-real: never trained on these bags), the Kalman tracker and
# the references; windows of 10 shown + 10 blanked frames, grids of 101 x 101 cells of 0.2 m.
# Run from the repository root:  bash reports/real-static-laser/make.sh [DATA_DIR]
set -euo pipefail
here=reports/real-static-laser
data="${1:-../shared/data/laser-static-people}"
work="${TRACKCMP_CACHE:-$HOME/.cache/trackcmp}/real-static-laser"
mkdir -p "$work"
ck=reports/static-intersection/checkpoints
trackers=(-t "deeptracking=deeptracking/checkpoints/intersection_gru3dilconvbias_48.pt"
          -t "deeptracking=$ck/gru3dilconv_48-s750.pt" -t "deeptracking=$ck/rnn16-s2000.pt"
          -t kalman -t kalman-imm -t persistence -t static)
results=()
for bag in "$data"/positive_*.bag; do
  name=$(basename "$bag" .bag)
  [ -d "$work/$name.tcseq" ] || trackcmp grids "$bag" --egomotion none --out "$work/$name.tcseq" --no-progress
  trackcmp evaluate "$work/$name.tcseq" "${trackers[@]}" --shown 10 --hidden 10 -o "$here/$name.json" --no-progress --overwrite
  results+=("$here/$name.json")
done
trackcmp report "${results[@]}" --out "$here" --overwrite --title "real-static-laser: people in front of a static 2D laser (7 ROS bags)"
