"""The paper's three keypoint representations: encode from 2D keypoints, decode back.

One map per keypoint, on the crop's pixel grid (pixel centres at integer
coordinates, x right, y down):

- ``heatmap``: a Gaussian of ``HEATMAP_SIGMA_PX`` peaked at the keypoint (1 channel).
- ``color``: per pixel the vector to the keypoint; its direction is the hue and
  its magnitude (over ``COLOR_MAX_DIST_PX``) the value of an HSV colour with full
  saturation, stored as RGB in [0, 1] as in the paper's Fig. 4 (3 channels).
- ``masked_color``: the colour encoding inside the tube mask, black outside.

Decoding returns (N, 2) keypoints and (N,) confidences in [0, 1]. Heatmaps:
argmax near the predicted mask, refined to sub-pixel by a log-parabola fit.
Vector fields: every pixel votes for the point it points at (PVNet's idea) and
a weighted mean shift over the votes picks the keypoint; pixels near the
keypoint vote more precisely (their magnitude error is small in pixels), so
votes are weighted by proximity.
"""

from __future__ import annotations

import numpy as np

REPRESENTATIONS: tuple[str, ...] = ("heatmap", "color", "masked_color")
MAP_LOSSES: tuple[str, ...] = ("image", "mask")
"""Where training counts the maps' error: the whole crop, or the tube's pixels
(``masked_color`` only; ``perception.keypoints.train.loss_fn``)."""

HEATMAP_SIGMA_PX = 2.0
"""Standard deviation of the keypoint Gaussian on a 128-pixel crop."""

COLOR_MAX_DIST_PX = 64.0
"""Vector magnitude mapped to value 1 (larger distances saturate and do not vote). Half the
crop: near a keypoint, where votes are precise, the value is not crushed toward black."""

VOTE_MAX_DIST_PX = 48.0
"""Only pixels this close to their keypoint vote (their encoded vector is sharp)."""

MEAN_SHIFT_BANDWIDTH_PX = 2.0

HEATMAP_MASK_DILATE_PX = 4
"""Heatmap peaks are searched within this distance of the predicted tube mask."""
MIN_MASK_PX = 20


def channels_per_keypoint(representation: str) -> int:
    check_representation(representation)
    return 1 if representation == "heatmap" else 3


def check_representation(representation: str) -> None:
    if representation not in REPRESENTATIONS:
        raise ValueError(f"unknown representation {representation!r}; allowed: "
                         f"{', '.join(REPRESENTATIONS)}")


