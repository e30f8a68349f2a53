"""Procedural Mars ground: heightfield, regolith texture, rocks and sand drifts.

The ground is one grid of heights. MuJoCo collides against it as a
heightfield; it is drawn as a textured mesh built from the same grid (so the
drawn and the touched surface agree) because a mesh lets sand drifts and the
terrain share one texture mapping.

Relief: multi-octave noise (metre-scale undulation), aeolian ripples (straight
crests with a meander, asymmetric profile) and small impact craters (bowl plus
raised rim). The rover's footprint is levelled so its wheels sit on the ground.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from sim.noise import fractal_noise, gaussian_field
from sim.tube import Mesh


@dataclass(frozen=True)
class TerrainParams:
    """Concrete (already sampled) terrain parameters; see the scenario schema."""

    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    resolution_m: float
    roughness_m: float
    undulation_wavelength_m: float
    ripple_amplitude_m: float
    ripple_wavelength_m: float
    ripple_direction_rad: float
    craters: tuple[tuple[float, float, float], ...]  # (x, y, radius) in metres
    texture_px: int
    detail_rect_m: tuple[float, float, float, float]  # x0, y0, x1, y1 of the fine texture
    detail_texture_px: int
    level_rect_m: tuple[float, float, float, float]  # x0, y0, x1, y1 levelled for the rover


@dataclass(frozen=True)
class TexturePatch:
    """A regolith image draped over an axis-aligned ground rectangle.

    Image row 0 lies along y0 and rows run toward +y; column 0 lies at x0
    (MuJoCo maps texture row 0 to v = 0). ``source`` is the image, or the
    :class:`LazyRegolith` that makes it (with ``index``, which of its images) the first
    time :attr:`image` is read: a scene that is never drawn never pays for its textures.
    """

    x0: float
    y0: float
    x1: float
    y1: float
    source: np.ndarray | LazyRegolith  # (H, W, 3) uint8, or what makes it
    index: int = 0

    @property
    def image(self) -> np.ndarray:
        """(H, W, 3) uint8, made on first use when the patch is lazy."""
        if isinstance(self.source, np.ndarray):
            return self.source
        return self.source.images()[self.index]

    @property
    def size_px(self) -> tuple[int, int]:
        """(height, width) of the image, known without making it."""
        if isinstance(self.source, np.ndarray):
            return self.source.shape[0], self.source.shape[1]
        return self.source.size_px(self.index)

    @property
    def is_made(self) -> bool:
        return isinstance(self.source, np.ndarray) or self.source.made

    def texcoords(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return _texcoords((self.x0, self.y0, self.x1, self.y1), x, y)

    def contains(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        return self.x0 <= x0 and x1 <= self.x1 and self.y0 <= y0 and y1 <= self.y1


def _texcoords(rect: tuple[float, float, float, float], x: np.ndarray,
               y: np.ndarray) -> np.ndarray:
    """(..., 2) texture coordinates (u, v) of world (x, y) in a patch over ``rect``."""
    x0, y0, x1, y1 = rect
    u = (np.asarray(x) - x0) / (x1 - x0)
    v = (np.asarray(y) - y0) / (y1 - y0)
    return np.stack([u, v], axis=-1)


@dataclass(frozen=True)
class Terrain:
    """A sampled ground: heights on a regular grid plus its textures.

    Attributes:
        heights_m: (rows, cols) world Z; row i at y = y0 + i*dy, column j at x = x0 + j*dx.
        x0, y0, x1, y1: extent of the grid in the world frame (metres).
        textures: the whole extent at a coarse scale, then a fine patch over the
            workspace (both drawn from the same albedo fields, so they agree).
    """

    heights_m: np.ndarray
    x0: float
    y0: float
    x1: float
    y1: float
    textures: tuple[TexturePatch, ...]

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights_m.shape

    @property
    def dx(self) -> float:
        return (self.x1 - self.x0) / (self.heights_m.shape[1] - 1)

    @property
    def dy(self) -> float:
        return (self.y1 - self.y0) / (self.heights_m.shape[0] - 1)

    def height_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Ground height (bilinear in the grid) at world (x, y); clamps outside."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        rows, cols = self.heights_m.shape
        fx = np.clip((x - self.x0) / self.dx, 0, cols - 1 - 1e-9)
        fy = np.clip((y - self.y0) / self.dy, 0, rows - 1 - 1e-9)
        j, i = np.floor(fx).astype(int), np.floor(fy).astype(int)
        tx, ty = fx - j, fy - i
        h = self.heights_m
        return ((1 - tx) * (1 - ty) * h[i, j] + tx * (1 - ty) * h[i, j + 1]
                + (1 - tx) * ty * h[i + 1, j] + tx * ty * h[i + 1, j + 1])

    def max_height_in(self, x: float, y: float, radius: float) -> float:
        """Highest ground point in a disc (for dropping objects clear of the ground)."""
        r = np.linspace(-radius, radius, 9)
        X, Y = np.meshgrid(x + r, y + r)
        inside = (X - x) ** 2 + (Y - y) ** 2 <= radius**2 + 1e-12
        return float(self.height_at(X[inside], Y[inside]).max())

    def patch_for(self, x0: float, y0: float, x1: float, y1: float) -> int:
        """Index of the finest texture patch that covers a rectangle."""
        for i in range(len(self.textures) - 1, -1, -1):
            if self.textures[i].contains(x0, y0, x1, y1):
                return i
        return 0

    def meshes(self) -> list[tuple[Mesh, int]]:
        """Visual meshes of the grid, one per texture patch: ``[(mesh, patch index)]``.

        Cells inside the fine patch go to its mesh, the others to the coarse one;
        both share vertex positions along the seam.
        """
        rows, cols = self.heights_m.shape
        xs = np.linspace(self.x0, self.x1, cols)
        ys = np.linspace(self.y0, self.y1, rows)
        X, Y = np.meshgrid(xs, ys)
        V = np.stack([X, Y, self.heights_m], axis=-1).reshape(-1, 3)
        N = grid_normals(self.heights_m, self.dx, self.dy).reshape(-1, 3)
        rects = tuple((t.x0, t.y0, t.x1, t.y1) for t in self.textures)
        return [(Mesh(V[used], N[used], uv, faces), k) for k, used, faces, uv
                in _grid_partition(rows, cols, self.x0, self.y0, self.x1, self.y1, rects)]


@functools.lru_cache(maxsize=4)
def _grid_partition(rows: int, cols: int, x0: float, y0: float, x1: float, y1: float,
                    rects: tuple[tuple[float, float, float, float], ...]
                    ) -> tuple[tuple[int, np.ndarray, np.ndarray, np.ndarray], ...]:
    """How :meth:`Terrain.meshes` splits a grid between texture patches.

    It depends on the grid and the patches' rectangles only, not on the heights,
    so every scene of a scenario shares it (cached; the arrays are read-only).

    Returns:
        ``(patch index, used (n,) vertex indices into the grid, (F, 3) int32 faces
        into the used vertices, (n, 2) texture coordinates)`` per patch with faces.
    """
    xs = np.linspace(x0, x1, cols)
    ys = np.linspace(y0, y1, rows)
    X, Y = np.meshgrid(xs, ys)
    XY = np.stack([X, Y], axis=-1).reshape(-1, 2)
    faces = grid_faces(rows, cols)
    centre = XY[faces].mean(axis=1)
    owner = np.zeros(len(faces), int)
    for k, (px0, py0, px1, py1) in enumerate(rects[1:], start=1):
        inside = ((centre[:, 0] > px0) & (centre[:, 0] < px1)
                  & (centre[:, 1] > py0) & (centre[:, 1] < py1))
        owner[inside] = k
    out = []
    for k, (px0, py0, px1, py1) in enumerate(rects):
        f = faces[owner == k]
        if len(f) == 0:
            continue
        is_used = np.zeros(len(XY), bool)
        is_used[f.ravel()] = True
        used = np.flatnonzero(is_used)  # sorted, as np.unique(f) would be
        remap = np.full(len(XY), -1, np.int32)
        remap[used] = np.arange(len(used), dtype=np.int32)
        uv = _texcoords((px0, py0, px1, py1), XY[used, 0], XY[used, 1])
        part = (k, used, remap[f], uv)
        for a in part[1:]:
            a.setflags(write=False)
        out.append(part)
    return tuple(out)


def grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two counter-clockwise (seen from +Z) triangles per grid cell."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (i * cols + j).ravel()
    b, c, d = a + 1, a + cols + 1, a + cols
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)


def grid_normals(h: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Unit normals (rows, cols, 3) of a height grid."""
    gy, gx = np.gradient(h, dy, dx)
    n = np.stack([-gx, -gy, np.ones_like(h)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def generate_terrain(p: TerrainParams, rng: np.random.Generator,
                     to_sun: np.ndarray | None = None) -> Terrain:
    """Samples heights and texture for one scene (``to_sun`` shades the pebbles)."""
    x0, x1 = p.x_range_m
    y0, y1 = p.y_range_m
    cols = int(round((x1 - x0) / p.resolution_m)) + 1
    rows = int(round((y1 - y0) / p.resolution_m)) + 1
    xs = np.linspace(x0, x1, cols)
    ys = np.linspace(y0, y1, rows)
    X, Y = np.meshgrid(xs, ys)
    extent = max(x1 - x0, y1 - y0)

    base_cells = max(2, int(round(extent / p.undulation_wavelength_m)))
    h = p.roughness_m * gaussian_field((rows, cols), rng, base_cells=base_cells, octaves=5,
                                       persistence=0.45).astype(float)
    ripple_seed = int(rng.integers(2**31))
    h += _ripples(X, Y, p, ripple_seed, rng)
    for cx, cy, radius in p.craters:
        h += _crater(X, Y, cx, cy, radius)

    # Level the rover footprint: blend to the mean height inside it.
    lx0, ly0, lx1, ly1 = p.level_rect_m
    dist = np.hypot(np.maximum(np.maximum(lx0 - X, X - lx1), 0),
                    np.maximum(np.maximum(ly0 - Y, Y - ly1), 0))
    inside = dist == 0
    level = float(h[inside].mean()) if inside.any() else 0.0
    w = np.clip(dist / 0.6, 0, 1)
    w = w * w * (3 - 2 * w)  # smoothstep
    h = level + (h - level) * w
    h -= level  # the rover's ground is z = 0

    # The textures' own stream is drawn here, where they were made when they were made
    # at once, so every draw and every texture byte is what it was; the images are made
    # on first use (LazyRegolith).
    textures = LazyRegolith(p, int(rng.integers(2**31)), ripple_seed, to_sun).patches()
    return Terrain(h.astype(float), x0, y0, x1, y1, textures)


def _ripples(X: np.ndarray, Y: np.ndarray, p: TerrainParams, seed: int,
             rng: np.random.Generator) -> np.ndarray:
    if p.ripple_amplitude_m <= 0:
        return np.zeros_like(X)
    phase = _ripple_phase(X, Y, p, seed)
    # Asymmetric profile (gentle stoss, steeper lee side), patchy amplitude.
    s = np.sin(phase)
    profile = np.sign(s) * np.abs(s) ** 0.7 + 0.25 * np.sin(2 * phase + 0.8)
    patch = fractal_noise(X.shape, np.random.default_rng(rng.integers(2**31)), base_cells=3,
                          octaves=2)
    return p.ripple_amplitude_m * profile * np.clip(1.6 * patch - 0.2, 0, 1)


def _ripple_phase(X: np.ndarray, Y: np.ndarray, p: TerrainParams, seed: int) -> np.ndarray:
    """Phase of the ripple crests; deterministic in (p, seed) at any sampling of (X, Y)."""
    d = np.array([np.cos(p.ripple_direction_rad), np.sin(p.ripple_direction_rad)])
    along = X * d[0] + Y * d[1]
    across = -X * d[1] + Y * d[0]
    r = np.random.default_rng(seed)
    k = r.uniform(0.8, 1.6, 3)
    ph = r.uniform(0, 2 * np.pi, 3)
    meander = sum(0.35 * np.sin(kk * across + pp) / (i + 1)
                  for i, (kk, pp) in enumerate(zip(k, ph, strict=True)))
    return 2 * np.pi * (along / p.ripple_wavelength_m) + 2 * np.pi * meander


def _crater(X: np.ndarray, Y: np.ndarray, cx: float, cy: float, radius: float) -> np.ndarray:
    """Fresh small crater: parabolic bowl (depth ~0.15 D) and a raised rim."""
    r = np.hypot(X - cx, Y - cy) / radius
    depth = 0.3 * radius
    rim = 0.06 * radius
    bowl = np.where(r < 1, depth * (r**2 - 1) + rim, 0.0)
    ejecta = np.where(r >= 1, rim * np.exp(-((r - 1) / 0.35) ** 2) * r**-2.0, 0.0)
    return bowl + ejecta


def _patch_rects(p: TerrainParams) -> list[tuple[tuple[float, float, float, float], int]]:
    """(rectangle, image size px) of each regolith patch: the whole extent, then the fine
    patch over the workspace (a patch of size 0 or an empty rectangle is left out)."""
    x0, x1 = p.x_range_m
    y0, y1 = p.y_range_m
    return [(rect, size) for rect, size in (((x0, y0, x1, y1), p.texture_px),
                                            (p.detail_rect_m, p.detail_texture_px))
            if size > 0 and rect[2] > rect[0] and rect[3] > rect[1]]


class LazyRegolith:
    """The regolith images of one terrain, made together the first time one is asked for
    (:func:`regolith_images`, from the texture stream's seed) and kept."""

    def __init__(self, p: TerrainParams, seed: int, ripple_seed: int,
                 to_sun: np.ndarray | None) -> None:
        self._args = (p, seed, ripple_seed, to_sun)
        self._rects = _patch_rects(p)
        self._images: tuple[np.ndarray, ...] | None = None

    @property
    def made(self) -> bool:
        return self._images is not None

    def size_px(self, index: int) -> tuple[int, int]:
        size = self._rects[index][1]
        return size, size

    def images(self) -> tuple[np.ndarray, ...]:
        if self._images is None:
            p, seed, ripple_seed, to_sun = self._args
            self._images = regolith_images(p, np.random.default_rng(seed), ripple_seed,
                                           to_sun)
        return self._images

    def patches(self) -> tuple[TexturePatch, ...]:
        return tuple(TexturePatch(*rect, source=self, index=k)
                     for k, (rect, _) in enumerate(self._rects))


def regolith_images(p: TerrainParams, tr: np.random.Generator, ripple_seed: int,
                    to_sun: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Procedural regolith images (H, W, 3) uint8 of :func:`_patch_rects`' patches: the
    whole extent, then a fine patch over the workspace; ``tr`` is the textures' stream.

    Both sample the same world-space albedo fields and pebble list, so they
    agree where they meet. Albedo varies at several scales (bright dust-rich
    ground, darker coarse sand and granule lags, fine grain); ripple crests
    are a touch brighter; pebbles (2-15 mm: dark basalt, dust-coated and light
    clasts) are lit from the sun's side with a soft shadow on the other.
    """
    x0, x1 = p.x_range_m
    y0, y1 = p.y_range_m
    F = 1024  # albedo fields over the whole extent (~1 cm per cell on 10 m)
    broad = fractal_noise((F, F), tr, base_cells=4, octaves=3) - 0.5
    lags = fractal_noise((F, F), tr, base_cells=40, octaves=3) - 0.5
    albedo = np.clip(0.5 + 0.6 * broad + 0.8 * lags, 0.0, 1.0).astype(np.float32)
    pebbles = _sample_pebbles(tr, (x1 - x0) * (y1 - y0), (x0, y0, x1, y1))
    light = np.array([1.0, -1.0]) if to_sun is None else np.asarray(to_sun[:2], dtype=float)
    light = light / max(np.linalg.norm(light), 1e-9)

    out = []
    for rect, size in _patch_rects(p):
        rx0, ry0, rx1, ry1 = rect
        u = rx0 + (np.arange(size, dtype=np.float32) + 0.5) * (rx1 - rx0) / size
        v = ry0 + (np.arange(size, dtype=np.float32) + 0.5) * (ry1 - ry0) / size
        map_x = np.broadcast_to(((u - x0) / (x1 - x0) * F - 0.5)[None, :], (size, size))
        map_y = np.broadcast_to(((v - y0) / (y1 - y0) * F - 0.5)[:, None], (size, size))
        t = cv2.remap(albedo, np.ascontiguousarray(map_x), np.ascontiguousarray(map_y),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # Granular texture at a few millimetres to centimetres, then per-pixel grain.
        px_m = (rx1 - rx0) / size
        shade = np.ones((size, size), np.float32)
        for scale_m, amp in ((0.03, 0.04), (0.008, 0.05)):
            sigma = scale_m / px_m / 2
            if sigma < 0.5:
                continue
            field = cv2.GaussianBlur(tr.standard_normal((size, size), dtype=np.float32),
                                     (0, 0), sigma)
            shade += _scaled_to_unit_std(field, amp)
        grain = cv2.GaussianBlur(tr.standard_normal((size, size), dtype=np.float32), (0, 0),
                                 0.7)
        shade += _scaled_to_unit_std(grain, 0.05)
        if p.ripple_amplitude_m > 0:
            # Ripple crests collect coarser, slightly brighter grains.
            lo = max(64, size // 4)
            U, Vv = np.meshgrid(np.linspace(rx0, rx1, lo), np.linspace(ry0, ry1, lo))
            crest = np.cos(_ripple_phase(U, Vv, p, ripple_seed)).astype(np.float32)
            crest = cv2.resize(crest, (size, size), interpolation=cv2.INTER_LINEAR)
            crest *= 0.05
            crest += 1.0
            shade *= crest
        img = _regolith_rgb(t, shade)
        _draw_pebbles(img, pebbles, rect, light)
        out.append(img)
    return tuple(out)


def _scaled_to_unit_std(field: np.ndarray, amp: float) -> np.ndarray:
    """``amp * field / field.std()`` (float32, the same bits), computed in ``field``'s memory."""
    std = max(float(field.std()), 1e-6)
    field *= amp
    field /= std
    return field


def _regolith_rgb(albedo: np.ndarray, shade: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 colour of albedo in [0, 1] between dark and bright, times shade.

    Per channel ``(dark + (bright - dark) * albedo) * shade * 255`` in float32,
    clipped and truncated, one buffer reused for the three channels.
    """
    buf = np.empty_like(albedo, dtype=np.float32)
    planes = []
    for c in range(3):
        np.multiply(albedo, _BRIGHT[c] - _DARK[c], out=buf)
        buf += _DARK[c]
        buf *= shade
        buf *= 255.0
        np.clip(buf, 0, 255, out=buf)
        planes.append(buf.astype(np.uint8))
    return cv2.merge(planes)


_BRIGHT = np.array([0.66, 0.49, 0.36], np.float32)
_DARK = np.array([0.44, 0.31, 0.23], np.float32)
_PEBBLE_PALETTE = np.array([[70, 60, 55], [118, 78, 54], [150, 102, 70], [190, 165, 140]],
                           float)


def _sample_pebbles(rng: np.random.Generator, area_m2: float,
                    rect: tuple[float, float, float, float]) -> np.ndarray:
    """Pebbles in world coordinates: columns x, y, size, kind, angle, aspect, tone."""
    n = int(area_m2 * rng.uniform(800, 1600))
    size = 0.002 * (1 - rng.random(n)) ** (-1 / 1.6)
    keep = size < 0.015
    n = int(keep.sum())
    x0, y0, x1, y1 = rect
    return np.stack([
        rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), size[keep],
        np.searchsorted([0.35, 0.7, 0.93], rng.random(n)), rng.uniform(0, 180, n),
        rng.uniform(0.5, 1.0, n), rng.uniform(0.8, 1.2, n)], axis=1)


def _draw_pebbles(img: np.ndarray, pebbles: np.ndarray, rect: tuple[float, float, float, float],
                  to_sun_xy: np.ndarray) -> None:
    """Draws the pebbles that fall inside ``rect`` as shaded ellipses.

    Pebble after pebble: a shadow offset away from the sun, the body, and on the
    larger ones a highlight toward the sun. The ellipses' parameters are computed
    for all pebbles at once; only the drawing is a loop.
    """
    rx0, ry0, rx1, ry1 = rect
    H, W = img.shape[:2]
    px_per_m_x = W / (rx1 - rx0)
    px_per_m_y = H / (ry1 - ry0)
    inside = ((pebbles[:, 0] > rx0 - 0.01) & (pebbles[:, 0] < rx1 + 0.01)
              & (pebbles[:, 1] > ry0 - 0.01) & (pebbles[:, 1] < ry1 + 0.01))
    p = pebbles[inside]
    a = p[:, 2] / 2 * px_per_m_x
    drawn = ~(a < 0.7)  # smaller pebbles are left to the grain
    p, a = p[drawn], a[drawn]
    x, y, _, kind, angle, aspect, tone = p.T
    b = np.maximum(0.5, a * aspect)
    px = (x - rx0) * px_per_m_x
    py = (y - ry0) * px_per_m_y
    dx, dy = to_sun_xy
    base = _PEBBLE_PALETTE[kind.astype(int)] * tone[:, None]
    scale = 16  # cv2 fixed-point: 4 fractional bits

    def fixed(u: np.ndarray, v: np.ndarray) -> list[list[int]]:
        # astype truncates toward zero, as int() does; cv2 takes [x, y] lists as points
        return np.stack([u * scale, v * scale], 1).astype(np.int64).tolist()

    axes = np.stack([a * scale, b * scale], 1).astype(np.int64)
    rows = zip(fixed(px - dx * a * 0.6, py - dy * a * 0.6), fixed(px, py), axes.tolist(),
               (axes // 2).tolist(), fixed(px + dx * a * 0.35, py + dy * a * 0.35),
               angle.tolist(), (base * 0.4).tolist(), base.clip(0, 255).tolist(),
               (base * 1.3).clip(0, 255).tolist(), (a >= 1.5).tolist(), strict=True)
    aa = cv2.LINE_AA
    for shadow, centre, ax, ax_half, high, ang, c_shadow, c_body, c_high, lit in rows:
        cv2.ellipse(img, shadow, ax, ang, 0, 360, c_shadow, -1, aa, 4)
        cv2.ellipse(img, centre, ax, ang, 0, 360, c_body, -1, aa, 4)
        if lit:
            cv2.ellipse(img, high, ax_half, ang, 0, 360, c_high, -1, aa, 4)


# -- rocks -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Rock:
    """A convex rock resting (partly sunk) on the ground.

    Attributes:
        vertices: (V, 3) hull points in the rock frame (metres).
        pos: (3,) world position of the rock frame.
        quat: (4,) MuJoCo quaternion of the rock frame.
        rgb: (3,) colour.
        size_m: longest dimension.
        occluder: placed on purpose between a tube and the cameras.
    """

    vertices: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgb: np.ndarray
    size_m: float
    occluder: bool = False


def rock_shape(size_m: float, rng: np.random.Generator, n_points: int = 40) -> np.ndarray:
    """Random convex rock: a perturbed, flattened ellipsoid's points (hull taken by MuJoCo).

    Returns (n, 3) points with the rock's longest axis about ``size_m`` long.
    """
    d = rng.standard_normal((n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    axes = size_m / 2 * np.array([1.0, rng.uniform(0.6, 0.95), rng.uniform(0.45, 0.8)])
    r = rng.uniform(0.8, 1.0, (n_points, 1))  # chips and facets
    return d * axes * r


def rock_colour(rng: np.random.Generator, dust: float) -> np.ndarray:
    """Basalt grey to dust-coated reddish brown."""
    basalt = np.array([0.26, 0.24, 0.23]) * rng.uniform(0.75, 1.25)
    dusty = np.array([0.48, 0.34, 0.25]) * rng.uniform(0.8, 1.1)
    t = np.clip(dust + rng.normal(0, 0.15), 0, 1)
    return basalt * (1 - t) + dusty * t


def drift_mesh(terrain: Terrain, T_world_tube: np.ndarray, length_m: float, radius_m: float,
               burial: float, from_seal_end: bool,
               rng: np.random.Generator) -> tuple[Mesh, int]:
    """Sand drift covering ``burial`` of a tube's length, as a visual-only mesh.

    The drift is the terrain raised over part of the tube: its surface rises
    smoothly from the ground to just over the tube top along the buried part
    and falls back to (just under) the ground around it. It uses the
    terrain's texture mapping, so it blends into the ground.
    """
    centre = T_world_tube[:3, 3]
    axis = T_world_tube[:3, 2].copy()
    axis[2] = 0
    axis /= max(np.linalg.norm(axis), 1e-9)
    if from_seal_end:
        axis = -axis  # s measured from the buried end
    side = np.array([-axis[1], axis[0], 0.0])
    # Along-axis coordinate s in [0, L] from the buried end; buried where s < burial*L.
    end = centre[:2] - axis[:2] * length_m / 2
    s_cut = burial * length_m
    half_width = radius_m * 5 + 0.02
    n_s, n_w = 48, 24
    s_lo, s_hi = -0.05, s_cut + 0.06
    S, Wd = np.meshgrid(np.linspace(s_lo, s_hi, n_s), np.linspace(-half_width, half_width, n_w))
    XY = end[None, None, :] + S[..., None] * axis[:2] + Wd[..., None] * side[:2]
    ground = terrain.height_at(XY[..., 0], XY[..., 1])
    # Height of the tube's top above the ground along the drift.
    top = centre[2] + radius_m + 0.003 - ground
    crest = np.clip(top, 0.002, None)
    # Profile across: smooth mound wider than the tube; along: plateau then taper.
    across = np.exp(-((Wd / (radius_m * 2.6)) ** 2))
    along = 1 / (1 + np.exp((S - s_cut) / 0.008))  # soft edge at the burial line
    along *= np.clip((S - s_lo) / 0.05, 0, 1)
    wobble = 1 + 0.25 * (fractal_noise(S.shape, rng, base_cells=4, octaves=2) - 0.5)
    lift = crest * np.clip(across * 1.25, 0, 1) * along * wobble
    # Either clearly above the ground or clearly below it (no z-fighting where
    # the drift thins out); below, the terrain mesh shows instead.
    Z = ground + np.where(lift > 0.0015, lift, -0.002)
    V = np.stack([XY[..., 0], XY[..., 1], Z], axis=-1)
    rows, cols = S.shape
    dxw = (2 * half_width) / (n_w - 1)
    dss = (s_hi - s_lo) / (n_s - 1)
    normals = grid_normals(Z, dss, dxw)  # components along (s, w, z); rotate to world
    n_world = (normals[..., 0:1] * axis + normals[..., 1:2] * side
               + normals[..., 2:3] * np.array([0, 0, 1.0]))
    n_world /= np.linalg.norm(n_world, axis=-1, keepdims=True)
    # Columns run along the axis, rows along ``side`` (axis x side = +Z), so the
    # grid's faces are counter-clockwise seen from above.
    k = terrain.patch_for(XY[..., 0].min(), XY[..., 1].min(), XY[..., 0].max(),
                          XY[..., 1].max())
    uv = terrain.textures[k].texcoords(XY[..., 0], XY[..., 1]).reshape(-1, 2)
    return Mesh(V.reshape(-1, 3), n_world.reshape(-1, 3), uv, grid_faces(rows, cols)), k
