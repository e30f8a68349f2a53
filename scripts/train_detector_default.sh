#!/usr/bin/env bash
# The shipped stage-1 weights, perception/weights/detector.pt: the detector trained from
# scratch on seeds 0..63 of every shipped scenario (3,072 frames: NavCam pair, 4 wrist views
# and 2 rock-only frames per scene), then evaluated on held-out seeds 900000..900009.
# Rendering ~17 min and training ~75 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
FB=".venv/bin/fetchbench"
$FB dataset detector --seeds 0:64 --out data/det-train
$FB train detector --data data/det-train --epochs 18 --patience 5 --batch-size 16 \
  --width 0.25 --input-size 416 --lr 1e-3 --threads 1 --out runs/ship/detector.pt "$@"
cp runs/ship/detector.pt perception/weights/detector.pt
cp runs/ship/detector.png docs/images/detector_training.png
$FB eval detector --seed 900000 --n 10 --json docs/detector/eval_shipped.json
