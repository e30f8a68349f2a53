#!/usr/bin/env bash
# REJECTED on development seeds, NOT what ships (docs/detector/dust_finetune.md: dusty AP
# 0.801 -> 0.772 and three times the false positives on rock-only NavCam frames).
# The stage-1 detector fine-tuned for dust (2026-12-24; issue 23): the shipped
# detector of commit 54eae91 (made by scripts/train_detector_default.sh, seeds 0..63 of every
# scenario) trained further, from its weights and anchors (--init), on
#   - 160 new dusty training scenes (seeds 64..223): wrist views and the NavCam pair,
#   - 48 new occluded scenes' NavCam frames (seeds 64..111),
#   - seeds 0..23 of every scenario, both cameras, so that the rest is not forgotten,
# with dust films and cast shadows added in training (--mars-augment), at a third of the
# first training's peak learning rate, validated each epoch on development seeds
# 100290..100295 of every scenario (the best epoch is kept). Rendering ~25 min, training
# <= 30 min on 2 cores. Writes runs/dust/detector.pt; the evaluation on development seeds
# that decided whether it ships follows (docs/detector/dust_finetune.md).
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
ALL=nominal,low_sun,dusty,occluded,multi_tube,high_mast,mars_yard
$FB dataset detector --scenarios dusty --seeds 64:224 --cameras navcam --store-scale 0.65 \
  --out data/ft-dusty-navcam
$FB dataset detector --scenarios dusty --seeds 64:224 --cameras wrist --out data/ft-dusty-wrist
$FB dataset detector --scenarios $ALL --seeds 100290:100296 --cameras navcam --store-scale 0.65 \
  --out data/ft-dev-navcam
$FB dataset detector --scenarios $ALL --seeds 100290:100296 --cameras wrist --out data/ft-dev-wrist
$FB dataset detector --scenarios $ALL --seeds 0:24 --cameras navcam --store-scale 0.65 \
  --out data/ft-navcam
$FB dataset detector --scenarios $ALL --seeds 0:24 --cameras wrist --out data/ft-wrist
$FB dataset detector --scenarios occluded --seeds 64:112 --cameras navcam --store-scale 0.65 \
  --out data/ft-occluded-navcam
mkdir -p runs/dust
git show 54eae91:perception/weights/detector.pt > runs/dust/base.pt
$FB train detector --init runs/dust/base.pt \
  --data data/ft-dusty-navcam data/ft-dusty-wrist data/ft-navcam data/ft-wrist \
  data/ft-occluded-navcam --val-data data/ft-dev-navcam data/ft-dev-wrist \
  --frame-scale 0.65 --mars-augment --epochs 10 --patience 4 --time-budget-min 30 \
  --batch-size 16 --width 0.25 --input-size 416 --lr 3e-4 --threads 2 \
  --out runs/dust/detector.pt "$@"
$FB eval detector --weights runs/dust/base.pt --seed 100290 --n 10 --scenarios $ALL \
  --json runs/dust/eval_dev_base.json
$FB eval detector --weights runs/dust/detector.pt --seed 100290 --n 10 --scenarios $ALL \
  --json runs/dust/eval_dev_dust.json
