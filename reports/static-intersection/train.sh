#!/usr/bin/env bash
# Train the seven DeepTracking architectures of this report at equal effort on varied static-laser
# worlds (issue 12's redo), in stages, so that every architecture has a checkpoint at every stage.
#
#   bash reports/static-intersection/train.sh RUNS STAGES ARCH [ARCH ...]
#
# RUNS: where the runs live (RUNS/<arch>/, never inside the repository); STAGES: comma-separated step
# counts, e.g. 50,100,150,250.  For each stage, each ARCH is trained (or resumed) to that many steps,
# then its best-so-far checkpoint is kept as RUNS/<arch>/best-s<STAGE>.pt: the model chosen on the
# validation worlds from the run's first STAGE steps, which is what the report compares at equal effort.
# Same command, seed, world stream, batches and learning rate for every architecture: 4 windows of
# 40 frames a step, so a stage of S steps is S x 160 frames seen.  Float32 reference autograd on one
# thread (the same path for all seven: --compile and --fused do not cover the RNNs alike).
# Every run starts at the occupancy prior (the trainer's default --prior-init, since commit 4829b9c;
# the first run of this redo, before it, left five of the seven predicting a constant for 250+ steps).
# Run it again (same arguments) to continue: finished stages are skipped, an interrupted one resumes.
# DEADLINE (a `date +%s` time) stops the current run cleanly at a checkpoint by then; it resumes next call.
set -euo pipefail
runs=$1; stages=$2; shift 2
for stage in ${stages//,/ }; do
  for arch in "$@"; do
    out="$runs/$arch"
    [ -f "$out/best-s$stage.pt" ] && continue
    budget=()
    if [ -n "${DEADLINE:-}" ]; then
      left=$(( DEADLINE - $(date +%s) ))
      [ "$left" -gt 60 ] || { echo "deadline reached before $arch stage $stage" >&2; exit 3; }
      budget=(--time-budget "${left}s")
    fi
    nice -n 5 trackcmp train --worlds --world-frames 120 --world-pool 4 --world-uses 2 --val-worlds 16 \
      --arch "$arch" --out "$out" --steps "$stage" --batch 4 --seq-len 40 --lr 0.002 --val-every 25 \
      --checkpoint-every 10 --threads 1 --seed 0 --no-progress --resume \
      "${budget[@]}"
    step=$(python -c "import torch,sys; print(torch.load(sys.argv[1], map_location='cpu', weights_only=False)['step'])" "$out/last.pt")
    if [ "$step" -ge "$stage" ]; then
      cp "$out/best.pt" "$out/best-s$stage.tmp" && mv "$out/best-s$stage.tmp" "$out/best-s$stage.pt"
    else
      echo "$arch stopped at step $step of stage $stage; run again to continue" >&2
      exit 3
    fi
  done
done
