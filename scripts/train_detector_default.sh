#!/usr/bin/env bash
# Regenerates the shipped stage-1 weights, perception/weights/detector.pt, with the recipe
# that made them (2026-12-25, chosen on development seeds: docs/detector/candidate.md; the
# command the checkpoint records): the detector trained from scratch on seeds 0..95 of all
# seven scenarios, plus NavCam frames of seeds 96..191 of dusty and occluded (the hard
# cases at NavCam range), validated each epoch on development seeds 100000..100009 (the
# best epoch is kept). Wrist frames (4 look poses and a rock-only view per scene) are
# stored 416 px wide; NavCam frames (the pair and a rock-only view) also at 0.65 of their
# resolution, 832 x 624, and trained on in 416 x 416 windows, so the network sees every
# camera at 0.65 network pixels per camera pixel (--frame-scale 0.65). No --mars-augment
# (docs/detector/dust_finetune.md). Then the report seeds' evaluation (docs/detector.md).
# Rendering ~80 min and training 45 min (its budget) on 2 cores.
# The weights before (2026-12-13, seeds 0..63 of six scenarios, 16 epochs, one thread) are
# the recipe of commit e475fae^'s version of this script.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
ALL=nominal,low_sun,dusty,occluded,multi_tube,high_mast,mars_yard
$FB dataset detector --scenarios $ALL --seeds 0:96 --out data/det-train
$FB dataset detector --scenarios $ALL --seeds 0:96 --cameras navcam --store-scale 0.65 \
  --out data/det-train-navcam-hr
$FB dataset detector --scenarios dusty,occluded --seeds 96:192 --cameras navcam \
  --store-scale 0.65 --out data/det-train-navcam-hard
$FB dataset detector --scenarios $ALL --seeds 100000:100010 --out data/det-dev
$FB dataset detector --scenarios $ALL --seeds 100000:100010 --cameras navcam --store-scale 0.65 \
  --out data/det-dev-navcam-hr
mkdir -p runs/ship
$FB train detector --data data/det-train data/det-train-navcam-hr data/det-train-navcam-hard \
  --val-data data/det-dev data/det-dev-navcam-hr --frame-scale 0.65 \
  --epochs 24 --patience 6 --time-budget-min 45 --batch-size 16 --width 0.25 --input-size 416 \
  --lr 1e-3 --threads 2 --out runs/ship/detector.pt "$@"
cp runs/ship/detector.pt perception/weights/detector.pt
cp runs/ship/detector.png docs/images/detector_training.png
$FB eval detector --seed 1000000 --n 10 --scenarios $ALL --json docs/detector/eval_shipped.json
