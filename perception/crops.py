"""Square crops for stage 2, cut from full-resolution frames, with their intrinsics.

A crop is an affine resampling ``uv_crop = A @ [u, v, 1]`` of the frame (a scale
and a shift), so a crop is itself a pinhole camera with ``K_crop = A3 @ K``
(``A3`` is ``A`` with the row ``[0, 0, 1]``): PnP runs in crop pixels directly.
Pixel centres sit at integer coordinates in both images.

The box a crop is cut around comes from the detector at run time and from the
true visible box, jittered the way a detector errs, when making training data.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

CROP_SIZE = 128
BOX_MARGIN = 1.25
"""Crop side over the box's longer side (the tube keeps a margin to the border)."""
MIN_SIDE_PX = 24.0
"""Boxes smaller than this are cut at this side (upsampling further adds nothing)."""


@dataclass(frozen=True)
class Crop:
    """A crop and how it maps to its frame.

    Attributes:
        rgb: (S, S, 3) uint8.
        A: (2, 3) frame pixels -> crop pixels.
        K: (3, 3) intrinsics of the crop (``A3 @ K_frame``).
        box_xyxy: the box it was cut around (frame pixels).
    """

    rgb: np.ndarray
    A: np.ndarray
    K: np.ndarray
    box_xyxy: tuple[float, float, float, float]

    @property
    def scale(self) -> float:
        """Crop pixels per frame pixel."""
        return float(self.A[0, 0])

    def to_frame(self, uv_crop: np.ndarray) -> np.ndarray:
        """(N, 2) crop pixels -> frame pixels."""
        return (np.asarray(uv_crop, float) - self.A[:, 2]) / self.A[0, 0]

    def from_frame(self, uv_frame: np.ndarray) -> np.ndarray:
        """(N, 2) frame pixels -> crop pixels."""
        return np.asarray(uv_frame, float) * self.A[0, 0] + self.A[:, 2]


def crop_affine(box_xyxy, size: int = CROP_SIZE, margin: float = BOX_MARGIN) -> np.ndarray:
    """(2, 3) affine of the square crop centred on a box (inclusive-edge xyxy)."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    side = max(x1 - x0, y1 - y0, 1.0) * margin
    side = max(side, MIN_SIDE_PX)
    s = size / side
    # Box edges are pixel edges; centre in pixel-centre coordinates is mid - 0.5.
    cx, cy = (x0 + x1) / 2 - 0.5, (y0 + y1) / 2 - 0.5
    # uv_crop = s * (uv - c) + (size - 1) / 2
    return np.array([[s, 0.0, (size - 1) / 2 - s * cx], [0.0, s, (size - 1) / 2 - s * cy]])


def cut(image: np.ndarray, A: np.ndarray, size: int = CROP_SIZE, *,
        nearest: bool = False) -> np.ndarray:
    """Resamples ``image`` through ``A``; downscaling is anti-aliased first."""
    s = float(A[0, 0])
    img = image
    if not nearest and s < 0.8:
        # Blur the frame region the crop reads (not the whole frame) before sampling.
        sigma = 0.45 / s
        x0 = int(np.floor((-A[0, 2]) / s)) - int(3 * sigma) - 2
        y0 = int(np.floor((-A[1, 2]) / s)) - int(3 * sigma) - 2
        side = int(np.ceil(size / s)) + 2 * int(3 * sigma) + 4
        H, W = image.shape[:2]
        xa, ya = max(x0, 0), max(y0, 0)
        xb, yb = min(x0 + side, W), min(y0 + side, H)
        if xb > xa and yb > ya:
            region = cv2.GaussianBlur(image[ya:yb, xa:xb], (0, 0), sigma)
            A = A.copy()
            A[:, 2] += s * np.array([xa, ya])
            img = region
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(img, A, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=0)


def make_crop(image: np.ndarray, K: np.ndarray, box_xyxy, size: int = CROP_SIZE,
              margin: float = BOX_MARGIN) -> Crop:
    A = crop_affine(box_xyxy, size, margin)
    A3 = np.vstack([A, [0.0, 0.0, 1.0]])
    box = tuple(float(v) for v in box_xyxy)
    return Crop(cut(image, A, size), A, A3 @ np.asarray(K, float), box)


def jitter_box(box_xyxy, rng: np.random.Generator, *, shift: float = 0.08,
               scale: float = 0.12, aspect: float = 0.08) -> tuple[float, float, float, float]:
    """A box as a detector might report it: centre, size and aspect perturbed.

    Shifts are fractions of the box's longer side; scale and aspect are log-normal.
    """
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    w, h = x1 - x0, y1 - y0
    L = max(w, h)
    cx = (x0 + x1) / 2 + rng.normal(0, shift) * L
    cy = (y0 + y1) / 2 + rng.normal(0, shift) * L
    f = np.exp(rng.normal(0, scale))
    a = np.exp(rng.normal(0, aspect))
    w2, h2 = w * f * a, h * f / a
    return (cx - w2 / 2, cy - h2 / 2, cx + w2 / 2, cy + h2 / 2)