# -- HSV <-> RGB, vectorised (h in [0, 1), s = 1) ------------------------------------------
def _hsv_to_rgb(h: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Full-saturation HSV -> RGB; ``h`` in [0, 1), ``v`` in [0, 1]; returns (..., 3)."""
    h6 = (h % 1.0) * 6.0
    # Standard piecewise-linear hue ramps, written as a closed form per channel.
    r = np.clip(np.abs(h6 - 3.0) - 1.0, 0.0, 1.0)
    g = np.clip(2.0 - np.abs(h6 - 2.0), 0.0, 1.0)
    b = np.clip(2.0 - np.abs(h6 - 4.0), 0.0, 1.0)
    return np.stack([r, g, b], axis=-1) * v[..., None]


def _rgb_to_hue_value(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB (..., 3) -> hue in [0, 1), value, saturation (for confidence)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx = rgb.max(axis=-1)
    mn = rgb.min(axis=-1)
    c = mx - mn
    safe = np.where(c > 1e-9, c, 1.0)
    h = np.where(mx == r, ((g - b) / safe) % 6.0,
                 np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0))
    h = np.where(c > 1e-9, h / 6.0, 0.0)
    s = np.where(mx > 1e-9, c / np.where(mx > 1e-9, mx, 1.0), 0.0)
    return h % 1.0, mx, s


# -- encode -------------------------------------------------------------------------------
def encode(representation: str, keypoints_uv: np.ndarray, size: int,
           mask: np.ndarray | None = None) -> np.ndarray:
    """Maps of one crop.

    Args:
        representation: one of :data:`REPRESENTATIONS`.
        keypoints_uv: (N, 2) crop pixels (may lie outside the crop; nan = absent).
        size: crop side in pixels.
        mask: (size, size) bool tube mask (needed for ``masked_color``).

    Returns:
        (N * C, size, size) float32 with C = :func:`channels_per_keypoint`;
        channels of keypoint k are ``[k*C:(k+1)*C]``. Absent keypoints give zeros.
    """
    check_representation(representation)
    kp = np.asarray(keypoints_uv, dtype=np.float64).reshape(-1, 2)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float64)
    maps = []
    for u, v in kp:
        if not (np.isfinite(u) and np.isfinite(v)):
            maps.append(np.zeros((channels_per_keypoint(representation), size, size)))
            continue
        dx, dy = u - xs, v - ys
        if representation == "heatmap":
            maps.append(np.exp(-(dx**2 + dy**2) / (2 * HEATMAP_SIGMA_PX**2))[None])
            continue
        hue = (np.arctan2(dy, dx) / (2 * np.pi)) % 1.0
        val = np.clip(np.hypot(dx, dy) / COLOR_MAX_DIST_PX, 0.0, 1.0)
        rgb = _hsv_to_rgb(hue, val).transpose(2, 0, 1)
        if representation == "masked_color":
            if mask is None:
                raise ValueError("masked_color needs the tube mask")
            rgb = rgb * np.asarray(mask, dtype=bool)[None]
        maps.append(rgb)
    return np.concatenate(maps).astype(np.float32)


# -- decode -------------------------------------------------------------------------------
def decode(representation: str, maps: np.ndarray, n_keypoints: int,
           mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints from predicted maps.

    Args:
        maps: (N * C, S, S) predicted maps (see :func:`encode`).
        mask: (S, S) bool predicted tube mask; restricts the voters of
            ``masked_color`` (for ``color`` every pixel votes).

    Returns:
        keypoints_uv: (N, 2) crop pixels.
        confidence: (N,) in [0, 1]: the heatmap peak, or the share of voters
            agreeing with the winner within 2 bandwidths.
    """
    check_representation(representation)
    C = channels_per_keypoint(representation)
    maps = np.asarray(maps, dtype=np.float64)
    if maps.shape[0] != n_keypoints * C:
        raise ValueError(f"{representation} maps for {n_keypoints} keypoints need "
                         f"{n_keypoints * C} channels, got {maps.shape[0]}")
    S = maps.shape[-1]
    out = np.full((n_keypoints, 2), np.nan)
    conf = np.zeros(n_keypoints)
    if representation == "heatmap":
        gate = None
        if mask is not None and np.count_nonzero(mask) >= MIN_MASK_PX:
            # Keypoints lie on the tube's outline: search near the predicted mask only.
            import cv2

            k = 2 * HEATMAP_MASK_DILATE_PX + 1
            gate = cv2.dilate(np.asarray(mask, np.uint8), np.ones((k, k), np.uint8)) > 0
        for k in range(n_keypoints):
            hm = maps[k] if gate is None else np.where(gate, maps[k], -np.inf)
            out[k], conf[k] = _decode_heatmap(hm, maps[k])
        return out, conf
    voters = np.ones((S, S), bool)
    if representation == "masked_color" and mask is not None and mask.sum() >= 3:
        voters = np.asarray(mask, dtype=bool)
    ys, xs = np.mgrid[0:S, 0:S].astype(np.float64)
    for k in range(n_keypoints):
        rgb = maps[3 * k:3 * k + 3].transpose(1, 2, 0)
        out[k], conf[k] = _decode_vectors(rgb, xs, ys, voters)
    return out, conf


def _decode_heatmap(gated: np.ndarray, hm: np.ndarray) -> tuple[np.ndarray, float]:
    """Argmax of ``gated``, then a parabola through the log of ``hm`` at the peak and
    its neighbours (exact for a Gaussian) in x and in y."""
    S = hm.shape[-1]
    iy, ix = np.unravel_index(int(np.argmax(gated)), hm.shape)
    peak = float(hm[iy, ix])
    uv = np.array([ix, iy], float)
    if peak > 1e-6:
        for axis, (i, line) in enumerate(((ix, hm[iy, :]), (iy, hm[:, ix]))):
            if 0 < i < S - 1:
                lm, l0, lp = np.log(np.clip(line[i - 1:i + 2], peak * 1e-4, None))
                den = lm - 2 * l0 + lp
                if den < -1e-9:
                    uv[axis] += float(np.clip(0.5 * (lm - lp) / den, -0.5, 0.5))
    return uv, float(np.clip(peak, 0.0, 1.0))


def _decode_vectors(rgb: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                    voters: np.ndarray) -> tuple[np.ndarray, float]:
    hue, val, sat = _rgb_to_hue_value(np.clip(rgb, 0.0, 1.0))
    dist = val * COLOR_MAX_DIST_PX
    # A saturated value means "at least this far": such pixels cannot vote; nor can
    # colourless ones (no direction).
    use = voters & (val < 0.98) & (sat > 0.5) & (dist < VOTE_MAX_DIST_PX)
    if use.sum() < 3:
        use = voters & (val < 0.98)
    if use.sum() == 0:
        return np.array([np.nan, np.nan]), 0.0
    ang = hue[use] * 2 * np.pi
    votes = np.stack([xs[use] + dist[use] * np.cos(ang), ys[use] + dist[use] * np.sin(ang)],
                     axis=1)
    # Near pixels are precise: weight ~ 1 / (1 + d / 8 px).
    weight = 1.0 / (1.0 + dist[use] / 8.0)
    centre = _mean_shift(votes, weight)
    near = np.linalg.norm(votes - centre, axis=1) < 2 * MEAN_SHIFT_BANDWIDTH_PX
    confidence = float(weight[near].sum() / weight.sum())
    return centre, confidence


def _mean_shift(votes: np.ndarray, weight: np.ndarray, iters: int = 20) -> np.ndarray:
    """Mode of weighted 2D votes: start at the densest 4-px cell, then shift."""
    # Seed: the densest cell of a coarse histogram, so a cloud of outlier votes cannot
    # pull the start; cells cover the crop and a crop-sized margin around it.
    lo, cell, n = -128.0, 4.0, 96
    ij = np.clip(np.floor((votes - lo) / cell).astype(np.int64), 0, n - 1)
    flat = ij[:, 1] * n + ij[:, 0]
    score = np.bincount(flat, weights=weight, minlength=n * n)
    in_best = flat == int(np.argmax(score))
    x = (votes[in_best] * weight[in_best, None]).sum(axis=0) / weight[in_best].sum()
    # Only votes near the seed can move the mode: shift over those.
    near = np.sum((votes - x) ** 2, axis=1) < (6 * MEAN_SHIFT_BANDWIDTH_PX + cell) ** 2
    v, w = votes[near], weight[near]
    h2 = 2 * MEAN_SHIFT_BANDWIDTH_PX**2
    for _ in range(iters):
        k = w * np.exp(-np.sum((v - x) ** 2, axis=1) / h2)
        if k.sum() <= 1e-12:
            break
        x_new = (k[:, None] * v).sum(axis=0) / k.sum()
        done = np.linalg.norm(x_new - x) < 1e-3
        x = x_new
        if done:
            break
    return x


def snap_to_outline(keypoints_uv: np.ndarray, mask: np.ndarray, on_outline: np.ndarray,
                    max_move_px: float = 4.0) -> np.ndarray:
    """Moves outline keypoints onto the nearest boundary of the predicted mask.

    The paper's suggested fix (§4.4): predicted points near the silhouette are pulled
    onto it. Only points within ``max_move_px`` of the boundary move, so a keypoint on
    an occluded part (where the mask ends early) stays where the network put it.

    Args:
        keypoints_uv: (N, 2) crop pixels.
        mask: (S, S) bool predicted mask.
        on_outline: (N,) bool, True for keypoints that lie on the tube's silhouette.
    """
    import cv2

    out = np.array(keypoints_uv, dtype=float, copy=True)
    m = np.asarray(mask, np.uint8)
    if m.sum() < MIN_MASK_PX:
        return out
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return out
    boundary = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(float)
    for k in np.flatnonzero(on_outline):
        if not np.isfinite(out[k]).all():
            continue
        d = np.linalg.norm(boundary - out[k], axis=1)
        j = int(np.argmin(d))
        if d[j] <= max_move_px:
            out[k] = boundary[j]
    return out


def to_display(representation: str, maps: np.ndarray, keypoint: int | None = None) -> np.ndarray:
    """(S, S, 3) float [0, 1] picture of the maps (one keypoint, or all combined)."""
    C = channels_per_keypoint(representation)
    n = maps.shape[0] // C
    ks = range(n) if keypoint is None else [keypoint]
    if representation == "heatmap":
        hm = np.max(np.stack([maps[k] for k in ks]), axis=0)
        hm = hm / max(float(hm.max()), 1e-6)  # predicted peaks are low: show their shape
        return np.repeat(np.clip(hm, 0, 1)[..., None], 3, axis=2)
    k = 0 if keypoint is None else keypoint
    return np.clip(maps[3 * k:3 * k + 3].transpose(1, 2, 0), 0, 1)


def encode_batch(representation: str, keypoints_uv, size: int, mask=None):
    """Torch version of :func:`encode` for a batch (used to make training targets).

    Args:
        keypoints_uv: (B, N, 2) tensor of crop pixels (nan = absent).
        mask: (B, S, S) bool/float tensor (needed for ``masked_color``).

    Returns:
        (B, N * C, S, S) float32 tensor, equal to :func:`encode` per sample.
    """
    import math

    import torch

    check_representation(representation)
    kp = keypoints_uv.to(torch.float32)
    B, N, _ = kp.shape
    present = torch.isfinite(kp).all(dim=-1)  # (B, N)
    kp = torch.nan_to_num(kp, nan=-1e4)
    grid = torch.arange(size, dtype=torch.float32, device=kp.device)
    dx = kp[..., 0, None, None] - grid.view(1, 1, 1, size)  # (B, N, 1, S)
    dy = kp[..., 1, None, None] - grid.view(1, 1, size, 1)  # (B, N, S, 1)
    if representation == "heatmap":
        out = torch.exp(-(dx**2 + dy**2) / (2 * HEATMAP_SIGMA_PX**2))
        return out * present[..., None, None]
    dx, dy = torch.broadcast_tensors(dx, dy)
    hue = torch.remainder(torch.atan2(dy, dx) / (2 * math.pi), 1.0)
    val = torch.clamp(torch.sqrt(dx**2 + dy**2) / COLOR_MAX_DIST_PX, 0.0, 1.0)
    h6 = hue * 6.0
    r = torch.clamp(torch.abs(h6 - 3.0) - 1.0, 0.0, 1.0)
    g = torch.clamp(2.0 - torch.abs(h6 - 2.0), 0.0, 1.0)
    b = torch.clamp(2.0 - torch.abs(h6 - 4.0), 0.0, 1.0)
    rgb = torch.stack([r, g, b], dim=2) * val[:, :, None]  # (B, N, 3, S, S)
    rgb = rgb * present[..., None, None, None]
    if representation == "masked_color":
        if mask is None:
            raise ValueError("masked_color needs the tube mask")
        rgb = rgb * mask.to(torch.float32)[:, None, None]
    return rgb.reshape(B, N * 3, size, size)
