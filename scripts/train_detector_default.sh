#!/usr/bin/env bash
# The shipped stage-1 weights, perception/weights/detector.pt: the detector trained from
# scratch on seeds 0..63 of every shipped scenario. Wrist frames (4 look poses and a
# rock-only view per scene) are stored 416 px wide; NavCam frames (the pair and a rock-only
# view) at 0.65 of their resolution, 832 x 624, and trained on in 416 x 416 windows, so the
# network sees every camera at 0.65 network pixels per camera pixel (--frame-scale 0.65):
# a far NavCam tube keeps twice the pixels a 416 letterbox would leave it.
# Rendering ~17 + 10 min and training ~35 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
$FB dataset detector --seeds 0:64 --out data/det-train
$FB dataset detector --seeds 0:64 --cameras navcam --store-scale 0.65 --out data/det-train-navcam-hr
$FB train detector --data data/det-train data/det-train-navcam-hr --frame-scale 0.65 \
  --epochs 16 --patience 5 --batch-size 16 --width 0.25 --input-size 416 --lr 1e-3 \
  --threads 1 --out runs/ship/detector.pt "$@"
cp runs/ship/detector.pt perception/weights/detector.pt
cp runs/ship/detector.png docs/images/detector_training.png
$FB eval detector --seed 900000 --n 10 --json docs/detector/eval_shipped.json
