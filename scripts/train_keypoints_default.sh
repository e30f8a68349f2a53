#!/usr/bin/env bash
# Regenerates the shipped stage-2 weights, perception/weights/keypoints.pt, with the recipe
# that made them (2026-12-24, shipped in the seventh session; the command the checkpoint
# records): heatmap + axis scheme trained from scratch on training seeds 0..95 of the
# default suite (8,504 crops), validated every epoch on development seeds 100000..100011
# (1,082 crops), cosine over 36 epochs from 1e-3, early stopping with patience 5, the
# best epoch's weights kept, at most 35 minutes on one core (issue 20's run:
# scripts/train_keypoint_convergence.sh). On the machine of 2026-12-24 (AMD EPYC) all 36
# epochs fit the budget (about 60 s each) and the best was epoch 34; on a slower machine
# the budget stops it sooner, before the schedule has decayed: raise --time-budget-min
# there. Then the uncertainty calibration on development seeds
# (perception/weights/uncertainty.json; the covariances belong to the weights).
# Rendering ~15 min, training ~35 min, calibration ~9 min on 2 cores.
# scripts/train_keypoints_candidate.sh is a recipe tried and not shipped (docs/keypoints.md).
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
$FB dataset keypoints --seeds 0:96 --out data/kp-train
$FB dataset keypoints --seeds 100000:100012 --out data/kp-dev
mkdir -p runs/ship
$FB train keypoints --data data/kp-train --val-data data/kp-dev --repr heatmap --scheme axis \
  --epochs 36 --patience 5 --time-budget-min 35 --batch-size 8 --lr 1e-3 --schedule cosine \
  --threads 1 --resume --out runs/ship/keypoints.pt
cp runs/ship/keypoints.pt perception/weights/keypoints.pt
cp runs/ship/keypoints.png docs/images/keypoints_training.png
.venv/bin/python scripts/calibrate_uncertainty.py --seed 100000 --episodes 20 --workers 2 \
  --out-run out/calibration-run
