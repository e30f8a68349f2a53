"""The Mars Sample Return sample tube: geometry, meshes, colliders and keypoints.

This module is the one place that knows the tube's shape. Everything else
(scene assembly, ground truth, perception's PnP model) asks it.

Tube frame: origin at the geometric centre, +Z along the symmetry axis toward
the seal/cap end, -Z toward the closed (domed) end. The body is symmetric
about Z; the two ends differ in shape (flat cap vs dome), diameter (the cap is
wider) and finish (bare titanium vs white coating), so they can be told apart.

Public figures: length under 6 in (15.2 cm), mass under 57 g, titanium with a
white exterior coating. The outer diameter is not published; 16 mm is the
default and every dimension is configurable.

Keypoints are defined in the *canonical* tube frame: the roll about the axis
is chosen per viewer so that the tube's +Y points away from the camera (see
:func:`canonical_T_world_tube`). The points with x != 0 then lie on the
silhouette, which depends on the viewing direction and never on the tube's
physical roll, so roll is canonicalised and never a source of error.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sim.errors import ScenarioError
from sim.transforms import make_T

SCHEMES: tuple[str, ...] = ("paper8", "axis")
"""Keypoint schemes: the paper's 8 outline corners and the symmetry-aware axis scheme."""

AXIS_TUBE = np.array([0.0, 0.0, 1.0])
"""Symmetry axis in the tube frame (points to the seal end)."""

# Finishes (linear RGB in [0, 1]).
WHITE_COAT_RGB = np.array([0.93, 0.93, 0.91])
TITANIUM_RGB = np.array([0.60, 0.60, 0.62])
ID_BAND_RGB = np.array([0.35, 0.36, 0.40])
MARS_DUST_RGB = np.array([0.66, 0.45, 0.30])


