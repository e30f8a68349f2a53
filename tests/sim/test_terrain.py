"""The terrain's vectorised helpers against plain reference loops (byte for byte)."""

from __future__ import annotations

import cv2
import numpy as np

from sim.terrain import (
    _BRIGHT,
    _DARK,
    _PEBBLE_PALETTE,
    Terrain,
    TexturePatch,
    _draw_pebbles,
    _regolith_rgb,
    _sample_pebbles,
    _scaled_to_unit_std,
    grid_faces,
    grid_normals,
)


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


def _meshes_reference(t: Terrain):
    """The original per-call split of the ground mesh between texture patches."""
    rows, cols = t.heights_m.shape
    X, Y = np.meshgrid(np.linspace(t.x0, t.x1, cols), np.linspace(t.y0, t.y1, rows))
    V = np.stack([X, Y, t.heights_m], axis=-1).reshape(-1, 3)
    N = grid_normals(t.heights_m, t.dx, t.dy).reshape(-1, 3)
    faces = grid_faces(rows, cols)
    centre = V[faces].mean(axis=1)
    owner = np.zeros(len(faces), int)
    for k, patch in enumerate(t.textures[1:], start=1):
        inside = ((centre[:, 0] > patch.x0) & (centre[:, 0] < patch.x1)
                  & (centre[:, 1] > patch.y0) & (centre[:, 1] < patch.y1))
        owner[inside] = k
    out = []
    for k, patch in enumerate(t.textures):
        f = faces[owner == k]
        if len(f) == 0:
            continue
        used = np.unique(f)
        remap = np.full(len(V), -1, np.int32)
        remap[used] = np.arange(len(used), dtype=np.int32)
        out.append((V[used], N[used], patch.texcoords(V[used, 0], V[used, 1]), remap[f], k))
    return out


def test_ground_meshes_match_the_reference_split():
    rng = np.random.default_rng(5)
    img = np.zeros((4, 4, 3), np.uint8)
    for patches in (((-1.0, -0.5, 2.0, 1.5), (0.1, -0.2, 0.9, 0.7)),  # coarse + fine
                    ((-1.0, -0.5, 2.0, 1.5),),
                    ((-1.0, -0.5, 2.0, 1.5), (-1.0, -0.5, 2.0, 1.5))):  # fine covers all
        t = Terrain(rng.normal(0, 0.02, (11, 16)), -1.0, -0.5, 2.0, 1.5,
                    tuple(TexturePatch(*r, img) for r in patches))
        got, expected = t.meshes(), _meshes_reference(t)
        assert [k for _, k in got] == [e[-1] for e in expected]
        for (mesh, _), (V, N, uv, faces, _) in zip(got, expected, strict=True):
            for a, b in ((mesh.vertices, V), (mesh.normals, N), (mesh.texcoords, uv),
                         (mesh.faces, faces)):
                assert a.dtype == b.dtype and np.array_equal(a, b)
        assert t.meshes()[0][0].faces is got[0][0].faces  # the split is shared...
        assert not got[0][0].faces.flags.writeable  # ...and read-only


def test_regolith_colour_in_place_matches_the_expressions():
    rng = np.random.default_rng(7)
    albedo = rng.random((33, 17), dtype=np.float32)
    shade = (1 + 0.8 * rng.standard_normal((33, 17))).astype(np.float32)  # clips both ends
    channels = [(_DARK[c] + (_BRIGHT[c] - _DARK[c]) * albedo) * shade * 255.0 for c in range(3)]
    expected = np.stack([np.clip(ch, 0, 255).astype(np.uint8) for ch in channels], axis=-1)
    assert (expected == 0).any() and (expected == 255).any()
    assert np.array_equal(_regolith_rgb(albedo, shade), expected)
    field = rng.standard_normal((40, 30), dtype=np.float32)
    expected_field = 0.04 * field / max(float(field.std()), 1e-6)
    assert np.array_equal(_scaled_to_unit_std(field, 0.04), expected_field)
