"""Estimate covariances: they predict the scatter of PnP poses, and agreement and fusion
follow from them."""

from __future__ import annotations

import numpy as np
import pytest

from perception.estimate import Method, Source, TubeEstimate, fused_source
from perception.pose import canonical_T_cam_tube, solve_pnp
from perception.uncertainty import (
    CHI2_3_MEDIAN,
    MODEL_FLOOR_M,
    agree,
    axis_covariance,
    fuse,
    mahalanobis2,
    ray_covariance,
    source_kind,
)
from sim.camera import intrinsics_from_fovy, project_cam
from sim.transforms import make_T, rot_x
from sim.tube import TubeGeometry

K = intrinsics_from_fovy(58.0, 640, 480)
P = TubeGeometry().keypoints("axis").p_tube


def test_pnp_covariance_predicts_the_scatter_of_noisy_keypoints():
    # A tube lying 0.35 m under a camera looking down (the wrist's look): 2 px of noise.
    T = canonical_T_cam_tube(make_T(rot_x(np.pi / 2) @ rot_x(0.2), np.array([0.01, 0.0, 0.35])))
    uv = project_cam(K, P @ T[:3, :3].T + T[:3, 3])
    rng = np.random.default_rng(0)
    m2, depth_sigma, lateral_sigma = [], [], []
    for _ in range(200):
        est = solve_pnp(uv + rng.normal(0, 2.0, uv.shape), K, P, keypoint_sigma_px=2.0)
        assert est is not None and est.cov_centre_cam is not None
        d = est.centre_cam - T[:3, 3]
        m2.append(d @ np.linalg.solve(est.cov_centre_cam, d))
        depth_sigma.append(np.sqrt(est.cov_centre_cam[2, 2]))
        lateral_sigma.append(np.sqrt(est.cov_centre_cam[0, 0]))
    # Calibrated to within a factor ~1.5 in variance at the median (7 points, 6 unknowns).
    assert CHI2_3_MEDIAN / 1.6 < np.median(m2) < CHI2_3_MEDIAN * 1.6
    # Depth is what one view measures worst: its predicted spread is several times the
    # lateral one.
    assert np.median(depth_sigma) > 3 * np.median(lateral_sigma)


def _est(c, cov_mm, axis=(1.0, 0.0, 0.0), axis_deg=2.0, source="x"):
    c = np.asarray(c, float)
    return TubeEstimate(c, np.asarray(axis, float), 1.0, source, {},
                        np.diag(np.asarray(cov_mm, float) ** 2) * 1e-6,
                        axis_covariance(np.asarray(axis, float), np.radians(axis_deg)))


def test_fusion_takes_each_estimate_where_it_is_precise():
    # NavCam-like: good height, poor along x; wrist-like: good x/y, poor height.
    nav = _est([1.0, 0.0, 0.02], [20.0, 3.0, 2.0])
    wrist = _est([1.010, 0.001, 0.040], [2.0, 2.0, 20.0])
    assert agree(nav, wrist)
    f = fuse([nav, wrist])
    assert abs(f.centre_world[0] - 1.010) < 0.0005  # x from the wrist
    assert abs(f.centre_world[2] - 0.020) < 0.0015  # z from the NavCam
    floored = np.hypot(np.minimum(nav.sigma_centre_m, wrist.sigma_centre_m), MODEL_FLOOR_M)
    assert np.all(f.sigma_centre_m <= floored + 1e-12)  # never less certain than the best
    assert fuse([nav]) is nav


def test_fused_axes_ignore_sign_and_weigh_by_spread():
    a = _est([1, 0, 0], [5, 5, 5], axis=(1.0, 0.0, 0.0), axis_deg=1.0)
    b = _est([1, 0, 0], [5, 5, 5], axis=(-np.cos(0.1), -np.sin(0.1), 0.0), axis_deg=10.0)
    f = fuse([a, b])
    angle = np.degrees(np.arccos(abs(f.axis_world @ np.array([1.0, 0.0, 0.0]))))
    assert angle < 0.1 * np.degrees(0.1) + 0.05  # close to the certain one


