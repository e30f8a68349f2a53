"""Perception's defaults, one definition each, torch-free: the library's signatures, the
``fetchbench`` CLI and the oracle path (``fetch_tasks.episode``) all import them from here."""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).parent / "weights"
"""The shipped weights (``scripts/train_*_default.sh`` regenerate them)."""
DETECTOR_WEIGHTS = WEIGHTS_DIR / "detector.pt"
KEYPOINT_WEIGHTS = WEIGHTS_DIR / "keypoints.pt"
