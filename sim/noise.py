"""Band-limited random fields for terrain heights and procedural textures."""

from __future__ import annotations

import cv2
import numpy as np


def gaussian_field(shape: tuple[int, int], rng: np.random.Generator, *, base_cells: int = 4,
                   octaves: int = 5, persistence: float = 0.5, wrap_x: bool = False) -> np.ndarray:
    """Multi-octave value noise (fBm) on a grid: zero mean, about unit variance.

    Each octave is a grid of Gaussian values with twice the cells of the one
    before, upsampled with bicubic interpolation and weighted by
    ``persistence**k``.

    Args:
        shape: (rows, cols) of the output.
        rng: the random stream (determinism comes from it alone).
        base_cells: cells across the coarsest octave (along the longer side).
        octaves: number of octaves.
        persistence: amplitude ratio between consecutive octaves.
        wrap_x: make the field periodic across columns (for textures wrapped
            around a cylinder).

    Returns:
        (rows, cols) float32 field.
    """
    H, W = shape
    total = np.zeros((H, W), np.float32)
    norm = 0.0
    for k in range(octaves):
        cells = base_cells * 2**k
        cy = max(2, int(round(cells * H / max(H, W))) + 1)
        cx = max(2, int(round(cells * W / max(H, W))) + 1)
        amp = persistence**k
        total += amp * _upsample(rng.standard_normal((cy, cx)), H, W, wrap_x)
        norm += amp**2
    return total / np.sqrt(norm)


def fractal_noise(shape: tuple[int, int], rng: np.random.Generator, *, base_cells: int = 4,
                  octaves: int = 5, persistence: float = 0.5, wrap_x: bool = False) -> np.ndarray:
    """:func:`gaussian_field` mapped to mean ~0.5 and clipped to [0, 1]."""
    field = gaussian_field(shape, rng, base_cells=base_cells, octaves=octaves,
                           persistence=persistence, wrap_x=wrap_x)
    return np.clip(0.5 + 0.17 * field, 0.0, 1.0)


def _upsample(grid: np.ndarray, H: int, W: int, wrap_x: bool) -> np.ndarray:
    grid = grid.astype(np.float32)
    if not wrap_x:
        return cv2.resize(grid, (W, H), interpolation=cv2.INTER_CUBIC)
    cx = grid.shape[1] - 1  # the last column is a duplicate of the first
    grid = grid[:, :cx]
    pad = 2
    padded = np.concatenate([grid[:, -pad:], grid, grid[:, :pad]], axis=1)
    big_w = int(round(W * (cx + 2 * pad) / cx))
    up = cv2.resize(padded, (big_w, H), interpolation=cv2.INTER_CUBIC)
    start = int(round(W * pad / cx))
    return up[:, start:start + W]
