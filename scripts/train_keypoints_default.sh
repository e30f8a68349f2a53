#!/usr/bin/env bash
# The shipped stage-2 weights, perception/weights/keypoints.pt: the comparison's best
# (heatmap + axis scheme, 6 epochs, see scripts/train_keypoint_comparison.sh) trained on to
# 24 epochs. The cosine schedule is recomputed for 24 epochs on resume (a warm restart at
# 0.75e-3 that decays to 1e-5). About 35 min on 2 cores after the comparison.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
$FB dataset keypoints --seeds 0:96 --out data/kp-train
if [ ! -f runs/keypoints/heatmap-axis.pt ]; then
  $FB train keypoints --data data/kp-train --repr heatmap --scheme axis --epochs 6 \
    --batch-size 8 --lr 1e-3 --schedule cosine --threads 1 --out runs/keypoints/heatmap-axis.pt
fi
mkdir -p runs/ship
cp runs/keypoints/heatmap-axis.pt runs/ship/keypoints.pt
cp runs/keypoints/heatmap-axis.resume.pt runs/ship/keypoints.resume.pt
$FB train keypoints --data data/kp-train --repr heatmap --scheme axis --epochs 24 \
  --batch-size 8 --lr 1e-3 --schedule cosine --threads 2 --resume --out runs/ship/keypoints.pt
cp runs/ship/keypoints.pt perception/weights/keypoints.pt
cp runs/ship/keypoints.png docs/images/keypoints_training.png
