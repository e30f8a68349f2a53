"""The two-stage estimator: stereo matching logic, and the shipped weights end to end."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from perception.detector.boxes import Detection
from perception.estimate import Observation, TubeEstimate
from perception.ground import rectify_moved_pair
from perception.two_stage import (
    TwoStageConfig,
    TwoStageEstimator,
    ViewResult,
    ends_apart_stereo,
    ends_ordered,
    hidden_side,
    line_estimate,
    lying_stereo,
    mask_along,
    mask_estimate,
    one_end_stereo,
    pair_ground,
)
from perception.uncertainty import Calibration, axis_covariance
from sim.camera import CameraModel, intrinsics_from_fovy, project_cam
from sim.render import Frame
from sim.transforms import axis_angle_deg, invert_T, make_T
from sim.tube import TubeGeometry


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

    world = cached_world("nominal", 290011)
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
    assert len(best.extras.views) == 2
    w = est.estimate(wrist)
    assert w and w[0].source == "wrist"
    assert np.linalg.norm(w[0].centre_world - T[:3, 3]) < 0.02
    assert min(axis_angle_deg(w[0].axis_world, T[:3, 2]),
               axis_angle_deg(-w[0].axis_world, T[:3, 2])) < 15


def test_mask_estimate_back_projects_a_lying_tube():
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


def _strip_mask(centre, angle, length_px, width_px, step=0.5):
    """Dense (M, 2) points of a straight strip (a tube's mask) in pixels."""
    d = np.array([np.cos(angle), np.sin(angle)])
    n = np.array([-d[1], d[0]])
    s, t = np.meshgrid(np.arange(-length_px / 2, length_px / 2, step),
                       np.arange(-width_px / 2, width_px / 2 + 1e-9, step))
    return np.asarray(centre, float) + s.reshape(-1, 1) * d + t.reshape(-1, 1) * n


def test_match_along_rows_finds_the_disparity_of_a_masked_patch():
    from perception.two_stage import match_along_rows

    rng = np.random.default_rng(1)
    left = rng.integers(0, 256, (240, 400, 3), dtype=np.uint8)
    right = rng.integers(0, 256, (240, 400, 3), dtype=np.uint8)
    # An object on other backgrounds: at u in the left image, u - 37 in the right one.
    obj = rng.integers(0, 256, (20, 50, 3), dtype=np.uint8)
    left[100:120, 250:300] = obj
    right[100:120, 213:263] = obj
    mask = _strip_mask((274.5, 109.5), 0.0, 46, 16)
    box = (250, 100, 299, 119)
    d, ncc = match_along_rows(left, right, box, mask, +1, (5.0, 120.0))
    assert abs(d - 37) < 0.5 and ncc > 0.9
    # From the right image into the left one.
    d, ncc = match_along_rows(right, left, (213, 100, 262, 119), mask - [37, 0], -1, (5.0, 120.0))
    assert abs(d - 37) < 0.5 and ncc > 0.9
    # The range excludes it: whatever is found is a poor match.
    found = match_along_rows(left, right, box, mask, +1, (60.0, 120.0))
    assert found is None or found[1] < 0.5
    # An empty mask has nothing to search for.
    assert match_along_rows(left, right, box, np.zeros((0, 2)), +1, (5.0, 120.0)) is None


def test_size_depth_reads_the_tube_width():
    from perception.two_stage import size_depth

    fx, D = 1000.0, 0.016
    for angle in (0.0, 0.7, 1.9):
        mask = _strip_mask((300, 200), angle, 80, 10)  # 10 px wide: 1.6 m
        assert abs(size_depth(mask, fx, D) - 1.6) < 0.08
    blob = np.random.default_rng(0).normal(size=(300, 2)) * 6 + 200
    assert size_depth(blob, fx, D) is None


def test_ray_point():
    from perception.two_stage import ray_point
    from sim.camera import CameraModel, intrinsics_from_fovy
    from sim.transforms import make_T

    K = intrinsics_from_fovy(45, 640, 480)
    cam = CameraModel("c", K, make_T(np.eye(3), np.array([1.0, 2.0, 3.0])), 640, 480)
    p = ray_point(cam, K[:2, 2], 2.0, push_m=0.01)
    assert np.allclose(p, [1.0, 2.0, 5.01])
    uv, depth = cam.project(ray_point(cam, np.array([100.0, 50.0]), 1.5)[None])
    assert np.allclose(uv, [[100.0, 50.0]]) and np.isclose(depth[0], 1.5)


def test_estimates_far_from_their_anchor_are_moved_onto_it():
    from perception.estimate import TubeEstimate
    from perception.two_stage import Anchor, _anchor_estimate, _recentred, source_rank
    from sim.camera import CameraModel, intrinsics_from_fovy

    anchor = Anchor(np.array([1.3, 0.1, 0.01]), 1.7, "disparity", 0.8, np.array([0, 1.0, 0]))
    near = TubeEstimate(np.array([1.33, 0.1, 0.01]), np.array([1.0, 0, 0]), 0.6, "navcam_stereo")
    assert _recentred(near, anchor) is near
    assert _recentred(near, None) is near
    far = TubeEstimate(np.array([2.2, 0.2, -0.6]), np.array([1.0, 0, 0]), 0.6, "navcam_left")
    moved = _recentred(far, anchor)
    assert np.allclose(moved.centre_world, anchor.centre_world)
    assert np.allclose(moved.axis_world, [0, 1, 0])
    assert moved.source == "navcam_left" and moved.confidence == 0.6
    assert np.allclose(moved.extras.centre_before_anchor, [2.2, 0.2, -0.6])
    assert moved.extras.anchor is anchor
    # A detection with no pose: an estimate at its anchor, ranked with the single NavCams.
    cam = CameraModel("navcam_left", intrinsics_from_fovy(45, 640, 480), np.eye(4), 640, 480)
    est = _anchor_estimate(anchor, "navcam_left", cam, _view("navcam_left", (0, 0, 9, 9)))
    assert est.source == "navcam_left_anchor" and est.confidence == pytest.approx(0.045)
    assert source_rank(est.source) == source_rank("navcam_left") > source_rank("navcam_stereo")


def test_a_wrist_pnp_far_above_or_below_the_prior_gives_way_to_the_mask():
    # Development seed dusty 100053: the wrist PnP put the tube 29 cm under the ground
    # (its keypoints' scale wrong), and the mask line took that height, so the estimate
    # fell outside the look's reach. Such a PnP is refused; the mask alone, at the prior's
    # height, remains.

    K = intrinsics_from_fovy(58, 640, 480)
    R = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])  # straight down
    T_world_cam = make_T(R, np.array([1.3, 0.1, 0.37]))
    cam = CameraModel("wrist", K, T_world_cam, 640, 480)
    centre, axis = np.array([1.32, 0.09, 0.02]), np.array([1.0, 0.0, 0.0])
    s = np.linspace(-0.07, 0.07, 60)[:, None]
    pts = [centre + s * axis + o * np.array([0, 1.0, 0]) for o in (-0.005, 0, 0.005)]
    uv = project_cam(K, (invert_T(T_world_cam) @ np.c_[np.vstack(pts), np.ones(180)].T).T[:, :3])
    view = ViewResult("wrist", Detection(np.r_[uv.min(0), uv.max(0)], 0.9), np.zeros((7, 2)),
                      np.ones(7), None, 0.5, mask_uv=uv)
    prior = TubeEstimate(np.array([1.33, 0.10, 0.025]), axis, 0.5, "navcam_stereo", {},
                         np.eye(3) * 1e-4, np.eye(3) * 1e-3)

    def estimator_with_pnp_at(z):
        est = object.__new__(TwoStageEstimator)
        pnp = TubeEstimate(np.array([1.32, 0.09, z]), axis, 0.5, "wrist", {"views": [view]},
                           np.eye(3) * 1e-6, np.eye(3) * 1e-4)
        est.estimate = lambda observation: [pnp]
        est.last_views = {"wrist": [view]}
        est.calibration = Calibration()
        est.keypoints = SimpleNamespace(geometry=TubeGeometry())
        return est

    obs = Observation({"wrist": Frame(cam, np.zeros((480, 640, 3), np.uint8))})
    (kept,) = estimator_with_pnp_at(0.03).estimate_near(obs, prior)
    assert kept.source == "wrist" and kept.centre_world[2] == pytest.approx(0.03)
    (refused,) = estimator_with_pnp_at(-0.26).estimate_near(obs, prior)
    assert refused.source == "wrist_mask"
    assert refused.centre_world[2] == pytest.approx(0.025)
    assert np.linalg.norm(refused.centre_world[:2] - centre[:2]) < 0.005