def test_estimates_that_contradict_each_other_disagree():
    nav = _est([1.0, 0.0, 0.02], [3.0, 3.0, 3.0])
    assert not agree(nav, _est([1.05, 0.0, 0.02], [3.0, 3.0, 3.0]))  # 5 cm off, 3 mm sigmas
    assert agree(nav, _est([1.05, 0.0, 0.02], [40.0, 3.0, 3.0]))  # within a loose sigma
    assert not agree(nav, _est([1.0, 0.0, 0.02], [3, 3, 3], axis=(0.0, 1.0, 0.0)))  # 90 deg
    assert mahalanobis2(nav, TubeEstimate(np.zeros(3), np.ones(3))) == float("inf")


def test_ray_covariance_is_long_along_the_ray():
    cov = ray_covariance(np.zeros(3), np.array([0.0, 0.0, 2.0]), 0.001, 0.02)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [0.001, 0.001, 0.02])


def test_a_covariance_that_is_not_one_is_refused():
    with pytest.raises(ValueError, match="not a covariance"):
        TubeEstimate(np.zeros(3), np.ones(3), cov_centre=-np.eye(3))


def test_an_estimate_logged_as_json_reads_back_with_its_covariances():
    # scripts/looks_worse.py replays the loop's decisions from a run's perception log.
    est = TubeEstimate(np.array([1.2, -0.1, 0.02]), np.array([0.6, 0.8, 0.0]), 0.4,
                       "wrist", {"views": []},
                       ray_covariance(np.zeros(3), np.array([1.2, -0.1, 0.02]), 0.002, 0.03),
                       axis_covariance(np.array([0.6, 0.8, 0.0]), 0.02))
    back = TubeEstimate.from_json(est.to_json())
    np.testing.assert_allclose(back.centre_world, est.centre_world, atol=1e-6)
    np.testing.assert_allclose(back.axis_world, est.axis_world, atol=1e-6)
    np.testing.assert_allclose(back.cov_centre, est.cov_centre, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(back.cov_axis, est.cov_axis, rtol=1e-5, atol=1e-12)
    assert (back.confidence, back.source, back.extras) == (0.4, "wrist", {})
    bare = TubeEstimate.from_json(TubeEstimate(np.zeros(3), np.array([1.0, 0, 0])).to_json())
    assert bare.cov_centre is None and bare.cov_axis is None


@pytest.mark.parametrize("source, camera, method, fused, kind", [
    ("navcam_stereo", "navcam", Method.STEREO, False, "navcam_stereo"),
    ("navcam_right", "navcam_right", Method.PNP, False, "navcam_mono"),
    ("navcam_left_anchor", "navcam_left", Method.ANCHOR, False, "navcam_anchor"),
    ("wrist", "wrist", Method.PNP, False, "wrist"),
    ("wrist_mask", "wrist", Method.MASK, False, "wrist_mask"),
    ("fused_wrist_mask", "wrist", Method.MASK, True, "fused_wrist_mask"),
    ("oracle", "oracle", Method.OTHER, False, "oracle"),
    ("my_plugin", "my_plugin", Method.OTHER, False, "my_plugin"),
])
def test_a_source_string_is_read_into_its_camera_and_method_and_back(source, camera, method,
                                                                     fused, kind):
    s = Source.parse(source)
    assert (s.camera, s.method, s.fused) == (camera, method, fused)
    assert str(s) == source  # the records keep their strings
    assert source_kind(source) == kind  # the calibration's group
    assert fused_source(source) == ("fused_" + source).replace("fused_fused_", "fused_")


def test_a_calibration_beside_the_weights_wins_and_other_weights_get_factors_of_one(tmp_path):
    import json
    import warnings

    from perception.uncertainty import Calibration, weights_sha256

    w = tmp_path / "candidate.pt"
    w.write_bytes(b"candidate weights")
    other = tmp_path / "other.pt"
    other.write_bytes(b"other weights")
    data = {"keypoint_weights_sha256": weights_sha256(w),
            "factors": {"wrist": {"centre": [0.5, 0.6, 0.7], "axis": 0.8}}}
    (tmp_path / "candidate.uncertainty.json").write_text(json.dumps(data))
    assert Calibration.for_weights(w).factor("wrist") == ((0.5, 0.6, 0.7), 0.8)
    # The same file does not describe other weights: factors of 1, with a warning naming it.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (tmp_path / "uncertainty.json").write_text(json.dumps(data))
        assert Calibration.for_weights(other).factor("wrist") == ((1.0, 1.0, 1.0), 1.0)
    assert any("uncertainty.json" in str(c.message) for c in caught)
