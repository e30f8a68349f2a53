#!/usr/bin/env bash
# Regenerates the shipped stage-1 weights, perception/weights/detector.pt, with the recipe
# that made them (2026-12-13; the command the checkpoint records): the detector trained
# from scratch on seeds 0..63 of every shipped scenario. Wrist frames (4 look poses and a
# rock-only view per scene) are stored 416 px wide; NavCam frames (the pair and a rock-only
# view) at 0.65 of their resolution, 832 x 624, and trained on in 416 x 416 windows, so the
# network sees every camera at 0.65 network pixels per camera pixel (--frame-scale 0.65):
# a far NavCam tube keeps twice the pixels a 416 letterbox would leave it. Then the report
# seeds' evaluation (docs/detector.md). Rendering ~17 + 10 min and training ~35 min on 2
# cores. The scenes have changed since (Mars gravity), so a run today trains on today's
# scenes: the same recipe, not the same bytes. scripts/train_detector_candidate.sh is the
# recipe under test (not what ships).
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
ALL=nominal,low_sun,dusty,occluded,multi_tube,high_mast,mars_yard
$FB dataset detector --seeds 0:64 --out data/det-train
$FB dataset detector --seeds 0:64 --cameras navcam --store-scale 0.65 --out data/det-train-navcam-hr
mkdir -p runs/ship
$FB train detector --data data/det-train data/det-train-navcam-hr --frame-scale 0.65 \
  --epochs 16 --patience 5 --batch-size 16 --width 0.25 --input-size 416 --lr 1e-3 \
  --threads 1 --out runs/ship/detector.pt "$@"
cp runs/ship/detector.pt perception/weights/detector.pt
cp runs/ship/detector.png docs/images/detector_training.png
$FB eval detector --seed 1000000 --n 10 --scenarios $ALL --json docs/detector/eval_shipped.json