def test_a_masks_ends_place_the_tube_along_its_axis():
    # A tube seen from above: with both ends in its mask the centre is the mask's
    # midpoint; with one end hidden and nothing to tell which, the midpoint with the
    # spread of the two choices (half the missing length), not a false certainty; a mask
    # longer than a tube holds something else and says nothing along the axis.
    K = intrinsics_from_fovy(58, 640, 480)
    R = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])  # straight down
    cam = CameraModel("wrist", K, make_T(R, np.array([1.3, 0.1, 0.37])), 640, 480)
    centre, axis, tube = np.array([1.31, 0.09, 0.02]), np.array([1.0, 0.0, 0.0]), TubeGeometry()
    L = tube.length_m

    def along(lo, hi):
        s = np.linspace(lo, hi, 150)[:, None]
        pts = np.vstack([centre + s * axis + o * np.array([0, 1.0, 0])
                         for o in (-0.006, 0, 0.006)])
        uv = project_cam(K, (invert_T(cam.T_world_cam) @ np.c_[pts, np.ones(len(pts))].T)
                         .T[:, :3])
        c, a = mask_estimate(uv, K, cam.T_world_cam, centre[2])
        a = a if a @ axis > 0 else -a
        found = mask_along(uv, cam, centre[2], c, a, tube, 0.0)
        return None if found is None else (float((c + found[0] * a - centre) @ axis),
                                           found[1], found[2])

    err, sigma, rec = along(-L / 2, L / 2)
    assert rec.ends == 2 and abs(err) < 0.0015 and sigma <= 0.003
    err, sigma, rec = along(-L / 2 + 0.06, L / 2)  # the closed end's 60 mm hidden
    assert (rec.extent_mm, rec.ends, rec.hidden) == (pytest.approx(90, abs=2), 1, 0)
    assert err == pytest.approx(0.03, abs=0.002) and sigma == pytest.approx(0.03, abs=0.002)
    assert along(-L / 2 - 0.03, L / 2) is None


