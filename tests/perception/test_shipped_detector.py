"""The shipped detector finds tubes in scenes the training never saw (test seeds 290,000+)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.defaults import DETECTOR_WEIGHTS
from perception.detector.evaluate import match
from perception.detector.model import TubeDetector

# Held-out recall at the default threshold is ~0.97 (docs/detector.md); 0.85 leaves room for
# a few scenes' noise and still fails on a broken or untrained model (~0).
RECALL_MIN = 0.85
FP_PER_ROCK_FRAME_MAX = 0.5


@pytest.fixture(scope="module")
def frames(renderer):
    from fetch_tasks.views import wrist_look_qs
    from perception.detector.data import render_scene_frames

    recs = []
    for scenario, seed in (("nominal", 290001), ("nominal", 290002), ("multi_tube", 290003),
                           ("high_mast", 290004)):
        # Full-resolution frames (store_scale 1): the detector sees what a camera gives it.
        recs += render_scene_frames(scenario, seed, renderer, wrist_poser=wrist_look_qs,
                                    n_wrist=2, negatives=2, store_scale=1.0)
    return recs


def test_default_weights_load_and_are_small():
    assert DETECTOR_WEIGHTS.is_file() and DETECTOR_WEIGHTS.stat().st_size < 5e6
    det = TubeDetector.load()
    assert det.config.input_size % 32 == 0


def test_shipped_detector_finds_held_out_tubes_and_ignores_rocks(frames):
    det = TubeDetector.load()
    found, fps = [], []
    for r in frames:
        dets = det.detect(r["image"])
        n = r["n_boxes"]
        if r["negative"]:
            fps.append(len(dets))
            continue
        keep = ~r["ignore"][:n]
        found += match(r["boxes"][:n][keep], dets).tolist()
    assert len(found) >= 15
    assert np.mean(found) >= RECALL_MIN, f"recall {np.mean(found):.2f} on {len(found)} tubes"
    assert np.mean(fps) <= FP_PER_ROCK_FRAME_MAX, f"{np.mean(fps):.2f} false positives per frame"
