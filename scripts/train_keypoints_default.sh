#!/usr/bin/env bash
# Regenerates the shipped stage-2 weights, perception/weights/keypoints.pt, with the recipe
# that made them (2026-12-13; the command each checkpoint records): the comparison's best
# (heatmap + axis scheme, 6 epochs, as scripts/train_keypoint_comparison.sh trains it)
# trained on to 24 epochs. The cosine schedule is recomputed for 24 epochs on resume (a warm
# restart at 0.75e-3 that decays to 1e-5). Then the uncertainty calibration on development
# seeds (perception/weights/uncertainty.json; the covariances belong to the weights).
# Rendering ~50 min, training ~35 min after the comparison, calibration ~15 min on 2 cores.
# The scenes have changed since the weights were made (Mars gravity settles the tubes
# differently), so a run today trains on today's scenes: the same recipe, not the same bytes.
# scripts/train_keypoints_candidate.sh is the recipe under test (not what ships).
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
.venv/bin/python scripts/calibrate_uncertainty.py --seed 100000 --episodes 20 --workers 2 \
  --out-run out/calibration-run
