"""The classical tube estimator: colour segmentation, stereo line triangulation at the
NavCam and plane back-projection at the wrist. It learns nothing: every number below is
a property of the tube's published model, of the cameras, or a threshold set by hand on
development seeds (100000-100099).

The tube is treated as a symmetric white cylinder: the estimator does not tell the
seal-cap end from the closed end, so the axis it returns has an arbitrary sign (the
grasp is symmetric).
"""

from __future__ import annotations

import numpy as np

from fetchbench_classical.geometry import (
    LineObs,
    epipolar_distance_px,
    fundamental_matrix,
    line_plane_normal,
    plane_solve,
    propagate,
    segment_overlap,
    stereo_solve,
)
from fetchbench_classical.segment import Blob, blobs, tube_mask
from perception.estimate import Observation, TubeEstimate

TUBE_LENGTH_M = 0.150
TUBE_DIAMETER_M = 0.016

LENGTH_RANGE_M = (0.04, 0.20)
"""Plausible seen length: a partly hidden tube is shorter, nothing is much longer."""
DIAMETER_RANGE_M = (0.007, 0.032)
"""Plausible seen width (the mask's mean width; blur and the cap widen it)."""
RANGE_M = (0.5, 8.0)
"""NavCam: distance of a tube from the camera (the rover's own parts are nearer)."""

MAX_EPIPOLAR_PX = 6.0
MAX_ANGLE_DIFF_RAD = np.radians(25.0)
MIN_OVERLAP = 0.5
"""Of the shorter segment, along the epipolar lines."""
MIN_PLANE_SIN = 0.03
"""Below this the two image-line planes are too parallel to intersect."""

# Pixel precision of the measurements (one sigma), the inputs to first-order
# propagation; the scales below make the result honest against the truth on dev seeds.
SIGMA_CENTROID_PX = 0.7
SIGMA_END_PX = 2.0
SIGMA_LINE_PX = 0.7
"""Precision of the image line's position at its ends (sets the angle's sigma)."""
NAVCAM_CENTRE_SCALE = 2.0
NAVCAM_AXIS_SCALE = 0.4
WRIST_CENTRE_SCALE = 2.0
WRIST_AXIS_SCALE = 1.0
WRIST_TILT_SIGMA_RAD = np.radians(3.0)
"""A top view does not see the axis's tilt: the tube is taken as lying flat."""
DEFAULT_PRIOR_SIGMA_Z_M = 0.005
UNDERSIDE_DROP = 0.8
"""NavCam: the shaded underside of a tube blends with the ground, so its mask is narrower
than the tube and its centre line lies high; the centre is lowered by this times the
missing width (measured on dev seeds: about 4 mm for a mask 11 mm wide)."""


class ClassicalEstimator:
    """Tube estimates from camera images by colour segmentation and multi-view geometry.

    ``estimate`` takes the NavCam pair (``navcam_left``, ``navcam_right``) and returns
    one stereo estimate (source ``classical_stereo``) per tube seen in both; other
    frames alone give []. ``estimate_near`` takes the ``wrist`` frame and returns the
    back-projection of every tube in it onto the plane at the prior's height (source
    ``classical_wrist``). The axis sign is arbitrary (the cap end is not told apart).
    """

    name = "classical"
    wrist_looks = 2

    def estimate(self, observation: Observation) -> list[TubeEstimate]:
        """Stereo estimates from the NavCam pair, most confident first ([] without it)."""
        frames = observation.frames
        if "navcam_left" not in frames or "navcam_right" not in frames:
            return []
        fl, fr = frames["navcam_left"], frames["navcam_right"]
        bl, br = blobs(tube_mask(fl.rgb)), blobs(tube_mask(fr.rgb))
        out = [e for a, b in _match(fl.camera, fr.camera, bl, br)
               if (e := _stereo_estimate(fl.camera, fr.camera, a, b)) is not None]
        return sorted(out, key=lambda e: -e.confidence)

    def estimate_near(self, observation: Observation, prior: TubeEstimate
                      ) -> list[TubeEstimate]:
        """Wrist estimates on the plane ``z = prior.centre_world[2]``, most confident first."""
        frame = observation.frames.get("wrist")
        if frame is None:
            return []
        height = float(prior.centre_world[2])
        sigma_z = (float(np.sqrt(prior.cov_centre[2, 2])) if prior.cov_centre is not None
                   else DEFAULT_PRIOR_SIGMA_Z_M)
        out = [e for b in blobs(tube_mask(frame.rgb))
               if (e := _wrist_estimate(frame.camera, b, height, sigma_z)) is not None]
        return sorted(out, key=lambda e: -e.confidence)


