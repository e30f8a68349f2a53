"""Tube segmentation: bright, low-saturation pixels against the reddish regolith, and
the elongated connected components ("blobs") they form, each with its principal axis.

Colour is judged relative to the frame's own local regolith (a coarse median of its
saturation and value), so a tube in a shadow, under a warm sun or with a dust film is
still "less saturated and no darker than the ground around it", while rocks (darker)
and the ground itself (as saturated as itself) are not.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

SAT_RATIO_MAX = 0.70
"""A tube pixel's saturation is below this fraction of the local regolith's."""
VAL_RATIO_MIN = 0.80
"""A tube pixel's value (brightness) is above this fraction of the local regolith's."""
BG_SCALE = 4
"""Downsampling of the background estimate (speed; the regolith varies slowly)."""
BG_WINDOW_FRAC = 0.12
"""Background median window as a fraction of the image width (several tube widths)."""
MIN_AREA_PX = 40
MIN_ELONGATION = 2.5
"""Square root of the principal eigenvalue ratio of a blob's pixel cloud."""


@dataclass(frozen=True)
class Blob:
    """One elongated bright component of a frame.

    Attributes:
        centroid_px: (2,) mean pixel (u, v) of the component.
        direction_px: (2,) unit principal direction in the image (sign: +u, or +v when vertical).
        ends_px: (2, 2) the component's extreme pixels along ``direction_px`` (first: the
            smaller coordinate along it).
        length_px: extent along the principal direction.
        width_px: area / length (the mean width across it).
        area_px: number of pixels.
        elongation: sqrt of the principal eigenvalue ratio.
        touches_border: the component reaches the image border (it may be cut off).
    """

    centroid_px: np.ndarray
    direction_px: np.ndarray
    ends_px: np.ndarray
    length_px: float
    width_px: float
    area_px: int
    elongation: float
    touches_border: bool

    @property
    def angle_rad(self) -> float:
        """Image-line angle in [0, pi) (sign-free)."""
        return float(np.arctan2(self.direction_px[1], self.direction_px[0]) % np.pi)


def tube_mask(rgb: np.ndarray) -> np.ndarray:
    """(H, W) uint8 mask (0 / 255) of pixels that look like the tube's coating or cap.

    Args:
        rgb: (H, W, 3) uint8 image.
    """
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h, w = hsv.shape[:2]
    small = cv2.resize(hsv, (w // BG_SCALE, h // BG_SCALE), interpolation=cv2.INTER_AREA)
    k = max(3, int(BG_WINDOW_FRAC * w / BG_SCALE) | 1)
    bg = cv2.resize(cv2.medianBlur(small, k), (w, h), interpolation=cv2.INTER_LINEAR)
    s, v = hsv[..., 1].astype(np.float32), hsv[..., 2].astype(np.float32)
    s_bg = np.maximum(bg[..., 1].astype(np.float32), 20.0)
    v_bg = np.maximum(bg[..., 2].astype(np.float32), 10.0)
    mask = ((s < SAT_RATIO_MAX * s_bg) & (v > VAL_RATIO_MIN * v_bg)).astype(np.uint8) * 255
    # Opening removes regolith speckle; closing bridges the dark ID band and cap seam.
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))


def blobs(mask: np.ndarray, *, min_area_px: int = MIN_AREA_PX,
          min_elongation: float = MIN_ELONGATION) -> list[Blob]:
    """The elongated connected components of ``mask``, largest first."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    h, w = mask.shape
    out = []
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if area < min_area_px:
            continue
        vv, uu = np.nonzero(labels[y:y + bh, x:x + bw] == i)
        uv = np.stack([uu + x, vv + y], axis=1).astype(float)
        c = uv.mean(axis=0)
        lam, V = np.linalg.eigh(np.cov((uv - c).T))
        elong = float(np.sqrt(lam[1] / max(lam[0], 1e-6)))
        if elong < min_elongation:
            continue
        d = V[:, 1]
        if d[0] < 0 or (abs(d[0]) < 1e-9 and d[1] < 0):
            d = -d
        t = (uv - c) @ d
        ends = np.stack([c + t.min() * d, c + t.max() * d])
        length = float(t.max() - t.min() + 1.0)
        out.append(Blob(c, d, ends, length, float(area) / length, int(area), elong,
                        bool(x == 0 or y == 0 or x + bw == w or y + bh == h)))
    return sorted(out, key=lambda b: -b.area_px)
