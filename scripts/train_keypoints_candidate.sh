#!/usr/bin/env bash
# The recipe under test for the next stage-2 weights (NOT what ships:
# scripts/train_keypoints_default.sh regenerates perception/weights/keypoints.pt). Run at
# reduced size on 2026-12-22 it did worse than the shipped weights (docs/keypoints.md), so
# it writes its candidate to runs/candidate/ and leaves the shipped files alone; ship one
# only after it passes the rule in docs/keypoints.md. Heatmap + axis scheme (the
# comparison's winner), trained from scratch on training seeds of every
# shipped scenario (0..119) plus more of the hard ones (120..239 of low_sun, dusty and
# occluded), validated each epoch on development seeds (100000..100011), with the Mars
# photometric augmentation (dust films, low-sun shadows, gamma). Early stopping after 4
# epochs without a lower validation keypoint error; at most 60 minutes of training on 2
# cores. Then the uncertainty calibration on development seeds (the covariances belong to
# the weights). Rendering ~1.5 h, training <= 1 h, calibration ~15 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
ALL=nominal,low_sun,dusty,occluded,multi_tube,high_mast,mars_yard
$FB dataset keypoints --scenarios $ALL --seeds 0:120 --out data/kp-train
$FB dataset keypoints --scenarios low_sun,dusty,occluded --seeds 120:240 --out data/kp-train-hard
$FB dataset keypoints --scenarios $ALL --seeds 100000:100012 --out data/kp-dev
mkdir -p runs/candidate
$FB train keypoints --data data/kp-train data/kp-train-hard --val-data data/kp-dev \
  --repr heatmap --scheme axis --epochs 16 --patience 4 --time-budget-min 60 \
  --batch-size 8 --lr 1e-3 --schedule cosine --photometric mars --threads 2 \
  --out runs/candidate/keypoints.pt "$@"
.venv/bin/python scripts/calibrate_uncertainty.py --seed 100100 --episodes 15 \
  --keypoint-weights runs/candidate/keypoints.pt --out runs/candidate/uncertainty.json \
  --out-run out/calibration-run-candidate