def _match(cam_l, cam_r, bl: list[Blob], br: list[Blob]) -> list[tuple[Blob, Blob]]:
    """Left-right blob pairs whose segments overlap along the epipolar lines (a partly
    hidden tube's visible parts differ between the views) and whose image lines are alike
    in angle; greedy one-to-one by a combined cost. Lines along the epipolar lines are
    matched by their centroids' epipolar distance instead."""
    F = fundamental_matrix(cam_l, cam_r)
    costs = []
    for i, a in enumerate(bl):
        for j, b in enumerate(br):
            dang = abs((a.angle_rad - b.angle_rad + np.pi / 2) % np.pi - np.pi / 2)
            if dang > MAX_ANGLE_DIFF_RAD or a.centroid_px[0] - b.centroid_px[0] <= 0:
                continue
            obs_l = LineObs.from_blob(a)
            obs_r = LineObs.from_blob(b, flip=bool(a.direction_px @ b.direction_px < 0))
            overlap = segment_overlap(cam_l, cam_r, obs_l, obs_r)
            if overlap is None:
                e = epipolar_distance_px(F, a.centroid_px, b.centroid_px)
                if e > MAX_EPIPOLAR_PX:
                    continue
                miss = e / MAX_EPIPOLAR_PX
            elif overlap < MIN_OVERLAP:
                continue
            else:
                miss = 1.0 - overlap
            costs.append((miss + dang / MAX_ANGLE_DIFF_RAD, i, j))
    used_l, used_r, pairs = set(), set(), []
    for _, i, j in sorted(costs):
        if i not in used_l and j not in used_r:
            used_l.add(i)
            used_r.add(j)
            pairs.append((bl[i], br[j]))
    return pairs


def _plausibility(length_m: float, diameter_m: float) -> float:
    """A confidence in (0, 1] from how well the seen size fits the tube's model."""
    short = max(0.0, TUBE_LENGTH_M - length_m) / 0.05
    longer = max(0.0, length_m - TUBE_LENGTH_M) / 0.02
    wide = (diameter_m - TUBE_DIAMETER_M) / 0.008
    return float(np.exp(-0.5 * (short**2 + longer**2 + wide**2)))


