"""Encode -> decode round trips of the paper's three representations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.keypoints.encodings import (
    COLOR_MAX_DIST_PX,
    REPRESENTATIONS,
    decode,
    encode,
    encode_batch,
)


def _case(seed: int = 0):
    rng = np.random.default_rng(seed)
    kp = rng.uniform(30, 98, (8, 2))
    mask = np.zeros((128, 128), bool)
    mask[20:110, 25:105] = True  # every keypoint has tube pixels around it
    return kp, mask


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_round_trip_within_half_a_pixel(representation):
    for seed in range(5):
        kp, mask = _case(seed)
        maps = encode(representation, kp, 128, mask)
        uv, conf = decode(representation, maps, len(kp), mask)
        assert np.abs(uv - kp).max() < 0.5, (representation, np.abs(uv - kp).max())
        assert (conf > 0.9).all()


@pytest.mark.parametrize("representation", ("color", "masked_color"))
def test_vector_votes_survive_noise_and_outlier_pixels(representation):
    kp, mask = _case(1)
    rng = np.random.default_rng(3)
    maps = encode(representation, kp, 128, mask)
    noisy = maps + rng.normal(0, 0.02, maps.shape).astype(np.float32)
    # A block of pixels that point somewhere else entirely.
    noisy[:, 30:50, 30:50] = rng.uniform(0, 1, (maps.shape[0], 20, 20))
    uv, _ = decode(representation, noisy, len(kp), mask)
    assert np.median(np.linalg.norm(uv - kp, axis=1)) < 1.0


def test_heatmap_peak_is_subpixel_and_confidence_drops_with_peak():
    kp = np.array([[40.3, 70.8]])
    maps = encode("heatmap", kp, 128)
    uv, conf = decode("heatmap", 0.5 * maps, 1)
    assert np.abs(uv - kp).max() < 0.05
    assert conf[0] == pytest.approx(0.5 * maps.max(), abs=1e-6)


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_batched_torch_encoding_equals_numpy(representation):
    rng = np.random.default_rng(0)
    kp = rng.uniform(-20, 148, (3, 7, 2))
    kp[1, 4] = np.nan  # absent keypoint -> zeros
    mask = rng.random((3, 128, 128)) > 0.5
    t = encode_batch(representation, torch.tensor(kp), 128, torch.tensor(mask)).numpy()
    n = np.stack([encode(representation, kp[i], 128, mask[i]) for i in range(3)])
    assert np.abs(t - n).max() < 1e-5


def test_colour_encoding_is_hsv_of_the_vector():
    # One keypoint to the right of a pixel: hue 0 (red); below: hue 1/4 (chartreuse).
    maps = encode("color", np.array([[64.0, 64.0]]), 128)
    v = 32 / COLOR_MAX_DIST_PX
    assert np.allclose(maps[:, 64, 32], [v, 0, 0], atol=1e-6)
    r, g, b = maps[:, 32, 64]  # pixel above the keypoint -> vector points down (+y)
    assert g == pytest.approx(v) and b == pytest.approx(0) and 0 < r < g


def test_unknown_representation_is_named():
    with pytest.raises(ValueError, match="allowed: heatmap, color, masked_color"):
        encode("vectors", np.zeros((1, 2)), 8)
