"""The classical example estimator (examples/classical): synthetic stereo and wrist views
of a known tube, an empty frame, and one rendered development scene."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "examples" / "classical"))

from fetchbench_classical import make_estimator  # noqa: E402
from fetchbench_classical.geometry import fundamental_matrix  # noqa: E402

from perception.estimate import Observation, TubeEstimate  # noqa: E402
from sim.camera import CameraModel  # noqa: E402
from sim.render import Frame  # noqa: E402
from sim.transforms import make_T, rot_x  # noqa: E402

W, H = 1280, 960
K = np.array([[1100.0, 0.0, (W - 1) / 2], [0.0, 1100.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
REGOLITH_RGB = (165, 105, 70)
COATING_RGB = (245, 232, 212)
# OpenCV camera axes in the world (x forward, y left, z up): looking along +x.
R_WORLD_CAM_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R_WORLD_CAM_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def navcam_pair() -> tuple[CameraModel, CameraModel]:
    """A stereo pair 1 m up, 0.2 m apart along world y, pitched 40 degrees down."""
    R = R_WORLD_CAM_FORWARD @ rot_x(np.radians(-40.0))
    return (CameraModel("navcam_left", K, make_T(R, [0.0, 0.1, 1.0]), W, H),
            CameraModel("navcam_right", K, make_T(R, [0.0, -0.1, 1.0]), W, H))


def draw_tube(camera: CameraModel, centre: np.ndarray, axis: np.ndarray,
              rng: np.random.Generator, length_m: float = 0.15,
              diameter_m: float = 0.016) -> np.ndarray:
    """A noisy regolith frame with the tube's silhouette: a white band along the projected
    axis, as wide as the tube at that depth (a cylinder's outline to first order)."""
    img = np.clip(rng.normal(0, 6, (camera.height, camera.width, 3)) + REGOLITH_RGB, 0, 255)
    img = img.astype(np.uint8)
    ts = np.linspace(-length_m / 2, length_m / 2, 60)
    uv, z = camera.project(centre + ts[:, None] * axis)
    for (u, v), depth in zip(uv, z, strict=True):
        r = diameter_m / 2 * camera.K[0, 0] / depth
        cv2.circle(img, (int(round(u * 16)), int(round(v * 16))), int(round(r * 16)),
                   COATING_RGB, -1, lineType=cv2.LINE_AA, shift=4)
    return img


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b))))))


@pytest.mark.parametrize("yaw_deg", [10.0, 60.0, 120.0])
def test_stereo_recovers_a_synthetic_tube(yaw_deg):
    cam_l, cam_r = navcam_pair()
    rng = np.random.default_rng(0)
    centre = np.array([1.2, -0.05, 0.008])
    yaw = np.radians(yaw_deg)
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.03])
    axis /= np.linalg.norm(axis)
    obs = Observation({c.name: Frame(c, draw_tube(c, centre, axis, rng))
                       for c in (cam_l, cam_r)})
    ests = make_estimator().estimate(obs)
    assert len(ests) == 1
    e = ests[0]
    assert e.source == "classical_stereo"
    assert np.linalg.norm(e.centre_world - centre) < 0.004
    assert angle_deg(e.axis_world, axis) < 2.0
    assert 0.0 < e.confidence <= 1.0
    # Covariances: the centre's is positive definite, the axis's lies across the axis.
    assert np.linalg.eigvalsh(e.cov_centre).min() > 0
    assert abs(float(e.axis_world @ e.cov_axis @ e.axis_world)) < 1e-9
    assert 0.0 < e.sigma_axis_deg < 10.0


def test_frames_without_a_tube_give_nothing():
    cam_l, cam_r = navcam_pair()
    rng = np.random.default_rng(1)
    blank = {c.name: Frame(c, np.clip(rng.normal(0, 6, (H, W, 3)) + REGOLITH_RGB, 0, 255)
                           .astype(np.uint8)) for c in (cam_l, cam_r)}
    est = make_estimator()
    assert est.estimate(Observation(blank)) == []
    # One camera alone has no depth: no estimate either.
    centre, axis = np.array([1.2, 0.0, 0.008]), np.array([0.0, 1.0, 0.0])
    left = Frame(cam_l, draw_tube(cam_l, centre, axis, rng))
    assert est.estimate(Observation({"navcam_left": left})) == []


def test_fundamental_matrix_holds_for_projected_points():
    cam_l, cam_r = navcam_pair()
    p = np.random.default_rng(2).uniform([0.8, -0.5, -0.1], [2.0, 0.5, 0.2], (20, 3))
    uv_l, uv_r = cam_l.project(p)[0], cam_r.project(p)[0]
    F = fundamental_matrix(cam_l, cam_r)
    res = [np.array([*b, 1.0]) @ F @ np.array([*a, 1.0]) for a, b in zip(uv_l, uv_r,
                                                                         strict=True)]
    assert np.abs(res).max() < 1e-9


def test_wrist_back_projects_onto_the_prior_plane():
    centre = np.array([1.1, 0.05, 0.009])
    axis = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    cam = CameraModel("wrist", np.array([[433.0, 0, 319.5], [0, 433.0, 239.5], [0, 0, 1.0]]),
                      make_T(R_WORLD_CAM_DOWN, centre + [0.01, -0.02, 0.30]), 640, 480)
    frame = Frame(cam, draw_tube(cam, centre, axis, np.random.default_rng(3)))
    prior = TubeEstimate(centre + [0.02, 0.01, 0.0], [1.0, 0.0, 0.0], 0.9, "test",
                         cov_centre=0.005**2 * np.eye(3))
    est = make_estimator()
    ests = est.estimate_near(Observation({"wrist": frame}), prior)
    assert len(ests) == 1
    e = ests[0]
    assert e.source == "classical_wrist"
    assert np.linalg.norm(e.centre_world - centre) < 0.002
    assert angle_deg(e.axis_world, axis) < 1.0
    # The height is the prior's, so its uncertainty is (about) the prior's.
    assert 0.004 < np.sqrt(e.cov_centre[2, 2]) < 0.02
    assert est.estimate_near(Observation({}), prior) == []


def test_estimator_declares_its_interface():
    est = make_estimator()
    assert est.name == "classical"
    assert type(est).wrist_looks == 2


def test_a_rendered_dev_scene(renderer, world_factory):
    """Development seed 100000 of ``nominal``: the NavCam pair finds its one tube."""
    world = world_factory("nominal", 100000)
    renderer.bind(world)
    obs = Observation({c: renderer.frame(c) for c in ("navcam_left", "navcam_right")})
    ests = make_estimator().estimate(obs)
    T = world.tubes[0].T_world_tube_rest
    best = min(ests, key=lambda e: np.linalg.norm(e.centre_world - T[:3, 3]))
    assert np.linalg.norm(best.centre_world - T[:3, 3]) < 0.012
    assert angle_deg(best.axis_world, T[:3, 2]) < 3.0