@dataclass(frozen=True)
class TubeGeometry:
    """Dimensions of a sample tube (metres, kilograms).

    Attributes:
        length_m: tip of the closed end to the top of the seal cap.
        outer_diameter_m: diameter of the coated body.
        cap_length_m: length of the seal cap (bare titanium) at the +Z end.
        cap_diameter_m: the cap is a little wider than the body.
        dome_height_m: height of the rounded closed end.
        cap_chamfer_m: chamfer on the cap's top edge.
        mass_kg: total mass.
    """

    length_m: float = 0.150
    outer_diameter_m: float = 0.016
    cap_length_m: float = 0.018
    cap_diameter_m: float = 0.0185
    dome_height_m: float = 0.006
    cap_chamfer_m: float = 0.0015
    mass_kg: float = 0.050

    def __post_init__(self) -> None:
        checks = [
            (0.03 <= self.length_m <= 0.30, "length_m must be in [0.03, 0.30]"),
            (0.004 <= self.outer_diameter_m <= 0.05, "outer_diameter_m must be in [0.004, 0.05]"),
            (
                self.outer_diameter_m <= self.cap_diameter_m <= 1.5 * self.outer_diameter_m,
                "cap_diameter_m must be in [outer_diameter_m, 1.5 * outer_diameter_m]",
            ),
            (
                0.002 <= self.cap_length_m <= 0.3 * self.length_m,
                "cap_length_m must be in [0.002, 0.3 * length_m]",
            ),
            (
                0.0 < self.dome_height_m <= self.outer_diameter_m / 2,
                "dome_height_m must be in (0, outer_diameter_m / 2]",
            ),
            (
                0.0 <= self.cap_chamfer_m < min(self.cap_length_m, self.cap_diameter_m / 2) / 2,
                "cap_chamfer_m must be >= 0 and small next to the cap",
            ),
            (0.001 <= self.mass_kg <= 1.0, "mass_kg must be in [0.001, 1.0]"),
        ]
        for ok, message in checks:
            if not ok:
                raise ScenarioError(f"invalid tube geometry: {message} (got {self})")

    # -- derived dimensions -------------------------------------------------
    @property
    def radius_m(self) -> float:
        return self.outer_diameter_m / 2

    @property
    def cap_radius_m(self) -> float:
        return self.cap_diameter_m / 2

    @property
    def z_tip(self) -> float:
        """Z of the closed end's tip."""
        return -self.length_m / 2

    @property
    def z_dome(self) -> float:
        """Z where the dome meets the cylindrical body."""
        return -self.length_m / 2 + self.dome_height_m

    @property
    def z_cap(self) -> float:
        """Z of the step from the body to the wider cap."""
        return self.length_m / 2 - self.cap_length_m

    @property
    def z_top(self) -> float:
        """Z of the flat top of the seal cap."""
        return self.length_m / 2

    @property
    def inertia_diag(self) -> np.ndarray:
        """Principal inertia (solid cylinder approximation) about the centre, kg m^2."""
        m, r, L = self.mass_kg, self.radius_m, self.length_m
        i_perp = m * (3 * r**2 + L**2) / 12
        return np.array([i_perp, i_perp, m * r**2 / 2])

    # -- keypoints ------------------------------------------------------------
    def keypoints(self, scheme: str) -> Keypoints:
        """Named 3D keypoints of a scheme in the canonical tube frame."""
        if scheme == "paper8":
            return self._paper8
        if scheme == "axis":
            return self._axis
        raise ValueError(f"unknown keypoint scheme {scheme!r}; allowed: {', '.join(SCHEMES)}")

    @cached_property
    def _paper8(self) -> Keypoints:
        # The paper's 8 outline corners, numbered anti-clockwise as seen by the
        # camera (canonical roll: +X to the image right when +Z is up). 1, 2, 3
        # and 8 sit on the closed (tail) end, 4..7 on the seal cap.
        r, rc = self.radius_m, self.cap_radius_m
        rt = rc - self.cap_chamfer_m
        # Mid-dome points: half the radius, on the dome's elliptical profile.
        z_mid = self.z_dome - self.dome_height_m * np.sqrt(1 - 0.5**2)
        pts = [
            ("tail_dome_left", (-r / 2, 0, z_mid)),  # 1
            ("tail_dome_right", (+r / 2, 0, z_mid)),  # 2
            ("tail_shoulder_right", (+r, 0, self.z_dome)),  # 3
            ("cap_step_right", (+rc, 0, self.z_cap)),  # 4
            ("cap_top_right", (+rt, 0, self.z_top)),  # 5
            ("cap_top_left", (-rt, 0, self.z_top)),  # 6
            ("cap_step_left", (-rc, 0, self.z_cap)),  # 7
            ("tail_shoulder_left", (-r, 0, self.z_dome)),  # 8
        ]
        return Keypoints("paper8", tuple(n for n, _ in pts), np.array([p for _, p in pts]))

    @cached_property
    def _axis(self) -> Keypoints:
        # Symmetry-aware: points on the axis (roll-free by construction) plus
        # the silhouette ends of each end face, so PnP has non-collinear points.
        r, rc = self.radius_m, self.cap_radius_m
        rt = rc - self.cap_chamfer_m
        pts = [
            ("closed_tip", (0, 0, self.z_tip)),
            ("closed_left", (-r, 0, self.z_dome)),
            ("closed_right", (+r, 0, self.z_dome)),
            ("centre", (0, 0, 0)),
            ("seal_left", (-rt, 0, self.z_top)),
            ("seal_right", (+rt, 0, self.z_top)),
            ("seal_top", (0, 0, self.z_top)),
        ]
        return Keypoints("axis", tuple(n for n, _ in pts), np.array([p for _, p in pts]))

    # -- meshes ---------------------------------------------------------------
    def body_mesh(self, n_theta: int = 48) -> Mesh:
        """Coated body: closed dome + cylinder up to the cap step (textured)."""
        r, h = self.radius_m, self.dome_height_m
        s = np.linspace(0.0, np.pi / 2, 9)
        dome = [(r * np.sin(a), self.z_dome - h * np.cos(a)) for a in s]
        body = [(r, self.z_dome), (r, self.z_cap)]
        return _revolve([dome, body], n_theta, self.z_tip, self.length_m)

    def cap_mesh(self, n_theta: int = 48) -> Mesh:
        """Bare-titanium seal cap: step ring, side, chamfer and flat top."""
        r, rc = self.radius_m, self.cap_radius_m
        c = self.cap_chamfer_m
        step = [(r, self.z_cap), (rc, self.z_cap)]
        side = [(rc, self.z_cap), (rc, self.z_top - c)]
        sections = [step, side]
        if c > 0:
            sections.append([(rc, self.z_top - c), (rc - c, self.z_top)])
        sections.append([(rc - c, self.z_top), (0.0, self.z_top)])
        return _revolve(sections, n_theta, self.z_tip, self.length_m)

    def trimesh(self, n_theta: int = 48):
        """Body and cap as one closed :class:`trimesh.Trimesh` (tube frame, metres).

        For export (OBJ/STL), volume and watertightness checks, and drawing the
        tube in other tools; the seams between sections are merged.
        """
        import trimesh

        parts = [self.body_mesh(n_theta), self.cap_mesh(n_theta)]
        meshes = [trimesh.Trimesh(m.vertices, m.faces, process=False) for m in parts]
        mesh = trimesh.util.concatenate(meshes)
        mesh.merge_vertices(digits_vertex=9)
        return mesh

    def collision_geoms(self) -> list[dict]:
        """Primitive colliders in the tube frame (meshes collide as hulls).

        Returns dicts with MuJoCo geom fields: ``type`` ('capsule'|'cylinder'),
        ``size`` and ``pos``, plus ``name`` suffix.
        """
        r, rc = self.radius_m, self.cap_radius_m
        # Capsule: rounded end approximates the dome; ends where the cap starts.
        z0, z1 = self.z_tip + r, self.z_cap
        cap_half = self.cap_length_m / 2
        return [
            {"name": "body", "type": "capsule", "size": (r, (z1 - z0) / 2, 0),
             "pos": (0, 0, (z0 + z1) / 2)},
            {"name": "cap", "type": "cylinder", "size": (rc, cap_half, 0),
             "pos": (0, 0, self.z_top - cap_half)},
        ]


