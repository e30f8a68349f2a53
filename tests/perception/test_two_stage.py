"""The two-stage estimator: stereo matching logic, and the shipped weights end to end."""

from __future__ import annotations

import numpy as np
import pytest

from perception.detector import Detection
from perception.estimate import Observation
from perception.two_stage import TwoStageConfig, TwoStageEstimator, ViewResult
from sim.transforms import axis_angle_deg


def _view(camera: str, box) -> ViewResult:
    return ViewResult(camera, Detection(np.array(box, float), 0.9), np.zeros((5, 2)),
                      np.ones(5), None, 0.0)


def test_stereo_matching_pairs_boxes_on_the_same_rows():
    left = [_view("navcam_left", (600, 400, 680, 440)), _view("navcam_left", (300, 700, 360, 730))]
    right = [_view("navcam_right", (250, 701, 310, 731)),  # second tube, disparity 50
             _view("navcam_right", (560, 402, 640, 442)),  # first tube, disparity 40
             _view("navcam_right", (700, 400, 780, 440))]  # negative disparity: not a match
    assert sorted(TwoStageEstimator.match_stereo(left, right)) == [(0, 1), (1, 0)]
    # Rows too far apart, or sizes too different: no match.
    assert TwoStageEstimator.match_stereo([left[0]], [_view("navcam_right",
                                                            (560, 440, 640, 480))]) == []
    assert TwoStageEstimator.match_stereo([left[0]], [_view("navcam_right",
                                                            (560, 380, 640, 500))]) == []
    assert TwoStageEstimator.match_stereo([], right) == []


def test_config_is_checked():
    with pytest.raises(ValueError, match="detector_threshold"):
        TwoStageConfig(detector_threshold=1.5)


@pytest.fixture(scope="module")
def nominal_scene(renderer):
    from fetch_tasks.views import wrist_look_qs
    from tests.conftest import cached_world

    world = cached_world("nominal", 990011)
    world.reset("stow")
    renderer.bind(world)
    nav = Observation({c: renderer.frame(c) for c in ("navcam_left", "navcam_right")})
    q = wrist_look_qs(world, np.random.default_rng(0), 1)[0]
    world.set_arm_q(q)
    wrist = Observation({"wrist": renderer.frame("wrist")})
    T = world.tube_pose(0)
    world.reset("stow")
    return nav, wrist, T


def test_shipped_two_stage_estimator_finds_the_tube(nominal_scene):
    nav, wrist, T = nominal_scene
    est = TwoStageEstimator.from_config()
    navs = est.estimate(nav)
    assert navs, "no tube found by the NavCams"
    best = navs[0]
    assert best.source == "navcam_stereo"
    assert np.linalg.norm(best.centre_world - T[:3, 3]) < 0.03
    assert len(best.extras["views"]) == 2
    w = est.estimate(wrist)
    assert w and w[0].source == "wrist"
    assert np.linalg.norm(w[0].centre_world - T[:3, 3]) < 0.02
    assert min(axis_angle_deg(w[0].axis_world, T[:3, 2]),
               axis_angle_deg(-w[0].axis_world, T[:3, 2])) < 15


def test_mask_estimate_back_projects_a_lying_tube():
    from perception.two_stage import mask_estimate
    from sim.camera import intrinsics_from_fovy, project_cam
    from sim.transforms import invert_T, make_T

    K = intrinsics_from_fovy(58, 640, 480)
    # Camera 0.35 m above (1.3, 0.1, 0.02), looking straight down (OpenCV z = world -z).
    R = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])
    T_world_cam = make_T(R, np.array([1.3, 0.1, 0.37]))
    centre = np.array([1.32, 0.09, 0.02])
    axis = np.array([np.cos(0.6), np.sin(0.6), 0.0])
    # The mask: points along the tube's top line and a little across it.
    s = np.linspace(-0.07, 0.07, 60)[:, None]
    pts = [centre + s * axis + o * np.array([-axis[1], axis[0], 0]) for o in (-0.005, 0, 0.005)]
    p_cam = (invert_T(T_world_cam) @ np.c_[np.vstack(pts), np.ones(180)].T).T[:, :3]
    uv = project_cam(K, p_cam)
    c, a = mask_estimate(uv, K, T_world_cam, plane_z=0.02)
    assert np.linalg.norm(c - centre) < 1e-3
    assert min(axis_angle_deg(a, axis), axis_angle_deg(-a, axis)) < 0.5
    # A round blob has no axis to read.
    blob = np.random.default_rng(0).normal(size=(200, 2)) * 5 + 320
    assert mask_estimate(blob, K, T_world_cam, 0.02) is None