@pytest.fixture(scope="module")
def wrist_pair(renderer):
    """A wrist frame 0.40 m over a tube and the frame 5 cm to its right (the ground look's
    pair), and the tube's true pose."""
    from fetch_tasks.arm import Arm
    from fetch_tasks.ground import ExactGround
    from tests.conftest import cached_world, wrist_pair_over_tube

    def wrist(w):
        renderer.bind(w)
        return renderer.frame("wrist")

    world = cached_world("nominal", 290011)
    world.reset("stow")
    first, second = wrist_pair_over_tube(world, Arm(world, ExactGround(world)), wrist)
    tube = world.tube_pose(0)
    world.reset("stow")
    return first, second, tube


def test_the_wrist_pair_gives_the_tube_height_without_the_keypoints_scale(wrist_pair):
    first, second, T = wrist_pair
    est = TwoStageEstimator.from_config()
    # A NavCam estimate 2 cm too high: the pair's height does not lean on it.
    prior = TubeEstimate(T[:3, 3] + np.array([0.01, -0.01, 0.02]), T[:3, 2], 0.5,
                         "navcam_stereo", {}, np.eye(3) * 1e-4, np.eye(3) * 1e-3)

    def nearest(observation):
        found = est.estimate_near(observation, prior)
        return min(found, key=lambda e: np.linalg.norm(e.centre_world - T[:3, 3]))

    alone = nearest(Observation({"wrist": first}))
    paired = nearest(Observation({"wrist": first, "wrist_side": second}))
    assert alone.extras.pair_depth is None
    depth = paired.extras.pair_depth
    assert depth.pieces >= 2 and depth.ncc >= 0.95
    assert abs(paired.centre_world[2] - T[2, 3]) < 0.003
    assert np.linalg.norm(paired.centre_world[:2] - T[:2, 3]) < 0.01
    assert paired.sigma_centre_m[2] < 0.003
    # The tilt is the pieces' slope (the keypoints' PnP tilt was 10 deg off here).
    assert depth.sigma_tilt_deg < 3.0
    assert np.degrees(np.arccos(min(abs(float(paired.axis_world @ T[:3, 2])), 1.0))) < 3.0
    # The side frame is not a view of its own.
    assert set(est.last_views) == {"wrist"}
    # The two frames in the wrong order are no pair: the estimate stands without one.
    swapped = nearest(Observation({"wrist": second, "wrist_side": first}))
    assert swapped.extras.pair_depth is None


