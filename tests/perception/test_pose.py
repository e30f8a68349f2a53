"""PnP, stereo and pose metrics on exactly projected tube keypoints."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception.crops import crop_affine, make_crop
from perception.pose import (
    PNP_SOLVERS,
    bop_recalls,
    canonical_T_cam_tube,
    model_diameter_m,
    model_points,
    mssd_m,
    pose_errors,
    solve_pnp,
    solve_stereo,
    triangulate,
)
from sim.camera import CameraModel, intrinsics_from_fovy, project_cam
from sim.transforms import axis_angle_deg, invert_T, make_T
from sim.tube import SCHEMES, TubeGeometry

G = TubeGeometry()
K_WRIST = intrinsics_from_fovy(58.0, 640, 480)


def _poses(n: int, seed: int = 0):
    """Random tube poses 0.3-0.6 m in front of a camera, not end-on (canonical roll)."""
    rng = np.random.default_rng(seed)
    out = []
    i = 0
    while len(out) < n:
        R = Rotation.random(random_state=seed * 1000 + i).as_matrix()
        i += 1
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(0.3, 0.6)])
        if abs(R[:, 2] @ t) / np.linalg.norm(t) > 0.8:
            continue  # looking down the axis: no silhouette
        out.append(canonical_T_cam_tube(make_T(R, t)))
    return out


def _project(T, K, p):
    return project_cam(K, p @ T[:3, :3].T + T[:3, 3])


@pytest.mark.parametrize("scheme", SCHEMES)
def test_pnp_recovers_exact_pose(scheme):
    P = G.keypoints(scheme).p_tube
    for T in _poses(30):
        est = solve_pnp(_project(T, K_WRIST, P), K_WRIST, P)
        assert est is not None
        assert np.linalg.norm(est.centre_cam - T[:3, 3]) < 1e-4
        assert axis_angle_deg(est.axis_cam, T[:3, 2]) < 0.05
        assert est.axis_cam @ T[:3, 2] > 0  # seal end the right way
        assert est.n_inliers == len(P) and est.reprojection_px < 1e-3


def test_pnp_rejects_two_outliers_of_eight():
    P = G.keypoints("paper8").p_tube
    rng = np.random.default_rng(5)
    for T in _poses(30, seed=1):
        uv = _project(T, K_WRIST, P)
        bad = rng.choice(8, 2, replace=False)
        uv[bad] += rng.uniform(15, 40, (2, 2)) * rng.choice([-1, 1], (2, 2))
        est = solve_pnp(uv, K_WRIST, P)
        assert est is not None
        assert np.linalg.norm(est.centre_cam - T[:3, 3]) < 1e-3
        assert not est.inliers[bad].any()


def test_pnp_needs_four_points_and_names_solvers():
    P = G.keypoints("axis").p_tube
    uv = _project(_poses(1)[0], K_WRIST, P)
    uv[:4] = np.nan
    assert solve_pnp(uv, K_WRIST, P) is None
    with pytest.raises(ValueError, match="allowed: sqpnp"):
        solve_pnp(uv, K_WRIST, P, solver="dls")
    assert set(PNP_SOLVERS) >= {"sqpnp", "epnp", "iterative"}


def test_crop_intrinsics_project_like_the_affine():
    T = _poses(1, seed=3)[0]
    P = G.keypoints("axis").p_tube
    uv = _project(T, K_WRIST, P)
    img = np.zeros((480, 640, 3), np.uint8)
    crop = make_crop(img, K_WRIST, (*(uv.min(0) - 5), *(uv.max(0) + 5)))
    assert np.allclose(_project(T, crop.K, P), crop.from_frame(uv), atol=1e-9)
    assert np.allclose(crop.to_frame(crop.from_frame(uv)), uv)
    A = crop_affine((10, 20, 50, 40))
    assert A[0, 0] == pytest.approx(128 / 50)


def _stereo_rig(baseline: float = 0.2, height: float = 1.0):
    """Two rectified NavCams 1280x960 looking down 35 deg at the ground ahead."""
    K = intrinsics_from_fovy(45.0, 1280, 960)
    tilt = np.radians(35)
    # OpenCV camera: z forward (+X world tilted down), x right (-Y world), y down.
    z = np.array([np.cos(tilt), 0, -np.sin(tilt)])
    x = np.array([0.0, -1.0, 0.0])
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    left = CameraModel("navcam_left", K, make_T(R, [0, baseline / 2, height]), 1280, 960)
    right = CameraModel("navcam_right", K, make_T(R, [0, -baseline / 2, height]), 1280, 960)
    return left, right


def test_triangulation_and_stereo_pose_on_exact_projections():
    left, right = _stereo_rig()
    P = G.keypoints("axis").p_tube
    rng = np.random.default_rng(2)
    for k in range(10):
        yaw = rng.uniform(0, 2 * np.pi)
        R = Rotation.from_euler("zyx", [yaw, np.pi / 2 + rng.uniform(-0.2, 0.2), 0]).as_matrix()
        T_world = make_T(R, [rng.uniform(1.0, 1.6), rng.uniform(-0.3, 0.3), 0.01])
        uv = {}
        for cam in (left, right):
            T_cam = canonical_T_cam_tube(cam.T_cam_world @ T_world)
            uv[cam.name] = _project(T_cam, cam.K, P)
        # The axis points (tip, centre, seal top) are the same 3D points in both views.
        X = triangulate(uv["navcam_left"], uv["navcam_right"], left, right)
        for i, name in enumerate(G.keypoints("axis").names):
            if name in ("closed_tip", "centre", "seal_top"):
                p = T_world[:3, :3] @ P[i] + T_world[:3, 3]
                assert np.linalg.norm(X[i] - p) < 1e-4, (k, name)
        T_est, info = solve_stereo(uv["navcam_left"], uv["navcam_right"], left, right, P)
        assert np.linalg.norm(T_est[:3, 3] - T_world[:3, 3]) < 1e-4
        assert axis_angle_deg(T_est[:3, 2], T_world[:3, 2]) < 0.05
        assert T_est[:3, 2] @ T_world[:3, 2] > 0


def test_pose_metrics_respect_the_symmetry():
    pts = model_points(G)
    T = make_T(np.eye(3), [0.1, 0.2, 0.5])
    rolled = make_T(Rotation.from_euler("z", 73, degrees=True).as_matrix(), [0.1, 0.2, 0.5])
    e = pose_errors(rolled, T, pts)
    assert e["position_error_mm"] == pytest.approx(0) and e["axis_error_deg"] < 1e-6
    # Roll is free: only the sampling of the surface (16 steps) and of the symmetry (36) remain.
    assert e["add_s_mm"] < 1.0 and e["mssd_mm"] < 1.5
    flipped = make_T(Rotation.from_euler("x", 180, degrees=True).as_matrix(), [0.1, 0.2, 0.5])
    e = pose_errors(flipped, T, pts)
    assert e["flipped"] and e["axis_error_deg"] < 1e-6
    assert mssd_m(flipped, T, pts) * 1000 > 100  # the ends differ: a flip is a large error
    shifted = T.copy()
    shifted[0, 3] += 0.003
    assert pose_errors(shifted, T, pts)["position_error_mm"] == pytest.approx(3.0)
    assert invert_T(T) @ T == pytest.approx(np.eye(4))


def test_mspd_and_the_bop_recalls():
    pts = model_points(G)
    d = model_diameter_m(pts)
    assert G.length_m < d < np.hypot(G.length_m, G.cap_diameter_m)  # tip to cap rim
    T = make_T(Rotation.from_euler("y", 90, degrees=True).as_matrix(), [0.0, 0.0, 0.5])
    rolled = T @ make_T(Rotation.from_euler("z", 40, degrees=True).as_matrix(), np.zeros(3))
    e = pose_errors(rolled, T, pts, K=K_WRIST, image_width=640, diameter_m=d)
    assert e["mspd_px"] < 1.0  # roll about the axis is free (36 symmetry steps)
    shifted = T.copy()
    shifted[0, 3] += 0.002  # 2 mm across, at 0.5 m: fx * 0.002 / 0.5 pixels
    e = pose_errors(shifted, T, pts, K=K_WRIST, image_width=1280, diameter_m=d)
    assert e["mspd_px"] == pytest.approx(K_WRIST[0, 0] * 0.002 / 0.5, rel=0.02)
    assert e["mspd_640px"] == pytest.approx(e["mspd_px"] / 2)
    assert e["mssd_d"] == pytest.approx(0.002 / d, rel=1e-3)
    flipped = T @ make_T(Rotation.from_euler("x", 180, degrees=True).as_matrix(), np.zeros(3))
    e_flip = pose_errors(flipped, T, pts, K=K_WRIST, image_width=640, diameter_m=d)
    assert e_flip["mssd_d"] > 0.5 and e_flip["mspd_640px"] > 50  # the ends differ
    # Recall: a pose under every threshold, a flip under none of MSSD's and MSPD's, a miss
    # (None) under none. ADD-S (closest points) cannot see the flip: the ends differ by
    # millimetres only.
    r = bop_recalls([e, e_flip, None, e])
    assert r["ar_mssd"] == 0.5 and r["ar_mspd"] == 0.5 and r["add_s_recall"] == 0.75
    assert r["ar"] == 0.5
    assert bop_recalls([])["ar"] is None


def test_degenerate_keypoints_give_no_pose_instead_of_an_exception():
    P = G.keypoints("axis").p_tube
    clustered = np.tile([[320.0, 240.0]], (len(P), 1)) + np.random.default_rng(0).normal(
        0, 0.3, (len(P), 2))
    assert solve_pnp(clustered, K_WRIST, P) is None
    # Collinear points (SQPnP's variance check fails on such sets): no cv2.error escapes.
    collinear = np.stack([np.linspace(300, 340, len(P)), np.full(len(P), 240.0)], axis=1)
    est = solve_pnp(collinear, K_WRIST, P)
    assert est is None or np.isfinite(est.T_cam_tube).all()


def test_implausible_crop_poses_are_rejected():
    from perception.pose import plausible_in_crop

    P = G.keypoints("axis").p_tube
    T = _poses(1, seed=4)[0]
    uv = _project(T, K_WRIST, P)
    crop = make_crop(np.zeros((480, 640, 3), np.uint8), K_WRIST,
                     (*(uv.min(0) - 5), *(uv.max(0) + 5)))
    assert plausible_in_crop(T, crop.K, P, (128, 128))
    far = T.copy()
    far[:3, 3] *= 8  # same direction, 8x farther: a speck in the crop
    assert not plausible_in_crop(far, crop.K, P, (128, 128))
    est = solve_pnp(crop.from_frame(uv), crop.K, P, image_size=(128, 128))
    assert est is not None and np.linalg.norm(est.centre_cam - T[:3, 3]) < 1e-4


def test_the_crop_evaluation_turns_a_pose_onto_a_refined_axis_by_the_least_rotation():
    # `eval keypoints` scores the NavCam pair's refined estimate (a centre and an axis)
    # as a pose: the keypoint stereo pose turned so that its axis is the refined one.
    from perception.two_stage import turned_to

    R = Rotation.random(random_state=3).as_matrix()
    tilted = Rotation.from_rotvec(np.radians(20) * R[:, 0]).as_matrix() @ R[:, 2]
    for axis, turn_deg in ((R[:, 2], 0.0), (tilted, 20.0), (-R[:, 2], 180.0)):
        Q = turned_to(R, axis)
        assert np.allclose(Q.T @ Q, np.eye(3)) and np.linalg.det(Q) == pytest.approx(1.0)
        assert np.allclose(Q[:, 2], axis)
        # The least rotation: no turn about the axis on top of the one onto it.
        assert Rotation.from_matrix(Q @ R.T).magnitude() == pytest.approx(np.radians(turn_deg))


def test_keypoint_errors_are_also_given_over_the_visible_keypoints_alone():
    # A half-buried tube: its visible keypoints are 1-2 px off, the buried ones 60-80.
    from perception.keypoints.evaluate import _metrics

    err = np.array([1.0, 2.0, 60.0, 80.0])
    vis = np.array([True, True, False, False])
    m = _metrics([(err, err / 4, None, vis)] * 3)
    assert m["keypoint_error_px_median"] == pytest.approx(31.0)
    assert m["keypoint_error_visible_px_median"] == pytest.approx(1.5)
    assert m["keypoint_visible_share"] == pytest.approx(0.5)
    # Crops without the truth's visibility (an external set's) give the first alone.
    assert "keypoint_error_visible_px_median" not in _metrics([(err, err / 4, None, None)])
    # The buried end beyond the crop (cut around the visible box): the keypoints inside
    # it are scored on their own as well.
    inside = np.array([True, True, True, False])
    m = _metrics([(err, err / 4, None, vis, inside)] * 3)
    assert m["keypoint_in_crop_share"] == pytest.approx(0.75)
    assert m["keypoint_error_in_crop_px_median"] == pytest.approx(2.0)
    assert "keypoint_in_crop_share" not in _metrics([(err, err / 4, None, vis, None)])
