#!/usr/bin/env bash
# Issue 20: the stage-2 representation comparison trained until validation stops
# improving, on the data of the 6-epoch comparison (scripts/train_keypoint_comparison.sh:
# training seeds 0..95 of the default suite), validated each epoch on development seeds
# 100000..100011 (early stopping, patience 5, the best epoch's weights kept), each run
# given the same wall-clock budget (BUDGET_MIN, default 35) on one core, two runs at a
# time on a 2-core machine. The cosine schedule spans the epochs a representation fits
# in the budget on the machine of 2026-12-24 (heatmap 36 epochs of about 60 s; the
# colour encodings were planned at 28 of about 72 s, and took 79 s: three output channels
# per keypoint), so that each would end its decay inside the budget; paper8 runs fewer
# epochs for the same reason (heatmap 23, colour 16). Then one evaluation of the finished checkpoints on
# report seeds (docs/keypoints.md).
#
#   PAIRS="heatmap-axis color-axis masked_color-axis" bash scripts/train_keypoint_convergence.sh
#
# Masked colour counts its maps' error on the tube's pixels (--map-loss mask, since
# 2026-12-25: with the whole crop's error it learned at no learning rate,
# docs/keypoints/masked_loss/); MASKED_MAP_LOSS=image trains it as before.
#
# PAIRS defaults to all six (REPR-SCHEME); they run two at a time, in the order given.
# Each run resumes from its .resume.pt (--resume), so a stopped run continues.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
OUT="${OUT:-runs/convergence}"
BUDGET_MIN="${BUDGET_MIN:-35}"
PAIRS="${PAIRS:-heatmap-axis color-axis masked_color-axis heatmap-paper8 color-paper8 masked_color-paper8}"
EVAL_SEED="${EVAL_SEED:-1000400}"
EVAL_OUT="${EVAL_OUT:-docs/keypoints/converged}"  # where the report-seed comparison goes
mkdir -p "$OUT"

$FB dataset keypoints --seeds 0:96 --out data/kp-train
$FB dataset keypoints --seeds 100000:100012 --out data/kp-dev

train() {  # REPR-SCHEME
  local repr="${1%-*}" scheme="${1#*-}" epochs=28
  [ "$repr" = heatmap ] && epochs=36
  # paper8's 8 keypoints make epochs slower (measured 2026-12-24: heatmap ~90 s, colour
  # ~130 s), so its schedules span the epochs that fit the same budget.
  if [ "$scheme" = paper8 ]; then epochs=16; [ "$repr" = heatmap ] && epochs=23; fi
  local map_loss=image
  [ "$repr" = masked_color ] && map_loss="${MASKED_MAP_LOSS:-mask}"
  $FB train keypoints --data data/kp-train --val-data data/kp-dev --repr "$repr" \
    --scheme "$scheme" --epochs "$epochs" --patience 5 --time-budget-min "$BUDGET_MIN" \
    --batch-size 8 --lr 1e-3 --schedule cosine --threads 1 --map-loss "$map_loss" --resume \
    --out "$OUT/$1.pt" > "$OUT/$1.log" 2>&1
}
set -- $PAIRS
while [ $# -gt 0 ]; do
  train "$1" &
  [ $# -gt 1 ] && train "$2" &
  wait
  shift $(( $# > 1 ? 2 : 1 ))
done

weights=()
for p in $PAIRS; do weights+=("$OUT/$p.pt"); done
$FB eval compare --data data/kp-report --seed "$EVAL_SEED" --n 10 --out "$EVAL_OUT" \
  --weights "${weights[@]}"
