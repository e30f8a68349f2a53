"""The tube model: dimensions, meshes, colliders and keypoint definitions."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera import CameraModel, intrinsics_from_fovy
from sim.errors import ScenarioError
from sim.transforms import make_T, rot_x, rot_y, rot_z
from sim.tube import SCHEMES, TubeGeometry, canonical_T_world_tube


def test_defaults_match_public_figures():
    g = TubeGeometry()
    assert g.length_m < 0.152  # under 6 in
    assert g.mass_kg < 0.057
    assert g.outer_diameter_m == pytest.approx(0.016)
    assert g.cap_diameter_m > g.outer_diameter_m  # the ends differ in shape


@pytest.mark.parametrize("kwargs", [
    {"length_m": 0.01}, {"outer_diameter_m": 0.1}, {"cap_diameter_m": 0.01},
    {"mass_kg": 0.0}, {"dome_height_m": 0.02}, {"cap_length_m": 0.2},
])
def test_invalid_geometry_raises(kwargs):
    with pytest.raises(ScenarioError, match="invalid tube geometry"):
        TubeGeometry(**kwargs)


def test_every_dimension_is_configurable():
    g = TubeGeometry(length_m=0.12, outer_diameter_m=0.02, cap_diameter_m=0.022)
    kp = g.keypoints("axis")
    tip = kp.p_tube[kp.names.index("closed_tip")]
    top = kp.p_tube[kp.names.index("seal_top")]
    assert top[2] - tip[2] == pytest.approx(0.12)
    assert g.body_mesh().vertices[:, :2].max() == pytest.approx(0.01, abs=1e-9)


@pytest.mark.parametrize("mesh_name", ["body_mesh", "cap_mesh"])
def test_mesh_normals_point_outward_and_faces_agree(mesh_name):
    g = TubeGeometry()
    mesh = getattr(g, mesh_name)()
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0)
    v = mesh.vertices[mesh.faces]
    face_n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (np.einsum("ij,ij->i", face_n, mesh.normals[mesh.faces].mean(axis=1)) > 0).all()
    assert mesh.texcoords.min() >= 0 and mesh.texcoords.max() <= 1


def test_meshes_span_the_tube():
    g = TubeGeometry()
    z = np.concatenate([g.body_mesh().vertices[:, 2], g.cap_mesh().vertices[:, 2]])
    assert z.min() == pytest.approx(g.z_tip)
    assert z.max() == pytest.approx(g.z_top)


def test_colliders_are_primitives_covering_the_length():
    g = TubeGeometry()
    geoms = g.collision_geoms()
    assert {c["type"] for c in geoms} <= {"capsule", "cylinder"}
    lo = min(c["pos"][2] - c["size"][1] - (c["size"][0] if c["type"] == "capsule" else 0)
             for c in geoms)
    hi = max(c["pos"][2] + c["size"][1] for c in geoms)
    assert lo == pytest.approx(g.z_tip)
    assert hi == pytest.approx(g.z_top)


def test_schemes_have_distinct_named_ends():
    g = TubeGeometry()
    assert SCHEMES == ("paper8", "axis")
    paper = g.keypoints("paper8")
    assert len(paper.names) == 8
    # The paper's tail keypoints 1, 2, 3 and 8 are on the closed end, 4..7 on the cap.
    tail = [0, 1, 2, 7]
    assert (paper.p_tube[tail, 2] < 0).all() and (np.delete(paper.p_tube, tail, 0)[:, 2] > 0).all()
    axis = g.keypoints("axis")
    assert "closed_tip" in axis.names and "seal_top" in axis.names
    on_axis = [n for n, p in zip(axis.names, axis.p_tube, strict=True) if np.hypot(*p[:2]) == 0]
    assert {"closed_tip", "centre", "seal_top"} <= set(on_axis)
    with pytest.raises(ValueError, match="allowed: paper8, axis"):
        g.keypoints("corners")


def _camera_looking_at(target: np.ndarray, eye: np.ndarray) -> CameraModel:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return CameraModel("test", intrinsics_from_fovy(45, 640, 480),
                       make_T(np.stack([x, y, z], 1), eye), 640, 480)


@pytest.mark.parametrize("roll", [0.0, 0.7, 2.0, -2.9])
def test_keypoints_do_not_depend_on_physical_roll(roll):
    g = TubeGeometry()
    base = make_T(rot_z(0.4) @ rot_y(np.pi / 2), np.array([1.3, 0.1, 0.01]))
    rolled = base.copy()
    rolled[:3, :3] = base[:3, :3] @ rot_z(roll)
    cam = _camera_looking_at(base[:3, 3], np.array([0.0, 0.0, 1.0]))
    for scheme in SCHEMES:
        kp = g.keypoints(scheme).p_tube
        uv = []
        for T in (base, rolled):
            Tc = canonical_T_world_tube(T, cam.centre_world)
            uv.append(cam.project(kp @ Tc[:3, :3].T + Tc[:3, 3])[0])
        np.testing.assert_allclose(uv[0], uv[1], atol=1e-9)


@pytest.mark.parametrize("yaw", np.linspace(-np.pi, np.pi, 7))
def test_paper8_is_anticlockwise_on_screen(yaw):
    g = TubeGeometry()
    T = make_T(rot_z(yaw) @ rot_y(np.pi / 2) @ rot_x(0.1), np.array([1.3, 0.0, 0.01]))
    cam = _camera_looking_at(T[:3, 3], np.array([-0.05, 0.2, 1.0]))
    Tc = canonical_T_world_tube(T, cam.centre_world)
    uv = cam.project(g.keypoints("paper8").p_tube @ Tc[:3, :3].T + Tc[:3, 3])[0]
    u, v = uv[:, 0], -uv[:, 1]  # y up, as seen on screen
    area = 0.5 * np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v)
    assert area > 0


def test_canonical_pose_keeps_centre_and_axis():
    T = make_T(rot_z(1.0) @ rot_y(1.2), np.array([1.0, 0.2, 0.05]))
    Tc = canonical_T_world_tube(T, np.array([0.0, 0.0, 1.5]))
    np.testing.assert_allclose(Tc[:3, 3], T[:3, 3])
    np.testing.assert_allclose(Tc[:3, 2], T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(Tc[:3, :3].T @ Tc[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(Tc[:3, :3]) == pytest.approx(1.0)
    away = Tc[:3, 3] - np.array([0.0, 0.0, 1.5])
    assert np.dot(Tc[:3, 1], away) > 0  # +Y points away from the viewer


def test_visual_mesh_is_closed_with_the_expected_volume():
    g = TubeGeometry()
    mesh = g.trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    np.testing.assert_allclose(mesh.bounds, [[-g.cap_radius_m, -g.cap_radius_m, g.z_tip],
                                             [g.cap_radius_m, g.cap_radius_m, g.z_top]], atol=1e-6)
    # Volume of the profile: half-ellipsoid dome + body cylinder + cap (chamfer ignored).
    r, rc = g.radius_m, g.cap_radius_m
    expected = (2 / 3 * np.pi * r**2 * g.dome_height_m
                + np.pi * r**2 * (g.z_cap - g.z_dome) + np.pi * rc**2 * g.cap_length_m)
    assert mesh.volume == pytest.approx(expected, rel=0.02)