def test_at_depth_moves_a_monocular_estimate_along_its_ray():
    from perception.two_stage import PairDepth, at_depth

    K = intrinsics_from_fovy(58, 640, 480)
    R = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])  # straight down
    cam = CameraModel("wrist", K, make_T(R, np.array([1.3, 0.1, 0.37])), 640, 480)
    true = np.array([1.34, 0.07, 0.02])
    ray = (true - cam.centre_world) / np.linalg.norm(true - cam.centre_world)
    deep = TubeEstimate(true + 0.06 * ray, np.array([1.0, 0, 0]), 0.5, "wrist", {},
                        np.eye(3) * 1e-6, np.eye(3) * 1e-4)
    # The pair's point need not lie on the estimate's ray: only its depth is taken.
    depth = PairDepth(true + np.array([0.01, 0.0, 0.0]), 0.35, 0.001, 62.0, 0.99, 3,
                      np.array([1.0, 0, 0]), 1.0)
    moved = at_depth(deep, cam, depth)
    assert np.linalg.norm(moved.centre_world - true) < 1e-9
    assert moved.extras.unscaled_centre_world == pytest.approx(deep.centre_world, abs=1e-5)


def test_the_wrist_pair_tells_the_ground_and_which_end_of_a_short_mask_is_hidden(wrist_pair):
    # The tube's true outline as its mask, 60 mm of its closed end cut off (as dust on it
    # would leave the mask): the pair finds the ground around it a radius under the axis,
    # and sees the tube's shape go on past the cut end, not past the seal end.
    first, second, T = wrist_pair
    cam, tube = first.camera, TubeGeometry()
    r, L = tube.outer_diameter_m / 2, tube.length_m
    a = np.linspace(-L / 2, L / 2, 600)
    b = np.linspace(-r, r, 24)
    A, B = (g.ravel() for g in np.meshgrid(a, b))
    across = np.cross(T[:3, 2], [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    pts = T[:3, 3] + np.outer(A, T[:3, 2]) + np.outer(B, across)
    uv, _ = cam.project(pts)
    pair = rectify_moved_pair(first, second)

    def view(keep):
        return ViewResult("wrist", Detection(np.r_[uv.min(0), uv.max(0)], 0.9), np.zeros((7, 2)),
                          np.ones(7), None, 0.5, mask_uv=uv[keep])

    ground = pair_ground(pair, cam, view(np.ones(len(A), bool)))
    assert ground is not None and abs(ground + r - T[2, 3]) < 0.004
    cut = A > -L / 2 + 0.06
    axis_h = T[:3, 2] * np.array([1.0, 1.0, 0.0])
    axis_h /= np.linalg.norm(axis_h)
    ends = (T[:3, 3] + (-L / 2 + 0.06) * axis_h, T[:3, 3] + L / 2 * axis_h)
    assert hidden_side(pair, cam, ends, axis_h, 0.06, ground, r) == -1
    assert hidden_side(pair, cam, ends[::-1], -axis_h, 0.06, ground, r) == 1
    est = line_estimate(view(cut), cam, TubeEstimate(T[:3, 3] + 0.03 * T[:3, 2], T[:3, 2]),
                        None, None, tube, pair)
    assert est.extras.mask_ends.hidden != 0
    assert np.linalg.norm(est.centre_world - T[:3, 3]) < 0.006


def test_the_ground_ring_refuses_quarters_that_disagree(wrist_pair, monkeypatch):
    # One side of the ring matched 20 cm deeper than the other (a shadow that moved with
    # the camera between the two frames): no ground, rather than the median of a split.
    import perception.two_stage as ts

    first, second, T = wrist_pair
    pair = rectify_moved_pair(first, second)
    uv, _ = first.camera.project(T[:3, 3][None] + np.linspace(-0.07, 0.07, 50)[:, None]
                                 * T[:3, 2][None])
    view = ViewResult("wrist", Detection(np.r_[uv.min(0) - 5, uv.max(0) + 5], 0.9),
                      np.zeros((7, 2)), np.ones(7), None, 0.5, mask_uv=uv)
    for heights, expected in (([0.0, 0.004, None, 0.002], 0.002), ([0.0, 0.0, -0.2, None], None),
                              ([0.01, None, None, None], None)):
        it = iter(heights)
        monkeypatch.setattr(ts, "_pair_height", lambda *a, _it=it: next(_it))
        assert pair_ground(pair, first.camera, view) == (
            None if expected is None else pytest.approx(expected))


def _navcam(name: str, y: float) -> CameraModel:
    """A NavCam 1 m up at ``y``, looking along +x and 30 deg down."""
    K = intrinsics_from_fovy(45, 1280, 960)
    z = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return CameraModel(name, K, make_T(np.c_[x, np.cross(z, x), z], np.array([0.0, y, 1.0])),
                       1280, 960)


def _lying_tube(mask_from_m: float, mask_to_m: float, yaw: float = 0.5):
    """A tube lying on the ground before two NavCams, 0.2 m apart along y, at ``yaw``
    (rad, from x): its keypoints' model points, its true centre, axis (closed -> seal)
    and rotation, the cameras, and per camera its exact keypoints and the mask of its
    silhouette from ``mask_from_m`` to ``mask_to_m`` along the axis."""
    p_tube = TubeGeometry().keypoints("axis").p_tube
    centre = np.array([1.45, 0.05, 0.0135])
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    across = np.array([-axis[1], axis[0], 0.0])
    R = np.c_[across, np.cross(axis, across), axis]
    T_true = make_T(R, centre)
    s_ = np.linspace(mask_from_m, mask_to_m, 150)[:, None]
    up = np.array([0.0, 0.0, 1.0])  # the silhouette, symmetric about the axis
    surface = np.vstack([centre + s_ * axis + o for o in (
        0 * up, 0.012 * across, -0.012 * across, 0.012 * up, -0.012 * up)])
    cams = (_navcam("navcam_left", 0.1), _navcam("navcam_right", -0.1))
    projected = []
    for cam in cams:
        def uv(pts, cam=cam):
            return project_cam(cam.K, (cam.T_cam_world @ np.c_[pts, np.ones(len(pts))].T)
                               .T[:, :3])
        projected.append((uv((T_true @ np.c_[p_tube, np.ones(len(p_tube))].T).T[:, :3]),
                          uv(surface)))
    return p_tube, centre, axis, R, cams, projected


@pytest.mark.parametrize("seen", ["seal", "closed"])
def test_one_end_stereo_places_a_tube_from_its_seen_end_and_the_masks(seen):
    # A tube with 60 mm of one end under a rock: that end's keypoints are off and not
    # confident, the seen end's exact; the keypoint estimate it starts from is 40 mm and
    # 30 deg off, with its axis the wrong way round. The masks' line and the seen end's
    # keypoints put it back, the right way round.
    L = TubeGeometry().length_m
    sign = 1.0 if seen == "seal" else -1.0
    lo, hi = (-L / 2 + 0.06, L / 2) if seen == "seal" else (-L / 2, L / 2 - 0.06)
    p_tube, centre, axis, R, cams, projected = _lying_tube(lo, hi)
    views = []
    for cam, (kp, mask) in zip(cams, projected, strict=True):
        hidden = p_tube[:, 2] * sign <= 0
        kp[hidden] += 40.0
        conf = np.where(hidden, 0.02, 0.5)
        views.append(ViewResult(cam.name, Detection(np.array([0, 0, 10, 10.0]), 0.9), kp,
                                conf, None, 0.0, mask_uv=mask))
    wrong = make_T(R @ np.array([[np.cos(0.5), -np.sin(0.5), 0], [np.sin(0.5), np.cos(0.5), 0],
                                 [0, 0, 1.0]]) @ np.diag([1.0, -1.0, -1.0]), centre)
    start = TubeEstimate(centre + 0.04 * axis, wrong[:3, 2], 0.8, "navcam_stereo",
                         cov_centre=np.eye(3) * 1e-4,
                         cov_axis=axis_covariance(wrong[:3, 2], np.radians(10)))
    est = one_end_stereo(start, *views, *cams, p_tube)
    assert est is not None and est.extras.refined == "one_end_stereo"
    assert np.linalg.norm(est.centre_world - centre) < 0.003
    assert float(est.axis_world @ axis) > np.cos(np.radians(1.0))  # not flipped
    assert np.allclose(est.cov_centre, start.cov_centre)
    # Both ends alike (both seen): the keypoint estimate stands.
    alike = [ViewResult(v.camera, v.detection, v.keypoints_uv, np.full(len(p_tube), 0.5),
                        None, 0.0, mask_uv=v.mask_uv) for v in views]
    assert one_end_stereo(start, *alike, *cams, p_tube) is None
    # A mask that is not the tube's (its line misses the seen end): it stands too.
    off = [ViewResult(v.camera, v.detection, v.keypoints_uv, v.keypoint_confidence, None,
                      0.0, mask_uv=v.mask_uv + np.array([0.0, 60.0])) for v in views]
    assert one_end_stereo(start, *off, *cams, p_tube) is None


def _lying_tube_views(collapsed: bool, extra_m: float = 0.0):
    """A whole tube lying on the ground seen by two NavCams: exact keypoints, and masks
    of its silhouette (``extra_m`` longer at the seal end); with ``collapsed``, the right
    view's closed-end keypoints sit on the seal end (as low sun left them)."""
    L = TubeGeometry().length_m
    p_tube, centre, axis, _, cams, projected = _lying_tube(-L / 2, L / 2 + extra_m)
    views = []
    for k, (cam, (kp, mask)) in enumerate(zip(cams, projected, strict=True)):
        if collapsed and k == 1:
            seal = p_tube[:, 2] > 0
            kp[~seal] = np.resize(kp[seal], ((~seal).sum(), 2))
        views.append(ViewResult(cam.name, Detection(np.array([0, 0, 10, 10.0]), 0.9), kp,
                                np.full(len(p_tube), 0.5), None, 0.0, mask_uv=mask))
    return views, cams, p_tube, L, centre, axis


def test_a_view_with_both_ends_keypoints_together_gives_way_to_the_masks():
    # The right view put its closed end's keypoints on the seal end: the keypoint stereo
    # pose (here 90 mm off, turned 100 deg) has no axis. The masks' line, pointed the way
    # the left view orders the ends, and the masks' midpoint put the tube back.
    views, cams, p_tube, L, centre, axis = _lying_tube_views(collapsed=True)
    wrong = np.array([0.0, np.sin(np.radians(100)), np.cos(np.radians(100))])
    start = TubeEstimate(centre + np.array([0.09, 0, 0]), wrong, 0.8, "navcam_stereo",
                         cov_centre=np.eye(3) * 1e-4, cov_axis=axis_covariance(wrong, 0.1))
    est = ends_apart_stereo(start, *views, *cams, p_tube, L)
    assert est is not None and est.extras.refined == "ends_apart_stereo"
    assert np.linalg.norm(est.centre_world - centre) < 0.003
    assert float(est.axis_world @ axis) > np.cos(np.radians(1.0))  # the left view's order
    # An estimate pointing the wrong way is turned by the views' order alone.
    turned = ends_ordered(TubeEstimate(centre, -axis, 0.8, "navcam_stereo"), *views, *cams,
                          p_tube)
    assert turned is not None and turned.extras.ends_turned
    assert float(turned.axis_world @ axis) > 0.999
    assert ends_ordered(TubeEstimate(centre, axis, 0.8, "navcam_stereo"), *views, *cams,
                        p_tube) is None
    # Both views with their ends apart: the keypoints stand.
    apart, *_ = _lying_tube_views(collapsed=False)
    assert ends_apart_stereo(start, *apart, *cams, p_tube, L) is None
    # Masks longer than the tube (a neighbour, a shadow): they are not taken.
    long, *_ = _lying_tube_views(collapsed=True, extra_m=0.06)
    assert ends_apart_stereo(start, *long, *cams, p_tube, L) is None


@pytest.mark.parametrize("yaw_deg", [29, 88], ids=["across", "along_the_baseline"])
def test_a_steep_navcam_estimate_is_laid_on_the_masks_line_of_a_lying_tube(yaw_deg):
    # The closed end behind a rock: its keypoints are off and not confident. The keypoint
    # estimate stands 40 deg steep and 60 mm off. The masks' line (across the baseline)
    # or each mask's line on the plane at the seen keypoints' height (along it, where the
    # two masks' planes are near parallel) and the seen end's keypoints lay it back.
    L = TubeGeometry().length_m
    p_tube, centre, axis, _, cams, projected = _lying_tube(-L / 2 + 0.05, L / 2,
                                                           np.radians(yaw_deg))
    views = []
    for cam, (kp, mask) in zip(cams, projected, strict=True):
        hidden = p_tube[:, 2] <= 0
        kp[hidden] += 30.0
        views.append(ViewResult(cam.name, Detection(np.array([0, 0, 10, 10.0]), 0.9), kp,
                                np.where(hidden, 0.05, 0.5), None, 0.0, mask_uv=mask))
    steep = np.cos(np.radians(40)) * axis + np.array([0, 0, np.sin(np.radians(40))])
    start = TubeEstimate(centre + np.array([0.0, 0.06, 0.0]), steep, 0.8, "navcam_stereo",
                         cov_centre=np.eye(3) * 1e-4, cov_axis=axis_covariance(steep, 0.1))
    est = lying_stereo(start, *views, *cams, p_tube)
    assert est is not None and est.extras.refined == "lying_stereo"
    assert np.linalg.norm(est.centre_world - centre) < 0.003
    assert float(est.axis_world @ axis) > np.cos(np.radians(1.0))
    assert np.allclose(est.cov_centre, start.cov_centre)
    # An estimate that lies (14 deg, under the limit) stands.
    lying = np.cos(np.radians(14)) * axis + np.array([0, 0, np.sin(np.radians(14))])
    assert lying_stereo(TubeEstimate(start.centre_world, lying, 0.8, "navcam_stereo"),
                        *views, *cams, p_tube) is None
    # No keypoint confident in both views: nothing places it along the line.
    unsure = [ViewResult(v.camera, v.detection, v.keypoints_uv, np.full(len(p_tube), 0.1),
                         None, 0.0, mask_uv=v.mask_uv) for v in views]
    assert lying_stereo(start, *unsure, *cams, p_tube) is None
