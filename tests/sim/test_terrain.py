"""The terrain's vectorised helpers against plain reference loops (byte for byte)."""

from __future__ import annotations

import cv2
import numpy as np

from sim.terrain import _PEBBLE_PALETTE, _draw_pebbles, _sample_pebbles


def _draw_pebbles_reference(img, pebbles, rect, to_sun_xy):
    """The original one-pebble-at-a-time loop."""
    rx0, ry0, rx1, ry1 = rect
    H, W = img.shape[:2]
    px_per_m_x = W / (rx1 - rx0)
    px_per_m_y = H / (ry1 - ry0)
    inside = ((pebbles[:, 0] > rx0 - 0.01) & (pebbles[:, 0] < rx1 + 0.01)
              & (pebbles[:, 1] > ry0 - 0.01) & (pebbles[:, 1] < ry1 + 0.01))
    dx, dy = to_sun_xy
    scale = 16
    for x, y, s, k, ang, asp, tone in pebbles[inside]:
        a = s / 2 * px_per_m_x
        if a < 0.7:
            continue
        b = max(0.5, a * asp)
        px = (x - rx0) * px_per_m_x
        py = (y - ry0) * px_per_m_y
        base = _PEBBLE_PALETTE[int(k)] * tone
        axes = (int(a * scale), int(b * scale))
        shadow = (int((px - dx * a * 0.6) * scale), int((py - dy * a * 0.6) * scale))
        cv2.ellipse(img, shadow, axes, ang, 0, 360, (base * 0.4).tolist(), -1, cv2.LINE_AA, 4)
        cv2.ellipse(img, (int(px * scale), int(py * scale)), axes, ang, 0, 360,
                    base.clip(0, 255).tolist(), -1, cv2.LINE_AA, 4)
        if a >= 1.5:
            hi = (int((px + dx * a * 0.35) * scale), int((py + dy * a * 0.35) * scale))
            cv2.ellipse(img, hi, (axes[0] // 2, axes[1] // 2), ang, 0, 360,
                        (base * 1.3).clip(0, 255).tolist(), -1, cv2.LINE_AA, 4)


def test_draw_pebbles_matches_the_reference_loop():
    rng = np.random.default_rng(3)
    world = (-0.5, -0.4, 0.5, 0.6)
    pebbles = _sample_pebbles(rng, 1.0, world)
    # Sizes from grain (not drawn) to highlighted; rectangles whose edges cut pebbles.
    for rect, size in ((world, 256), ((-0.1, 0.0, 0.3, 0.4), 300)):
        for to_sun in (np.array([0.6, -0.8]), np.array([-1.0, 0.0])):
            img = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
            expected = img.copy()
            _draw_pebbles_reference(expected, pebbles, rect, to_sun)
            _draw_pebbles(img, pebbles, rect, to_sun)
            assert np.array_equal(img, expected)
    empty = np.zeros((16, 16, 3), np.uint8)
    _draw_pebbles(empty, pebbles[:0], world, np.array([1.0, 0.0]))
    assert not empty.any()
