#!/usr/bin/env bash
# The recipe under test for the next stage-1 weights (NOT what ships:
# scripts/train_detector_default.sh regenerates perception/weights/detector.pt). Run on
# 2026-12-25 with --time-budget-min 45 and judged in docs/detector/candidate.md. It writes
# its candidate to runs/candidate/ and leaves the shipped files alone. The detector trained
# from scratch on training seeds 0..95 of every shipped scenario, plus NavCam frames of
# seeds 96..191 of dusty and occluded (the hard cases at NavCam range), validated each
# epoch on development seeds 100000..100009 (the best epoch is kept). Wrist frames (4 look
# poses and a rock-only view per scene) are stored 416 px wide; NavCam frames (the pair and
# a rock-only view) at 0.65 of their resolution, 832 x 624, and trained on in 416 x 416
# windows, so the network sees every camera at 0.65 network pixels per camera pixel
# (--frame-scale 0.65). No --mars-augment: its painted dust films tripled the false
# positives on rock-only NavCam frames in the dust fine-tune (docs/detector/dust_finetune.md).
# Judged against the shipped weights on the same frames of development seeds
# 100,450-100,459, which neither training nor best-epoch selection saw.
# Rendering took 80 min and 45 min of training 13 epochs on 2 cores.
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
mkdir -p runs/candidate
$FB train detector --data data/det-train data/det-train-navcam-hr data/det-train-navcam-hard \
  --val-data data/det-dev data/det-dev-navcam-hr --frame-scale 0.65 \
  --epochs 24 --patience 6 --time-budget-min 60 --batch-size 16 --width 0.25 --input-size 416 \
  --lr 1e-3 --threads 2 --out runs/candidate/detector.pt "$@"
JUDGE="--seed 100450 --n 10 --scenarios $ALL --data data/det-judge-100450"
$FB eval detector --weights runs/candidate/detector.pt $JUDGE \
  --json runs/candidate/judge_dev_candidate.json
$FB eval detector --weights perception/weights/detector.pt $JUDGE \
  --json runs/candidate/judge_dev_shipped.json
