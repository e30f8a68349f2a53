"""Triangle meshes of a MuJoCo scene: what viewers draw of the model (no viewer here).

Each geom becomes vertices and faces in its body's frame (primitives are tessellated,
mesh geoms kept as compiled), a body's visual geoms (groups 0-2; group 3 holds the hidden
colliders) merge into one vertex-coloured mesh, the rocks into one, and the terrain grid
with its texture into another. :mod:`fetch_tasks.recording` hands them to rerun.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
import trimesh

from sim.scene import World
from sim.transforms import quat_to_mat

VISUAL_GROUPS = (0, 1, 2)
"""Geom groups that are drawn; group 3 holds the hidden colliders."""


@dataclass(frozen=True)
class TriangleMesh:
    """A triangle mesh in the frame its maker names (a body's, or the world's).

    Attributes:
        vertices: (N, 3) float64 positions (m).
        faces: (F, 3) int32 vertex indices.
        vertex_colours: (N, 3) uint8 RGB, or None.
        texcoords: (N, 2) texture coordinates of ``texture``, or None.
        texture: (H, W, 3) uint8 RGB image, or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colours: np.ndarray | None = None
    texcoords: np.ndarray | None = None
    texture: np.ndarray | None = None


def geom_colour(m: mujoco.MjModel, g: int) -> np.ndarray:
    """(3,) uint8 RGB of a geom: its material's colour, else its own."""
    rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
    return (np.clip(rgba[:3], 0, 1) * 255).astype(np.uint8)


def geom_triangles(m: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (in the geom's frame) and faces of a geom; None for planes and heightfields."""
    t, s = int(m.geom_type[g]), m.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        k = m.geom_dataid[g]
        v0, nv = m.mesh_vertadr[k], m.mesh_vertnum[k]
        f0, nf = m.mesh_faceadr[k], m.mesh_facenum[k]
        return m.mesh_vert[v0:v0 + nv].astype(float), m.mesh_face[f0:f0 + nf].astype(np.int32)
    if t == G.mjGEOM_BOX:
        tm = trimesh.creation.box(extents=2 * s[:3])
    elif t == G.mjGEOM_CYLINDER:
        tm = trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=24)
    elif t == G.mjGEOM_CAPSULE:
        tm = trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[12, 12])
    elif t in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID):
        tm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        tm.apply_scale(s[:3] if t == G.mjGEOM_ELLIPSOID else s[0])
    else:
        return None
    return np.asarray(tm.vertices, float), np.asarray(tm.faces, np.int32)


def merged_mesh(m: mujoco.MjModel, geoms: list[int]) -> TriangleMesh | None:
    """Geoms of one body as one vertex-coloured mesh in that body's frame (None if none
    of them has triangles)."""
    vs, fs, cs, n = [], [], [], 0
    for g in geoms:
        tri = geom_triangles(m, g)
        if tri is None:
            continue
        v, f = tri
        v = v @ quat_to_mat(m.geom_quat[g]).T + m.geom_pos[g]
        vs.append(v)
        fs.append(f + n)
        cs.append(np.repeat(geom_colour(m, g)[None], len(v), axis=0))
        n += len(v)
    if not vs:
        return None
    return TriangleMesh(np.concatenate(vs), np.concatenate(fs), np.concatenate(cs))


def visual_geoms(m: mujoco.MjModel, body: int) -> list[int]:
    """The drawn geoms (:data:`VISUAL_GROUPS`) of a body."""
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == body
            and m.geom_group[g] in VISUAL_GROUPS]


def body_mesh(m: mujoco.MjModel, body: int) -> TriangleMesh | None:
    """The visual geoms of a body, merged into one mesh in the body's frame."""
    return merged_mesh(m, visual_geoms(m, body))


def rock_mesh(world: World) -> TriangleMesh | None:
    """The world body's visual geoms but the ground (the rocks), as one mesh in the world
    frame (the world body's)."""
    m = world.model
    geoms = [g for g in visual_geoms(m, 0)
             if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
             and (m.geom_contype[g] or m.geom_conaffinity[g])]  # rocks collide; ground mesh not
    return merged_mesh(m, geoms)


def terrain_mesh(world: World, stride: int, texture_px: int) -> TriangleMesh:
    """The ground grid (every ``stride``-th sample, world frame) with its coarse texture
    (at most ``texture_px`` on a side)."""
    ter = world.terrain
    h = ter.heights_m[::stride, ::stride]
    rows, cols = h.shape
    xs = np.linspace(ter.x0, ter.x1, ter.heights_m.shape[1])[::stride]
    ys = np.linspace(ter.y0, ter.y1, ter.heights_m.shape[0])[::stride]
    X, Y = np.meshgrid(xs, ys)
    V = np.stack([X, Y, h], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (i * cols + j).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + cols + 1], 1),
                            np.stack([a, a + cols + 1, a + cols], 1)]).astype(np.int32)
    patch = ter.textures[0]
    tex = patch.image
    if max(tex.shape[:2]) > texture_px:
        tex = cv2.resize(tex, (texture_px, texture_px), interpolation=cv2.INTER_AREA)
    uv = patch.texcoords(V[:, 0], V[:, 1])
    return TriangleMesh(V, faces, texcoords=uv, texture=np.ascontiguousarray(tex))
