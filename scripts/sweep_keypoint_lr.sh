#!/usr/bin/env bash
# Issue 20: is the convergence runs' learning-rate recipe (1e-3, cosine, made for the
# heatmap) a handicap for the colour encodings? Each of colour and masked colour (axis
# scheme) trained with three learning rates (2e-4, the paper's; 1e-3, the recipe's;
# 3e-3) on the same data, validation and a shorter budget than the convergence runs'
# (BUDGET_MIN of training, default 20, cosine over EPOCHS, default 9: what 20 minutes
# hold for a colour epoch of ~125 s, measured 2026-12-25 with two runs at a time), two
# runs at a time, one core each. The decision uses development
# seeds only (the validation set, 100,000-100,011): docs/keypoints/lr_sweep/plan.md.
#
#   bash scripts/sweep_keypoint_lr.sh            # 6 runs, ~75 min on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
OUT="${OUT:-runs/lr_sweep}"
BUDGET_MIN="${BUDGET_MIN:-20}"
EPOCHS="${EPOCHS:-9}"
LRS="${LRS:-2e-4 1e-3 3e-3}"
mkdir -p "$OUT"
$FB dataset keypoints --seeds 0:96 --out data/kp-train
$FB dataset keypoints --seeds 100000:100012 --out data/kp-dev

run() {  # REPR LR
  $FB train keypoints --data data/kp-train --val-data data/kp-dev --repr "$1" --scheme axis \
    --epochs "$EPOCHS" --patience 5 --time-budget-min "$BUDGET_MIN" --batch-size 8 --lr "$2" \
    --schedule cosine --threads 1 --resume --out "$OUT/$1-lr$2.pt" > "$OUT/$1-lr$2.log" 2>&1
}
lane() {  # REPR: its learning rates one after the other
  for lr in $LRS; do run "$1" "$lr"; done
}
lane color &
lane masked_color &
wait
