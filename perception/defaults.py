"""Perception's defaults, one definition each, torch-free: the library's signatures, the
``fetchbench`` CLI and the oracle path (``fetch_tasks.episode``) all import them from here."""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).parent / "weights"
"""The shipped weights (``scripts/train_*_default.sh`` regenerate them)."""
DETECTOR_WEIGHTS = WEIGHTS_DIR / "detector.pt"
KEYPOINT_WEIGHTS = WEIGHTS_DIR / "keypoints.pt"

DETECTOR_THRESHOLD = 0.25
"""The detector's minimum detection score: ``TubeDetector``, ``TwoStageConfig``, the
episode's ``EstimatorConfig`` and ``--detector-threshold`` / ``--threshold``."""
DETECTOR_WIDTH = 0.25
"""The detector's filter multiplier (1.0 = the paper's): ``DetectorConfig``,
``DetectorTrainOptions`` and ``train detector --width``; the shipped detector's."""
KEYPOINT_EPOCHS = 12
"""Epochs of ``train keypoints`` (``TrainOptions.epochs``)."""
