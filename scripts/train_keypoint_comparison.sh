#!/usr/bin/env bash
# The stage-2 comparison of docs/keypoints.md: 3 representations x 2 schemes, equal budgets
# (same data, 6 epochs of batch 8, Adam betas (0.5, 0.999) as in the paper but lr 1e-3 with a
# cosine decay: the paper's constant 2e-4 had not moved the keypoint error after 3 epochs
# here), then one held-out evaluation.
# Two trainings run at a time with one thread each (a 2-core machine); about 1 h here.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
EPOCHS="${EPOCHS:-6}"
OUT="${OUT:-runs/keypoints}"
mkdir -p "$OUT"

# Data: training seeds 0..95 of every shipped scenario; held-out seeds 900000..900009.
$FB dataset keypoints --seeds 0:96 --out data/kp-train
$FB dataset keypoints --seeds 900000:900010 --out data/kp-heldout

train() {  # representation scheme
  $FB train keypoints --data data/kp-train --repr "$1" --scheme "$2" --epochs "$EPOCHS" \
    --batch-size 8 --lr 1e-3 --schedule cosine --threads 1 --out "$OUT/$1-$2.pt" --resume
}
(train color axis; train masked_color axis; train heatmap axis) > "$OUT/slot_a.log" 2>&1 &
(train color paper8; train masked_color paper8; train heatmap paper8) > "$OUT/slot_b.log" 2>&1 &
wait

$FB eval compare --data data/kp-heldout --seed 900000 --n 10 --out docs/keypoints \
  --weights "$OUT"/{heatmap,color,masked_color}-{paper8,axis}.pt