def _stereo_estimate(cam_l, cam_r, a: Blob, b: Blob) -> TubeEstimate | None:
    obs_l = LineObs.from_blob(a)
    obs_r = LineObs.from_blob(b, flip=bool(a.direction_px @ b.direction_px < 0))
    n_l, n_r = line_plane_normal(cam_l, obs_l), line_plane_normal(cam_r, obs_r)
    use_planes = float(np.linalg.norm(np.cross(n_l, n_r))) > MIN_PLANE_SIN
    centre, axis, ends = stereo_solve(cam_l, cam_r, obs_l, obs_r, use_planes=use_planes)
    depth = float(np.linalg.norm(centre - cam_l.centre_world))
    length = float(np.linalg.norm(ends[1] - ends[0]))
    diameter = 0.5 * (a.width_px + b.width_px) * depth / cam_l.K[0, 0]
    if not (RANGE_M[0] <= depth <= RANGE_M[1] and LENGTH_RANGE_M[0] <= length
            <= LENGTH_RANGE_M[1] and DIAMETER_RANGE_M[0] <= diameter <= DIAMETER_RANGE_M[1]):
        return None

    def fn(x):
        c, ax, _ = stereo_solve(cam_l, cam_r, LineObs.from_vector(x[:7]),
                                LineObs.from_vector(x[7:]), use_planes=use_planes)
        return c, ax

    x = np.concatenate([obs_l.to_vector(), obs_r.to_vector()])
    sig = np.concatenate([_sigmas(a), _sigmas(b)])
    cov_c, cov_a = propagate(fn, x, sig)
    drop = UNDERSIDE_DROP * max(0.0, TUBE_DIAMETER_M - diameter)
    centre = centre - np.array([0.0, 0.0, drop])
    cov_c[2, 2] += (0.3 * drop) ** 2
    cov_c = NAVCAM_CENTRE_SCALE**2 * cov_c + _hidden_part_cov(axis, length)
    return TubeEstimate(
        centre, axis, _plausibility(length, diameter), "classical_stereo",
        extras={"length_m": length, "diameter_m": diameter, "axis_from_planes": use_planes,
                "blob_px": [a.centroid_px.tolist(), b.centroid_px.tolist()]},
        cov_centre=cov_c, cov_axis=NAVCAM_AXIS_SCALE**2 * cov_a)


def _hidden_part_cov(axis: np.ndarray, length_m: float) -> np.ndarray:
    """Centre covariance along the axis from the part of the tube not seen (dust, rocks):
    the hidden end is unknown, so the centre is off by up to half the missing length."""
    h = max(0.0, TUBE_LENGTH_M - length_m)
    return (h / 2) ** 2 * np.outer(axis, axis)


def _sigmas(blob: Blob) -> np.ndarray:
    """Input sigmas of a LineObs vector: centroid (2), angle (1), ends (4)."""
    s_ang = SIGMA_LINE_PX / max(blob.length_px / 2, 5.0)
    return np.array([SIGMA_CENTROID_PX, SIGMA_CENTROID_PX, s_ang, *[SIGMA_END_PX] * 4])


def _wrist_estimate(camera, blob: Blob, height_m: float, sigma_z_m: float
                    ) -> TubeEstimate | None:
    obs = LineObs.from_blob(blob)
    try:
        centre, axis, ends = plane_solve(camera, obs, height_m)
    except ValueError:
        return None
    depth = float(np.linalg.norm(centre - camera.centre_world))
    length = float(np.linalg.norm(ends[1] - ends[0]))
    diameter = blob.width_px * depth / camera.K[0, 0]
    if not (LENGTH_RANGE_M[0] <= length <= LENGTH_RANGE_M[1]
            and DIAMETER_RANGE_M[0] <= diameter <= DIAMETER_RANGE_M[1]):
        return None
    x = obs.to_vector()

    def fn(v):
        c, ax, _ = plane_solve(camera, LineObs.from_vector(v[:7]), height_m + v[7])
        return c, ax

    cov_c, cov_a = propagate(fn, np.append(x, 0.0), np.append(_sigmas(blob), sigma_z_m))
    # The top view's axis is horizontal: its tilt is unmeasured, given the sigma of
    # tubes lying on rough ground.
    across = np.cross(axis, [0.0, 0.0, 1.0])
    up = np.cross(across / max(np.linalg.norm(across), 1e-9), axis)
    cov_a = WRIST_AXIS_SCALE**2 * cov_a + WRIST_TILT_SIGMA_RAD**2 * np.outer(up, up)
    return TubeEstimate(
        centre, axis, _plausibility(length, diameter), "classical_wrist",
        extras={"length_m": length, "diameter_m": diameter,
                "blob_px": blob.centroid_px.tolist()},
        cov_centre=WRIST_CENTRE_SCALE**2 * cov_c + _hidden_part_cov(axis, length),
        cov_axis=cov_a)