@dataclass(frozen=True)
class Keypoints:
    """Named 3D keypoints of one scheme in the canonical tube frame.

    Attributes:
        scheme: 'paper8' or 'axis'.
        names: one name per point.
        p_tube: (N, 3) coordinates in metres.
    """

    scheme: str
    names: tuple[str, ...]
    p_tube: np.ndarray


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh with per-vertex normals and texture coordinates."""

    vertices: np.ndarray  # (V, 3) float
    normals: np.ndarray  # (V, 3) float, unit
    texcoords: np.ndarray  # (V, 2) float in [0, 1]
    faces: np.ndarray  # (F, 3) int, counter-clockwise seen from outside


def _revolve(sections: list[list[tuple[float, float]]], n_theta: int, z0: float,
             length: float) -> Mesh:
    """Surface of revolution about Z from (r, z) profile sections.

    Each section gets its own vertices so creases between sections stay sharp;
    within a section normals are smooth. Texture u wraps around the axis,
    v runs along Z from the closed tip (0) to the cap top (1).
    """
    theta = np.linspace(0.0, 2 * np.pi, n_theta + 1)  # duplicated seam column
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    verts, norms, uvs, faces = [], [], [], []
    offset = 0
    for prof in sections:
        prof = np.asarray(prof, dtype=float)
        # 2D outward normals of the profile (r, z): tangent (dr, dz) -> (dz, -dr).
        tang = np.gradient(prof, axis=0) if len(prof) > 2 else np.repeat(
            (prof[1:] - prof[:-1]), 2, axis=0)
        n2 = np.stack([tang[:, 1], -tang[:, 0]], axis=1)
        n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
        for (r, z), (nr, nz) in zip(prof, n2, strict=True):
            verts.append(np.stack([r * cos_t, r * sin_t, np.full_like(theta, z)], axis=1))
            norms.append(np.stack([nr * cos_t, nr * sin_t, np.full_like(theta, nz)], axis=1))
            uvs.append(np.stack([theta / (2 * np.pi), np.full_like(theta, (z - z0) / length)],
                                axis=1))
        m = len(theta)
        for i in range(len(prof) - 1):
            a = offset + i * m + np.arange(n_theta)
            b = a + m
            # Quads (a, a+1, b+1, b); outward winding depends on profile direction.
            faces.append(np.stack([a, a + 1, b + 1], axis=1))
            faces.append(np.stack([a, b + 1, b], axis=1))
        offset += len(prof) * m
    V = np.concatenate(verts)
    N = np.concatenate(norms)
    F = np.concatenate(faces)
    # Make winding agree with the normals (outward): flip faces whose geometric
    # normal points against the mean vertex normal. Degenerate faces (at r=0) skip.
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    fn = np.cross(e1, e2)
    keep = np.linalg.norm(fn, axis=1) > 1e-14
    F, fn = F[keep], fn[keep]
    flip = np.einsum("ij,ij->i", fn, N[F].mean(axis=1)) < 0
    F[flip] = F[flip][:, ::-1]
    return Mesh(V, N, np.concatenate(uvs), F.astype(np.int32))


def canonical_T_world_tube(T_world_tube: np.ndarray, p_world_viewer: np.ndarray) -> np.ndarray:
    """Re-rolls a tube pose about its axis so that its +Y points away from the viewer.

    The tube is symmetric about Z, so this changes nothing physical; it fixes
    the frame in which the silhouette keypoints are defined.

    Args:
        T_world_tube: (4, 4) pose of the tube.
        p_world_viewer: (3,) camera centre in the world frame.

    Returns:
        (4, 4) pose with the same centre and axis, roll canonicalised. When the
        viewer looks along the axis (no defined silhouette) the roll is kept.
    """
    R = T_world_tube[:3, :3]
    z = R[:, 2]
    centre = T_world_tube[:3, 3]
    away = centre - np.asarray(p_world_viewer, dtype=float)
    away_perp = away - np.dot(away, z) * z
    n = np.linalg.norm(away_perp)
    if n < 1e-9 * max(np.linalg.norm(away), 1e-9):
        return T_world_tube.copy()
    y = away_perp / n
    x = np.cross(y, z)
    return make_T(np.stack([x, y, z], axis=1), centre)


def dust_texture(dust: float, up_tube: np.ndarray, rng: np.random.Generator,
                 geometry: TubeGeometry, width: int = 256, height: int = 256) -> np.ndarray:
    """Texture of the coated body with a film of Mars dust.

    Dust settles on the upward-facing side: ``up_tube`` is world +Z expressed
    in the tube frame after the tube came to rest.

    Args:
        dust: coverage in [0, 1] (0 clean white, 1 fully coated).
        up_tube: (3,) unit vector.
        rng: random generator for the film's patchiness.
        geometry: the tube (for the ID band position).

    Returns:
        (height, width, 3) uint8 image; u (columns) wraps around the axis,
        v (rows) runs from the closed tip (row 0) to the cap top.
    """
    from sim.noise import fractal_noise  # local: keeps tube importable without scipy paths

    u = (np.arange(width) + 0.5) / width
    theta = 2 * np.pi * u
    # Upward-facing factor of each column (normal (cos, sin, 0) dotted with up).
    up_face = np.cos(theta) * up_tube[0] + np.sin(theta) * up_tube[1]
    noise = fractal_noise((height, width), rng, base_cells=6, octaves=4, wrap_x=True)
    # A film, not a coat: even at dust = 1 some white shows through, most on the
    # sides and the underside, so a dusty tube still reads as a tube.
    coverage = dust * (0.55 + 0.45 * up_face)[None, :] + 0.5 * (noise - 0.5) * (0.3 + dust)
    coverage = 0.85 * np.clip((coverage - 0.1) * 1.5, 0.0, 1.0)
    fine = fractal_noise((height, width), rng, base_cells=40, octaves=2, wrap_x=True)
    colour = WHITE_COAT_RGB * (0.97 + 0.06 * fine[..., None])
    dust_rgb = MARS_DUST_RGB * (0.85 + 0.3 * noise[..., None])
    img = colour * (1 - coverage[..., None]) + dust_rgb * coverage[..., None]
    # A narrow grey ID band just below the cap, dulled by the same dust.
    v = (np.arange(height) + 0.5) / height
    z = geometry.z_tip + v * geometry.length_m
    band = (z > geometry.z_cap - 0.010) & (z < geometry.z_cap - 0.006)
    band_rgb = ID_BAND_RGB * (1 - coverage[band, :, None]) + dust_rgb[band] * coverage[
        band, :, None]
    img[band] = band_rgb
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
