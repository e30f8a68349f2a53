"""The two-stage estimator: detector -> full-resolution crops -> keypoint U-Net -> PnP / stereo.

It looks at camera frames and camera models only (an :class:`Observation`),
never at the simulator. Per frame: the detector runs on the letterboxed frame,
every detection is cut from the full-resolution frame into a stage-2 crop, the
U-Net's keypoints are decoded and PnP + RANSAC gives the pose in that camera.
With both NavCams in the observation, detections are matched between the
rectified views (same rows, positive disparity, similar size) and each matched
pair is solved jointly by stereo; an unmatched detection keeps its PnP pose.

Keypoints of a partly hidden tube are often poor, so every NavCam detection also gets
a depth that needs no keypoints (an *anchor*, :meth:`TwoStageEstimator.anchors`): its
mask is searched for along the same rows of the other rectified image (masked
normalised cross-correlation), or, when the place it matches holds no detection of the
other camera (the tube is hidden there), the depth that the tube's known diameter gives
the mask's width. A NavCam estimate whose centre is far from its detections' anchor is
moved onto it, and a detection without any pose becomes an estimate at its anchor.

Every tube becomes one :class:`TubeEstimate` in the world frame with the
detections, keypoints and poses behind it in its ``extras`` (a :class:`TwoStageExtras`).

Importing this module does not import PyTorch (the oracle's runs use its
:class:`TwoStageConfig` and never load a network): the networks' modules are imported by
:meth:`TwoStageEstimator.from_config`, which loads the weights.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.crops import make_crop
from perception.defaults import DETECTOR_THRESHOLD
from perception.defaults import DETECTOR_WEIGHTS as DET
from perception.defaults import KEYPOINT_WEIGHTS as KP
from perception.detector.boxes import Detection, box_iou
from perception.estimate import (
    NAVCAMS,
    SIDE_FRAMES,
    EstimateExtras,
    Method,
    Observation,
    Source,
    TubeEstimate,
)
from perception.ground import WRIST_RANGE_M, MovedPair, NotRectifiedError, rectify_moved_pair
from perception.pose import solve_pnp, solve_stereo, triangulate
from perception.uncertainty import (
    Calibration,
    axis_covariance,
    ray_covariance,
)
from sim.camera import CameraModel
from sim.errors import ParameterError

if TYPE_CHECKING:
    from perception.detector.model import TubeDetector
    from perception.keypoints.evaluate import CropResult
    from perception.keypoints.model import KeypointModel
    from sim.tube import TubeGeometry

STEREO_MAX_DY_PX = 16.0
STEREO_MAX_SIZE_RATIO = 1.6
CONFIDENCE_REPROJ_PX = 4.0
ANCHOR_DEPTH_RANGE_M = (0.4, 8.0)
"""Depths the row search for a detection's mask covers (NavCam tubes lie at 1-3 m)."""
ANCHOR_CONFIRM_IOU = 0.1
"""The searched box, moved by the disparity found, must overlap a detection of the other
camera this much for the match to count (else the tube is taken as hidden there)."""
ANCHOR_SIZE_AGREEMENT = 0.15
"""An unconfirmed match is kept when its depth is within this fraction of the size depth."""
RECENTRE_M = 0.06
"""A NavCam estimate farther than this from its anchor is moved onto the anchor."""
MIN_MASK_POINTS = 20
KEYPOINT_SIGMA_CROP_PX = 2.0
"""The decoded keypoints' noise a PnP covariance assumes at least (128-px crop pixels);
the calibration (:mod:`perception.uncertainty`) scales what it gives."""
ANCHOR_DISPARITY_SIGMA_PX = 0.5
ANCHOR_SIZE_DEPTH_SIGMA = 0.15
"""Relative precision of a depth from the mask's width."""
MASK_CENTROID_SIGMA_PX = 2.0
MASK_AXIS_SIGMA_DEG = 5.0
"""Spread of a mask's principal direction as a tube's axis."""


def estimate_confidence(detection_score: float, n_inliers: int, n_total: int,
                        reprojection_px: float) -> float:
    """In [0, 1]: detection score x inlier share x 1 / (1 + (rms / 4 px)^2).

    The reprojection term is in the pixels of the image the keypoints were solved in
    (crop pixels for PnP, frame pixels for stereo); it ranks estimates, it is not a
    calibrated probability.
    """
    if n_total <= 0 or n_inliers <= 0:
        return 0.0
    return float(detection_score * n_inliers / n_total
                 / (1.0 + (reprojection_px / CONFIDENCE_REPROJ_PX) ** 2))


def source_rank(source: str) -> int:
    """Stereo and wrist estimates before a single NavCam's (whose depth is poorly
    constrained at 1.5-2.5 m) and a detection's anchor alone (``*_anchor``)."""
    s = Source.parse(source)
    mono = s.method is Method.PNP and not s.fused and s.camera in NAVCAMS
    return 1 if mono or s.method is Method.ANCHOR else 0


@dataclass(frozen=True)
class Anchor:
    """A NavCam detection's tube centre from its depth alone (no keypoints).

    Attributes:
        centre_world: (3,) the ray through the mask's centroid at the depth found, pushed
            back by the tube's radius (the depth is the visible surface's).
        depth_m: along the detection camera's optical axis (of the visible surface).
        method: 'disparity' (row search in the other NavCam) or 'size' (mask width).
        ncc: the row search's peak correlation (also kept for 'size').
        axis_world: (3,) the mask's direction on the horizontal plane through the centre
            (:func:`mask_estimate`), or None when the mask is not elongated.
        cov_centre: (3, 3) world covariance: the depth's precision along the ray
            (:data:`ANCHOR_DISPARITY_SIGMA_PX` of disparity, or
            :data:`ANCHOR_SIZE_DEPTH_SIGMA` of a size depth), the mask centroid's
            (:data:`MASK_CENTROID_SIGMA_PX`) across it.
    """

    centre_world: np.ndarray
    depth_m: float
    method: str
    ncc: float
    axis_world: np.ndarray | None
    cov_centre: np.ndarray | None = None

    def to_json(self) -> dict:
        return {"centre_world": np.round(self.centre_world, 4).tolist(),
                "depth_m": round(self.depth_m, 4), "method": self.method,
                "ncc": round(self.ncc, 3)}


@dataclass(frozen=True)
class TwoStageConfig:
    """Settings of the two-stage estimator (plain data: scenario files and CLIs fill it).

    Attributes:
        detector_weights / keypoint_weights: checkpoints ('' = the shipped ones).
        detector_threshold: minimum detection score.
        stereo: fuse the NavCam pair by stereo where a detection matches in both views.
        min_pose_confidence: estimates below are dropped.
        calibrated: scale the estimates' covariances by the calibration measured for the
            keypoint weights (:mod:`perception.uncertainty`); False gives the raw
            first-order covariances (what the calibration itself is measured on).
    """

    detector_weights: str = ""
    keypoint_weights: str = ""
    detector_threshold: float = DETECTOR_THRESHOLD
    stereo: bool = True
    min_pose_confidence: float = 0.0
    calibrated: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.detector_threshold <= 1.0:
            raise ParameterError(f"detector_threshold must be in [0, 1], got "
                                 f"{self.detector_threshold}", key="detector_threshold",
                                 value=self.detector_threshold, allowed=(0.0, 1.0))
        if not 0.0 <= self.min_pose_confidence <= 1.0:
            raise ParameterError(f"min_pose_confidence must be in [0, 1], got "
                                 f"{self.min_pose_confidence}", key="min_pose_confidence",
                                 value=self.min_pose_confidence, allowed=(0.0, 1.0))


@dataclass
class ViewResult:
    """One detection in one camera and what stage 2 made of it.

    Attributes:
        camera: camera name.
        detection: the box (frame pixels) and score.
        keypoints_uv: (N, 2) decoded keypoints in frame pixels.
        keypoint_confidence: (N,).
        T_world_tube: PnP pose in the world frame, or None when PnP refused.
        pose_confidence: :func:`estimate_confidence` of the PnP pose (0 without one).
    """

    camera: str
    detection: Detection
    keypoints_uv: np.ndarray
    keypoint_confidence: np.ndarray
    T_world_tube: np.ndarray | None
    pose_confidence: float
    details: dict = field(default_factory=dict)
    mask_uv: np.ndarray | None = field(default=None, repr=False)  # (M, 2) frame px
    cov_centre_world: np.ndarray | None = field(default=None, repr=False)  # of the PnP pose
    cov_axis_world: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        return {"camera": self.camera, **self.detection.to_json(),
                "keypoints_uv": np.round(self.keypoints_uv, 2).tolist(),
                "keypoint_confidence": np.round(self.keypoint_confidence, 3).tolist(),
                "pnp": self.T_world_tube is not None,
                "pose_confidence": round(self.pose_confidence, 4)}


@dataclass(frozen=True)
class TwoStageExtras(EstimateExtras):
    """What lies behind a two-stage estimate (its :attr:`TubeEstimate.extras`); a later
    step adds to it with :func:`dataclasses.replace`.

    Attributes:
        views: the detections it was solved from (two for a stereo estimate, one for a
            PnP, mask or anchor one).
        T_world_tube: (4, 4) the pose solved (PnP or stereo), or None (a mask or anchor
            estimate).
        stereo: a stereo solve's figures, its numbers and strings ({} for the others).
        refined: how the predicted masks refined it: '' (not), ``mask_line`` (a top-down
            view's mask line, :func:`line_estimate`), ``mask_line_stereo`` (the NavCam
            pair's mask lines), ``one_end_stereo`` (the pair's mask lines and the seen
            end's keypoints, one end hidden: :func:`one_end_stereo`), ``ends_apart_stereo``
            (the pair's masks, one view's keypoints of both ends together:
            :func:`ends_apart_stereo`), ``lying_stereo`` (the pair's masks as a tube
            lying on the ground, the estimate stood too steep: :func:`lying_stereo`).
        centre_before_line: (3,) the centre before the NavCam pair's mask lines moved it.
        line_plane_angle_deg: the angle between those lines' planes.
        pnp_centre_world: (3,) the PnP centre a mask line refined.
        pair_depth: the wrist pair's depth of the mask (:func:`pair_depth`), or None.
        pair_ground_z: the ground's height around the mask (:func:`pair_ground`), or None.
        mask_ends: what the mask's ends said along the axis (:func:`mask_along`), or None.
        unscaled_centre_world: (3,) a monocular centre before :func:`at_depth` moved it.
        anchor: the NavCam detection's depth-only centre it was moved onto or made from.
        centre_before_anchor: (3,) the centre before it was moved onto ``anchor``.
        ends_turned: the NavCam pair's estimate was turned end for end by the views' order
            of its ends (:func:`ends_ordered`).
    """

    views: tuple[ViewResult, ...] = ()
    T_world_tube: np.ndarray | None = None
    stereo: Mapping[str, int | float | str] = field(default_factory=dict)
    refined: str = ""
    centre_before_line: np.ndarray | None = None
    line_plane_angle_deg: float | None = None
    pnp_centre_world: np.ndarray | None = None
    pair_depth: PairDepth | None = None
    pair_ground_z: float | None = None
    mask_ends: MaskEnds | None = None
    unscaled_centre_world: np.ndarray | None = None
    anchor: Anchor | None = None
    centre_before_anchor: np.ndarray | None = None
    ends_turned: bool = False

    @classmethod
    def of(cls, estimate: TubeEstimate) -> TwoStageExtras:
        """``estimate``'s extras as the two-stage estimator's: its own, or for another
        estimator's plain mapping, one holding only that mapping's ``views`` (if any)."""
        extras = estimate.extras
        if isinstance(extras, TwoStageExtras):
            return extras
        views = extras.get("views", ()) if isinstance(extras, Mapping) else ()
        return cls(views=tuple(views))


class TwoStageEstimator:
    """Frames + camera models in, tube estimates out: stereo and wrist estimates first,
    then single-NavCam ones, each group most confident first."""

    def __init__(self, detector: TubeDetector, keypoints: KeypointModel,
                 config: TwoStageConfig = TwoStageConfig(),
                 calibration: Calibration | None = None) -> None:
        self.detector = detector
        self.detector.score_threshold = config.detector_threshold
        self.keypoints = keypoints
        self.config = config
        self.calibration = calibration or Calibration()
        self.last_views: dict[str, list[ViewResult]] = {}  # of the latest estimate()

    @classmethod
    def from_config(cls, config: TwoStageConfig = TwoStageConfig()) -> TwoStageEstimator:
        from perception.detector.model import TubeDetector  # PyTorch comes with the weights
        from perception.keypoints.model import KeypointModel

        det = TubeDetector.load(Path(config.detector_weights or DET))
        kp_path = Path(config.keypoint_weights or KP)
        kp = KeypointModel.load(kp_path)
        calibration = Calibration.for_weights(kp_path) if config.calibrated else None
        return cls(det, kp, config, calibration)

    # -- per camera -------------------------------------------------------------------
    def views(self, observation: Observation) -> dict[str, list[ViewResult]]:
        """Detections with keypoints and PnP poses, per camera of the observation."""
        out: dict[str, list[ViewResult]] = {}
        for name, frame in observation.view_frames.items():
            cam = frame.camera
            dets = self.detector.detect(frame.rgb)
            if not dets:
                out[name] = []
                continue
            crops = [make_crop(frame.rgb, cam.K, d.box_xyxy, self.keypoints.config.input_size)
                     for d in dets]
            preds = self.keypoints.predict(np.stack([c.rgb for c in crops]))
            S = self.keypoints.config.input_size
            res = []
            for d, c, p in zip(dets, crops, preds, strict=True):
                est = solve_pnp(p.keypoints_uv, c.K, self.keypoints.p_tube, p.confidence,
                                image_size=(S, S), keypoint_sigma_px=KEYPOINT_SIGMA_CROP_PX)
                T = est.in_world(cam.T_world_cam) if est is not None else None
                conf = 0.0 if est is None else estimate_confidence(
                    d.score, est.n_inliers, len(p.keypoints_uv), est.reprojection_px)
                cov_c, cov_a = (None, None) if est is None else \
                    est.covariance_in_world(cam.T_world_cam)
                ys, xs = np.nonzero(p.mask)
                mask_uv = c.to_frame(np.column_stack([xs, ys]).astype(float)) if len(xs) else None
                res.append(ViewResult(name, d, c.to_frame(p.keypoints_uv), p.confidence, T,
                                      conf, mask_uv=mask_uv, cov_centre_world=cov_c,
                                      cov_axis_world=cov_a))
            out[name] = res
        return out

    # -- fusion -----------------------------------------------------------------------
    @staticmethod
    def match_stereo(left: list[ViewResult], right: list[ViewResult]) -> list[tuple[int, int]]:
        """Pairs (i_left, j_right) of one tube in a rectified pair: box centres on the same
        rows (within ``STEREO_MAX_DY_PX``), positive disparity, similar box sizes."""
        if not left or not right:
            return []
        cost = np.full((len(left), len(right)), 1e6)
        for i, a in enumerate(left):
            ba = a.detection.box_xyxy
            for j, b in enumerate(right):
                bb = b.detection.box_xyxy
                dy = abs((ba[1] + ba[3]) - (bb[1] + bb[3])) / 2
                disparity = (ba[0] + ba[2]) / 2 - (bb[0] + bb[2]) / 2
                ha, hb = ba[3] - ba[1], bb[3] - bb[1]
                ratio = max(ha, hb) / max(min(ha, hb), 1e-6)
                if dy <= STEREO_MAX_DY_PX and disparity > 0 and ratio <= STEREO_MAX_SIZE_RATIO:
                    cost[i, j] = dy + 2.0 * (ratio - 1.0) * 10
        rows, cols = linear_sum_assignment(cost)
        return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if cost[i, j] < 1e6]

    def anchors(self, observation: Observation,
                views: dict[str, list[ViewResult]]) -> dict[tuple[str, int], Anchor]:
        """An :class:`Anchor` for every NavCam detection with a mask, keyed (camera, index).

        The mask (dilated 1 px) is searched for along the same rows of the other NavCam
        (:func:`match_along_rows`). The disparity found is used when the box moved by it
        overlaps a detection of the other camera (:data:`ANCHOR_CONFIRM_IOU`), or agrees
        with the mask width's depth (:func:`size_depth`, :data:`ANCHOR_SIZE_AGREEMENT`);
        otherwise the tube is taken as hidden in the other view and the size depth is used.
        """
        out: dict[tuple[str, int], Anchor] = {}
        cams = {c: observation.camera(c) for c in NAVCAMS}
        baseline = float(np.linalg.norm(cams[NAVCAMS[0]].centre_world
                                        - cams[NAVCAMS[1]].centre_world))
        geometry = self.keypoints.geometry
        for name, other, sign in ((NAVCAMS[0], NAVCAMS[1], 1), (NAVCAMS[1], NAVCAMS[0], -1)):
            cam = cams[name]
            fb = float(cam.K[0, 0]) * baseline
            d_range = (fb / ANCHOR_DEPTH_RANGE_M[1], fb / ANCHOR_DEPTH_RANGE_M[0])
            for k, v in enumerate(views.get(name, [])):
                if v.mask_uv is None or len(v.mask_uv) < MIN_MASK_POINTS:
                    continue
                found = match_along_rows(observation.frames[name].rgb,
                                         observation.frames[other].rgb, v.detection.box_xyxy,
                                         v.mask_uv, sign, d_range)
                z_size = size_depth(v.mask_uv, float(cam.K[0, 0]), geometry.outer_diameter_m)
                if found is None and z_size is None:
                    continue
                method, ncc, depth = "size", -1.0, z_size
                if found is not None:
                    disparity, ncc = found
                    z = fb / disparity
                    moved = np.asarray(v.detection.box_xyxy, float) - sign * disparity * \
                        np.array([1.0, 0.0, 1.0, 0.0])
                    others = [w.detection.box_xyxy for w in views.get(other, [])]
                    confirmed = bool(others) and \
                        float(box_iou(moved, np.array(others)).max()) >= ANCHOR_CONFIRM_IOU
                    if confirmed or z_size is None or \
                            abs(z / z_size - 1.0) <= ANCHOR_SIZE_AGREEMENT:
                        method, depth = "disparity", z
                uv = v.mask_uv.mean(axis=0)
                centre = ray_point(cam, uv, depth, push_m=geometry.outer_diameter_m / 2)
                est = mask_estimate(v.mask_uv, cam.K, cam.T_world_cam, float(centre[2]))
                fx = float(cam.K[0, 0])
                sigma_depth = (depth**2 / fb * ANCHOR_DISPARITY_SIGMA_PX
                               if method == "disparity" else ANCHOR_SIZE_DEPTH_SIGMA * depth)
                cov = ray_covariance(cam.centre_world, centre,
                                     MASK_CENTROID_SIGMA_PX * depth / fx, sigma_depth)
                out[(name, k)] = Anchor(centre, float(depth), method, float(ncc),
                                        None if est is None else est[1], cov)
        return out

    def estimate(self, observation: Observation) -> list[TubeEstimate]:
        views = self.last_views = self.views(observation)
        out: list[TubeEstimate] = []
        used: set[tuple[str, int]] = set()
        stereo = self.config.stereo and all(c in views for c in NAVCAMS)
        anchors = self.anchors(observation, views) if stereo else {}
        if stereo:
            left, right = views["navcam_left"], views["navcam_right"]
            cam_l, cam_r = observation.camera("navcam_left"), observation.camera("navcam_right")
            for i, j in self.match_stereo(left, right):
                a, b = left[i], right[j]
                sol = solve_stereo(a.keypoints_uv, b.keypoints_uv, cam_l, cam_r,
                                   self.keypoints.p_tube, a.keypoint_confidence,
                                   b.keypoint_confidence)
                if sol is None:
                    continue
                T, info = sol
                conf = estimate_confidence(min(a.detection.score, b.detection.score),
                                           info["n_inliers"], 2 * len(self.keypoints.p_tube),
                                           info["reprojection_px"])
                keys = [("navcam_left", i), ("navcam_right", j)]
                est = self._estimate(T, conf, "navcam_stereo", [a, b], info,
                                     info["cov_centre_world"], info["cov_axis_world"])
                est = refine_pair(est, a, b, cam_l, cam_r, self.keypoints.p_tube,
                                  self.keypoints.geometry.length_m)
                out.append(_recentred(est, _best_anchor(anchors, keys)))
                used |= set(keys)
        for name, results in views.items():
            for k, v in enumerate(results):
                if (name, k) in used:
                    continue
                anchor = anchors.get((name, k))
                if v.T_world_tube is not None:
                    out.append(_recentred(self._estimate(v.T_world_tube, v.pose_confidence, name,
                                                         [v], {}, v.cov_centre_world,
                                                         v.cov_axis_world), anchor))
                elif anchor is not None:
                    out.append(_anchor_estimate(anchor, name, observation.camera(name), v))
        if stereo:
            out = _drop_duplicates(out)
        out = [self.calibration.apply(e) for e in out
               if e.confidence >= self.config.min_pose_confidence]
        return sorted(out, key=lambda e: (source_rank(e.source), -e.confidence))

    def estimate_near(self, observation: Observation, prior: TubeEstimate) -> list[TubeEstimate]:
        """:meth:`estimate` for a look from above a tube lying on the ground (the wrist
        camera's), each detection refined by its predicted mask (:func:`line_estimate`).

        The mask's principal line, back-projected onto the horizontal plane at the tube's
        height, places the tube across its axis and gives its yaw far better than the
        keypoints do (a median 0.7 mm and 0.2 deg against 1.2 mm and 1 deg on development
        seeds); the mask's ends and the estimator's tube model place it along the axis
        (:func:`mask_along`), and the PnP pose of the same detection gives the height and
        the tilt (and the position along the axis where the mask's ends do not). A
        detection whose PnP refused gets the mask's estimate alone (source
        ``<camera>_mask``), at ``prior``'s height; so does one whose PnP centre lies more
        than :data:`PRIOR_HEIGHT_GAP_M` above or below ``prior``'s.

        When the observation holds the wrist camera's second frame (``wrist_side``, a
        pair with ``wrist``), the mask's depth comes from the pair (:func:`pair_depth`):
        the PnP centre is moved along its ray to it (a PnP's depth rests on the tube's
        apparent length, which dust and shadows shorten), the mask's plane is at that
        height, with the pair's depth uncertainty, and the tilt is the slope of the pair's
        pieces instead of the PnP pose's. Where the tube's pieces do not match, the
        height is the ground's around the mask plus a radius (:func:`pair_ground`). The
        pair also tells which end of a mask shorter than the tube is hidden
        (:func:`hidden_side`).
        Estimates of the NavCam pair, if the observation holds it, are :meth:`estimate`'s."""
        out = []
        pair = _wrist_pair(observation)
        pnp_of: dict[int, TubeEstimate] = {}
        for e in self.estimate(observation):
            views = TwoStageExtras.of(e).views
            if len(views) == 1 and views[0].camera not in NAVCAMS:
                pnp_of[id(views[0])] = e
            else:
                out.append(e)
        for name, results in self.last_views.items():
            if name in NAVCAMS:
                continue
            cam = observation.camera(name)
            for v in results:
                pnp = pnp_of.get(id(v))
                has_mask = v.mask_uv is not None and len(v.mask_uv) >= MIN_MASK_POINTS
                depth = pair_depth(pair, cam, v) if pair is not None and name == "wrist" \
                    and has_mask else None
                if pnp is not None and depth is not None:
                    pnp = at_depth(pnp, cam, depth)
                if pnp is not None and abs(float(pnp.centre_world[2] - prior.centre_world[2])) \
                        > PRIOR_HEIGHT_GAP_M:
                    pnp = None  # a scale error (a dusty tube's keypoints): the mask alone
                line = None
                if has_mask:
                    line = line_estimate(v, cam, prior, pnp, depth, self.keypoints.geometry,
                                         pair if name == "wrist" else None)
                if line is not None:
                    out.append(self.calibration.apply(line))
                elif pnp is not None:
                    out.append(pnp)
        return out

    @staticmethod
    def _estimate(T: np.ndarray, conf: float, source: str, views: list[ViewResult],
                  info: dict, cov_centre: np.ndarray | None = None,
                  cov_axis: np.ndarray | None = None) -> TubeEstimate:
        extras = TwoStageExtras(tuple(views), T, {k: v for k, v in info.items()
                                                  if isinstance(v, (int, float, str))})
        return TubeEstimate(T[:3, 3].copy(), T[:3, 2].copy(), float(np.clip(conf, 0, 1)), source,
                            extras, cov_centre, cov_axis)


def mask_estimate(mask_uv: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                  plane_z: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre and horizontal axis of a tube from its mask: the centroid and the principal
    direction (PCA) of the mask pixels, back-projected onto the plane z = ``plane_z``."""
    pca = _elongated_pca(mask_uv)
    if pca is None:  # not elongated: no axis to read
        return None
    c, vecs = pca
    d = vecs[:, -1]
    pts = []
    Kinv = np.linalg.inv(K)
    C = T_world_cam[:3, 3]
    for uv in (c - 10 * d, c, c + 10 * d):
        ray = T_world_cam[:3, :3] @ (Kinv @ np.array([uv[0], uv[1], 1.0]))
        if abs(ray[2]) < 1e-6:
            return None
        t = (plane_z - C[2]) / ray[2]
        if t <= 0:
            return None
        pts.append(C + t * ray)
    axis = pts[2] - pts[0]
    axis[2] = 0.0
    n = np.linalg.norm(axis)
    return (pts[1], axis / n) if n > 1e-9 else None


LINE_STEREO_MIN_PLANE_ANGLE_DEG = 1.5
"""Two views' mask-line planes closer to parallel than this (a tube lying along the
baseline) do not fix a line: the keypoint stereo pose stands. (At 2 m with a 0.2 m
baseline the planes of a line across the baseline meet at about 6 deg.)"""
LINE_STEREO_SIGMA_PX = 0.5
"""Precision of a NavCam mask's principal line across the tube (frame pixels)."""
LINE_STEREO_MAX_MOVE_M = 0.05


def _mask_line(mask_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(point, unit direction) of a mask's principal line in the image, or None."""
    pca = _elongated_pca(np.asarray(mask_uv, float))
    return None if pca is None else (pca[0], pca[1][:, -1])


def _line_plane(camera: CameraModel, point_uv: np.ndarray, dir_uv: np.ndarray) -> np.ndarray:
    """The plane (n, d) with n·X + d = 0, world frame, through the camera centre and the
    image line through ``point_uv`` along ``dir_uv``."""
    Kinv = np.linalg.inv(camera.K)
    R = camera.T_world_cam[:3, :3]
    r1 = R @ (Kinv @ np.array([*point_uv, 1.0]))
    r2 = R @ (Kinv @ np.array([*(point_uv + 50.0 * dir_uv), 1.0]))
    n = np.cross(r1, r2)
    n /= np.linalg.norm(n)
    return np.array([*n, -float(n @ camera.centre_world)])


def _intersect_planes(p1: np.ndarray, p2: np.ndarray, near: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray] | None:
    """The line where two planes meet, as (its point nearest ``near``, unit direction)."""
    d = np.cross(p1[:3], p2[:3])
    s = float(np.linalg.norm(d))
    if s < 1e-9:
        return None
    d /= s
    # The point on both planes nearest to `near`: min |x - near|² s.t. n_i·x = -d_i.
    A = np.array([p1[:3], p2[:3]])
    b = -np.array([p1[3], p2[3]]) - A @ near
    x = near + A.T @ np.linalg.solve(A @ A.T, b)
    return x, d


def _pair_mask_lines(left: ViewResult, right: ViewResult
                     ) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Both NavCam views' mask principal lines (:func:`_mask_line`), or None when either
    view has no elongated mask."""
    if left.mask_uv is None or right.mask_uv is None:
        return None
    lines = [_mask_line(v.mask_uv) for v in (left, right)]
    return None if any(line is None for line in lines) else lines


def _planes_angle_deg(p1: np.ndarray, p2: np.ndarray) -> float:
    """The angle between two planes (n, d), in degrees, 0-90."""
    return float(np.degrees(np.arccos(min(1.0, abs(float(p1[:3] @ p2[:3]))))))


def _pair_planes(lines: list[tuple[np.ndarray, np.ndarray]], cam_l: CameraModel,
                 cam_r: CameraModel) -> tuple[list[np.ndarray], float]:
    """The planes through each NavCam and its mask's principal line (``lines``:
    :func:`_pair_mask_lines`'), and the angle between them in degrees."""
    planes = [_line_plane(cam, pt, dv) for (pt, dv), cam in zip(lines, (cam_l, cam_r),
                                                                strict=True)]
    return planes, _planes_angle_deg(*planes)


def line_stereo(est: TubeEstimate, left: ViewResult, right: ViewResult,
                cam_l: CameraModel, cam_r: CameraModel) -> TubeEstimate | None:
    """A NavCam stereo estimate moved onto the tube's axis line triangulated from the two
    views' predicted masks.

    Each mask's principal line and its camera centre span a plane; the two planes meet in
    the 3D axis line, which needs no keypoint: it holds where the keypoints of a dusty or
    half-hidden tube go wrong. The estimate keeps its position along the axis (the
    keypoints'); across the axis and in depth it takes the line's, with the covariance
    of :data:`LINE_STEREO_SIGMA_PX` of line offset in each view (numerically
    propagated). Returns None (keep ``est``) without two elongated masks, when the
    planes are within :data:`LINE_STEREO_MIN_PLANE_ANGLE_DEG` of parallel, when the
    line lies more than :data:`LINE_STEREO_MAX_MOVE_M` from the keypoints' centre, or
    when its covariance across the axis is larger than the keypoint estimate's.
    """
    lines = _pair_mask_lines(left, right)
    if lines is None:
        return None

    def solve(offsets: np.ndarray):
        planes = []
        for (pt, dv), off, cam in zip(lines, offsets, (cam_l, cam_r), strict=True):
            normal_uv = np.array([-dv[1], dv[0]])
            planes.append(_line_plane(cam, pt + off * normal_uv, dv))
        return planes, _intersect_planes(planes[0], planes[1], est.centre_world)

    planes, found = solve(np.zeros(2))
    if found is None:
        return None
    angle = _planes_angle_deg(*planes)
    if angle < LINE_STEREO_MIN_PLANE_ANGLE_DEG:
        return None
    x, direction = found
    if np.linalg.norm(x - est.centre_world) > LINE_STEREO_MAX_MOVE_M:
        return None
    axis = direction if float(direction @ est.axis_world) >= 0 else -direction
    J = np.empty((3, 2))
    for k in range(2):
        dk = np.zeros(2)
        dk[k] = 0.5
        fp, fm = solve(dk)[1], solve(-dk)[1]
        if fp is None or fm is None:
            return None
        J[:, k] = (fp[0] - fm[0]) / 1.0
    cov_line = J @ J.T * LINE_STEREO_SIGMA_PX**2
    cov_est = est.cov_centre if est.cov_centre is not None else np.eye(3) * 1e-4
    along = float(axis @ cov_est @ axis)
    P = np.eye(3) - np.outer(axis, axis)
    if np.trace(P @ cov_line @ P) >= np.trace(P @ cov_est @ P):
        return None  # the keypoints place the axis better (a line near the baseline's plane)
    cov_c = P @ cov_line @ P + along * np.outer(axis, axis)
    extras = replace(TwoStageExtras.of(est), refined="mask_line_stereo",
                     centre_before_line=est.centre_world, line_plane_angle_deg=round(angle, 2))
    return TubeEstimate(x, axis, est.confidence, est.source, extras, cov_c, est.cov_axis)


ONE_END_CONF_RATIO = 3.0
"""The NavCam pair's keypoints of one end this many times as confident (mean over both
views) as the other end's: the other end is hidden (a rock, a sand drift)."""
ONE_END_MIN_CONF = 0.1
"""A seen end's keypoint is triangulated when both views are at least this confident."""
ONE_END_MAX_MOVE_M = 0.2
ONE_END_MAX_OFF_M = 0.015
"""The seen end's triangulated keypoints further than this from the masks' axis line
(the tube's radius is 13.5 mm): the line is not the tube's (development seeds
100,500-100,523: 0.7-10.5 mm where the line held, 43 and 90 mm where it did not)."""


def _along_line(camera: CameraModel, uv: np.ndarray, point: np.ndarray,
                direction: np.ndarray) -> np.ndarray:
    """For each pixel, the position along the 3D line (``point``, unit ``direction``) of
    the line's point nearest the pixel's viewing ray."""
    uv1 = np.c_[np.asarray(uv, float), np.ones(len(uv))]
    rays = (camera.T_world_cam[:3, :3] @ np.linalg.solve(camera.K, uv1.T)).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    w0 = point - camera.centre_world
    b = rays @ direction
    e = rays @ w0
    return (b * e - float(direction @ w0)) / np.maximum(1.0 - b**2, 1e-9)


def _remade(est: TubeEstimate, centre: np.ndarray, axis: np.ndarray, refined: str,
            angle_deg: float, max_move_m: float) -> TubeEstimate | None:
    """``est`` made again at ``centre`` along ``axis`` from the NavCam pair's masks (by
    the step ``refined``, their planes ``angle_deg`` apart), or None for a move over
    ``max_move_m``. The centre's covariance stays ``est``'s; the axis's keeps its spread
    around the new axis."""
    if np.linalg.norm(centre - est.centre_world) > max_move_m:
        return None
    cov_axis = None if est.cov_axis is None else \
        axis_covariance(axis, float(np.sqrt(max(np.trace(est.cov_axis), 0.0) / 2)))
    extras = replace(TwoStageExtras.of(est), refined=refined,
                     centre_before_line=est.centre_world,
                     line_plane_angle_deg=round(angle_deg, 2))
    return TubeEstimate(centre, axis, est.confidence, est.source, extras, est.cov_centre,
                        cov_axis)


def one_end_stereo(est: TubeEstimate, left: ViewResult, right: ViewResult,
                   cam_l: CameraModel, cam_r: CameraModel,
                   p_tube: np.ndarray) -> TubeEstimate | None:
    """A NavCam stereo estimate of a tube with one end hidden, made again from what the
    pair sees of it: the seen end's keypoints and the masks.

    With one end hidden, the keypoint stereo pose rests on one end face's points, whose
    lever arm for the axis is a few millimetres: on development crops its axis was
    tens of degrees off while those points were within 1-2 px. Here the axis line is the
    masks' (:func:`line_stereo`'s planes), pointing from the seen end (the one whose
    keypoints are :data:`ONE_END_CONF_RATIO` times as confident) towards the rest of the
    mask; the seen end's keypoints, triangulated, place the tube along it (each at its
    model height on the axis). Returns None (keep ``est``) when both ends' keypoints are
    alike, without two elongated masks or with their planes near parallel, without a
    seen keypoint confident in both views, when the line passes more than
    :data:`ONE_END_MAX_OFF_M` from the seen end, or for a move over
    :data:`ONE_END_MAX_MOVE_M`. The centre's covariance stays the estimate's; the axis's
    keeps its spread around the new axis.
    """
    z = np.asarray(p_tube, float)[:, 2]
    conf = np.minimum(left.keypoint_confidence, right.keypoint_confidence)
    mean = np.mean([left.keypoint_confidence, right.keypoint_confidence], axis=0)
    seal, closed = float(mean[z > 0].mean()), float(mean[z < 0].mean())
    if max(seal, closed) < ONE_END_CONF_RATIO * max(min(seal, closed), 1e-6):
        return None
    sign = 1.0 if seal > closed else -1.0  # the seen end: +z (seal) or -z (closed)
    use = (z * sign > 0) & (conf >= ONE_END_MIN_CONF) & \
        np.isfinite(left.keypoints_uv).all(axis=1) & np.isfinite(right.keypoints_uv).all(axis=1)
    if not use.any():
        return None
    lines = _pair_mask_lines(left, right)
    if lines is None:
        return None
    planes, angle = _pair_planes(lines, cam_l, cam_r)
    if angle < LINE_STEREO_MIN_PLANE_ANGLE_DEG:
        return None
    X = triangulate(left.keypoints_uv[use], right.keypoints_uv[use], cam_l, cam_r)
    seen_mean = X.mean(axis=0)
    found = _intersect_planes(planes[0], planes[1], seen_mean)
    if found is None:
        return None
    x0, d = found
    if float(np.linalg.norm(seen_mean - x0)) > ONE_END_MAX_OFF_M:
        return None  # the masks' line misses the seen end: one of the masks is not the tube
    t_end = float(np.median((X - x0) @ d))
    t_mask = float(np.median(np.concatenate(
        [_along_line(cam, v.mask_uv, x0, d) for v, cam in ((left, cam_l), (right, cam_r))])))
    towards_rest = d if t_mask >= t_end else -d
    axis = -sign * towards_rest  # closed -> seal
    centre = float(np.median((X - x0) @ d - z[use] * float(axis @ d))) * d + x0
    return _remade(est, centre, axis, "one_end_stereo", angle, ONE_END_MAX_MOVE_M)


def refine_pair(est: TubeEstimate, left: ViewResult, right: ViewResult,
                cam_l: CameraModel, cam_r: CameraModel, p_tube: np.ndarray,
                length_m: float) -> TubeEstimate:
    """The NavCam pair's keypoint stereo estimate as the estimator refines it by the two
    views' masks: :func:`one_end_stereo` where one end is hidden, else
    :func:`ends_apart_stereo` where one view's keypoints put both ends together, else
    :func:`line_stereo`, else ``est`` unchanged; then :func:`lying_stereo` where that
    estimate stands steeper than a tube lying on the ground; then :func:`ends_ordered`. ``fetchbench
    eval keypoints`` scores this step on crops (``navcam_pair``) as
    :meth:`TwoStageEstimator.estimate` takes it."""
    est = one_end_stereo(est, left, right, cam_l, cam_r, p_tube) or \
        ends_apart_stereo(est, left, right, cam_l, cam_r, p_tube, length_m) or \
        line_stereo(est, left, right, cam_l, cam_r) or est
    est = lying_stereo(est, left, right, cam_l, cam_r, p_tube) or est
    return ends_ordered(est, left, right, cam_l, cam_r, p_tube) or est


def crop_pair_pose(T_stereo: np.ndarray, info: dict, left: CropResult, right: CropResult,
                   cam_l: CameraModel, cam_r: CameraModel, model: KeypointModel) -> np.ndarray:
    """A NavCam pair's keypoint stereo pose on held-out crops, refined as
    :meth:`TwoStageEstimator.estimate` refines it (:func:`refine_pair`), as a pose: the
    stereo pose turned by the least rotation onto the refined axis, at the refined
    centre. ``left`` / ``right`` are the views' crop results (frame-pixel keypoints,
    their confidences and predicted mask pixels). ``fetchbench eval keypoints`` scores it as
    ``navcam_pair``; the anchors' disparity, which in the loop moves the centre
    afterwards, needs the whole frames and is not applied."""
    views = [ViewResult(name, Detection(np.zeros(4), 1.0), r.uv_frame, r.conf, None, 0.0,
                        mask_uv=r.mask_frame)
             for name, r in (("navcam_left", left), ("navcam_right", right))]
    est = TwoStageEstimator._estimate(T_stereo, 1.0, "navcam_stereo", views, info,
                                      info["cov_centre_world"], info["cov_axis_world"])
    est = refine_pair(est, *views, cam_l, cam_r, model.p_tube, model.geometry.length_m)
    T = np.eye(4)
    T[:3, :3] = turned_to(T_stereo[:3, :3], est.axis_world)
    T[:3, 3] = est.centre_world
    return T


def turned_to(R: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``R`` turned by the smallest rotation that takes its z axis onto ``axis`` (the
    tube's roll about its axis does not count in any of the pose metrics)."""
    z = R[:, 2]
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    v, c = np.cross(z, axis), float(z @ axis)
    if c < -1 + 1e-12:  # opposite: half a turn about any axis across z
        return np.column_stack([R[:, 0], -R[:, 1], -R[:, 2]])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return (np.eye(3) + vx + vx @ vx / (1 + c)) @ R



ENDS_APART = 0.5
"""A view's two ends' keypoints (the medians of each end's along its mask's principal
line) at least this share of the mask's length apart: the view tells the ends' order;
nearer together, it put both ends' keypoints on one end of the tube."""


def _ends_gap(view: ViewResult, z: np.ndarray) -> tuple[float, np.ndarray] | None:
    """(the seal end's keypoints less the closed end's along the view's mask line, as a
    share of the mask's length; the line's unit image direction), or None without an
    elongated mask or with a keypoint off the image."""
    line = None if view.mask_uv is None else _mask_line(view.mask_uv)
    if line is None or not np.isfinite(view.keypoints_uv).all():
        return None
    pt, dv = line
    t_mask = (np.asarray(view.mask_uv, float) - pt) @ dv
    t = (view.keypoints_uv - pt) @ dv
    gap = float(np.median(t[z > 0]) - np.median(t[z < 0]))
    return gap / max(float(t_mask.max() - t_mask.min()), 1e-9), dv


def _view_order(view: ViewResult, z: np.ndarray) -> np.ndarray | None:
    """The image direction (unit, 2D) from the view's closed end to its seal end, where
    its keypoints place the two ends apart along the mask (:data:`ENDS_APART`), else
    None (both ends' keypoints at one end of the mask, or no elongated mask)."""
    g = _ends_gap(view, z)
    if g is None or abs(g[0]) < ENDS_APART:
        return None
    return g[1] if g[0] > 0 else -g[1]


def _order_votes(centre: np.ndarray, axis: np.ndarray, views: tuple[ViewResult, ...],
                 cams: tuple[CameraModel, ...], z: np.ndarray) -> list[bool] | None:
    """For each view that tells the ends' order (:func:`_view_order`), whether ``axis``
    (closed -> seal) at ``centre`` points the other way in its image; None when the
    centre is behind a camera."""
    votes = []
    for view, cam in zip(views, cams, strict=True):
        order = _view_order(view, z)
        if order is None:
            continue
        uv, depth = cam.project(np.array([centre - 0.03 * axis, centre + 0.03 * axis]))
        if (depth <= 0).any():
            return None
        votes.append(float((uv[1] - uv[0]) @ order) < 0)
    return votes


def ends_ordered(est: TubeEstimate, left: ViewResult, right: ViewResult,
                 cam_l: CameraModel, cam_r: CameraModel,
                 p_tube: np.ndarray) -> TubeEstimate | None:
    """The NavCam pair's estimate turned end for end when the views that tell the ends'
    order (:func:`_view_order`) all say the other way round. Returns None (keep
    ``est``) where no view tells the order, the views disagree, or they agree with
    ``est``. The centre and the covariances stay."""
    votes = _order_votes(est.centre_world, est.axis_world, (left, right), (cam_l, cam_r),
                         np.asarray(p_tube, float)[:, 2])
    if not votes or not all(votes):
        return None
    extras = replace(TwoStageExtras.of(est), ends_turned=True)
    return TubeEstimate(est.centre_world, -est.axis_world, est.confidence, est.source, extras,
                        est.cov_centre, est.cov_axis)


LYING_MAX_TILT_DEG = 15.0
"""A NavCam estimate whose axis stands steeper than this is not a tube lying on the
ground. On development crops 100,560-100,579 (all seven scenarios, 392 pairs) the tubes'
axes lay within 14.1 deg of horizontal (99th percentile 11.5 deg), and of the refined
estimates steeper than 12 deg, 26 were more than 40 mm off or the wrong way round and 11
more had their axes a median 22 deg off (docs/closed_loop/lying_stereo.md)."""
LYING_MIN_CONF = 0.2
"""A keypoint is triangulated for :func:`lying_stereo` where both views are at least
this confident in it."""
LYING_MAX_MOVE_M = 0.2


def _tilt_deg(axis: np.ndarray) -> float:
    """The angle of ``axis`` to the horizontal plane, degrees, 0-90."""
    return float(np.degrees(np.arcsin(min(1.0, abs(float(axis[2]) /
                                                  float(np.linalg.norm(axis)))))))


def lying_stereo(est: TubeEstimate, left: ViewResult, right: ViewResult,
                 cam_l: CameraModel, cam_r: CameraModel,
                 p_tube: np.ndarray) -> TubeEstimate | None:
    """A NavCam estimate that stands steeper than a lying tube
    (:data:`LYING_MAX_TILT_DEG`) made again on the axis of a tube lying on the ground.

    On development crops such an estimate came from keypoints that lost one end (a
    rock, a neighbour, low sun) while the masks still held the tube's line: its axis
    was 14-88 deg off. The axis line is the two masks' (the planes of
    :func:`line_stereo`) where they meet in a line no steeper than the limit; where they
    do not (planes near parallel: a tube along the baseline), it is each view's mask
    line on the horizontal plane at the height of the keypoints both views are
    confident in (:data:`LYING_MIN_CONF`, triangulated), averaged over the two views.
    It points the way ``est`` points; those keypoints, each at its model height on the
    axis, place the centre along it. Returns None (keep ``est``) for an estimate no
    steeper than the limit, without two elongated masks, without a keypoint confident
    in both views, or for a move over :data:`LYING_MAX_MOVE_M`. The covariances stay
    the estimate's. The world's z is up (the rover's attitude is known)."""
    if _tilt_deg(est.axis_world) <= LYING_MAX_TILT_DEG:
        return None
    lines = _pair_mask_lines(left, right)
    if lines is None:
        return None
    z = np.asarray(p_tube, float)[:, 2]
    conf = np.minimum(left.keypoint_confidence, right.keypoint_confidence)
    use = (conf >= LYING_MIN_CONF) & np.isfinite(left.keypoints_uv).all(axis=1) & \
        np.isfinite(right.keypoints_uv).all(axis=1)
    if not use.any():
        return None
    X = triangulate(left.keypoints_uv[use], right.keypoints_uv[use], cam_l, cam_r)
    planes, angle = _pair_planes(lines, cam_l, cam_r)
    found = _intersect_planes(planes[0], planes[1], est.centre_world) \
        if angle >= LINE_STEREO_MIN_PLANE_ANGLE_DEG else None
    if found is None or _tilt_deg(found[1]) > LYING_MAX_TILT_DEG:
        z_ref = float(X[:, 2].mean())
        flat = [mask_estimate(v.mask_uv, cam.K, cam.T_world_cam, z_ref)
                for v, cam in ((left, cam_l), (right, cam_r))]
        if any(f is None for f in flat):
            return None
        (p0, a0), (p1, a1) = flat
        d = a0 + (a1 if float(a0 @ a1) >= 0 else -a1)
        found = (0.5 * (p0 + p1), d / np.linalg.norm(d))
    x0, d = found
    axis = d if float(d @ est.axis_world) >= 0 else -d
    centre = x0 + float(np.median((X - x0) @ axis - z[use])) * axis
    return _remade(est, centre, axis, "lying_stereo", angle, LYING_MAX_MOVE_M)


ENDS_APART_MAX_MOVE_M = 0.2
MASK_ALONG_SHORT_M = 0.010
"""The masks' extent along their 3D line (1st to 99th percentile of both masks' pixels)
more than this short of the tube's length: one end is hidden. Whole tubes' masks
measured -5 to +11 mm against the length (5th-95th percentile, 40 low-sun pairs of
development crops 100,560-100,579; the silhouette's rim reaches past the ends)."""
MASK_ALONG_OVER_M = 0.020
"""The masks' extent more than this over the tube's length: they hold something else (a
neighbour, a shadow), and :func:`ends_apart_stereo` is not taken."""


def ends_apart_stereo(est: TubeEstimate, left: ViewResult, right: ViewResult,
                      cam_l: CameraModel, cam_r: CameraModel, p_tube: np.ndarray,
                      length_m: float) -> TubeEstimate | None:
    """A NavCam stereo estimate made again from the masks where one view's keypoints put
    both ends of the tube together.

    With one view's keypoints of both ends on one end of the tube (in low sun, or a
    dusty end: development crops 100,560-100,579), the keypoint stereo pose has no axis:
    it came out 80-170 mm and 95-120 deg off, while the two masks' line passed within
    0.5-5 mm and 0.2-5 deg of the tube's. Here the axis line is the masks' (as in
    :func:`line_stereo`), pointing the way the views that tell the ends' order say
    (:func:`_view_order`; with none, the way ``est`` points); the centre is the masks'
    midpoint along the line where they are the tube's length, else half a length in
    from the end of the masks whose keypoints are the more confident. Returns None (keep
    ``est``) where both views' ends are apart, without two elongated masks or with their
    planes near parallel, where the views disagree on the order, where the masks are
    longer than the tube (:data:`MASK_ALONG_OVER_M`), or for a move over
    :data:`ENDS_APART_MAX_MOVE_M`. The covariances stay the estimate's."""
    z = np.asarray(p_tube, float)[:, 2]
    gaps = [_ends_gap(v, z) for v in (left, right)]
    if any(g is None for g in gaps) or all(abs(g[0]) >= ENDS_APART for g in gaps):
        return None
    lines = _pair_mask_lines(left, right)
    if lines is None:
        return None
    cams = (cam_l, cam_r)
    planes, angle = _pair_planes(lines, cam_l, cam_r)
    if angle < LINE_STEREO_MIN_PLANE_ANGLE_DEG:
        return None
    found = _intersect_planes(planes[0], planes[1], est.centre_world)
    if found is None:
        return None
    x0, d = found
    axis = d if float(d @ est.axis_world) >= 0 else -d
    votes = _order_votes(x0, axis, (left, right), cams, z)
    if votes is None or (votes and len(set(votes)) > 1):
        return None
    if votes and votes[0]:
        axis = -axis
    s = np.concatenate([_along_line(cam, v.mask_uv, x0, axis)
                        for v, cam in ((left, cam_l), (right, cam_r))])
    s_lo, s_hi = (float(q) for q in np.percentile(s, (1, 99)))
    if s_hi - s_lo > length_m + MASK_ALONG_OVER_M:
        return None
    if s_hi - s_lo >= length_m - MASK_ALONG_SHORT_M:
        s_c = (s_lo + s_hi) / 2
    else:
        mean = np.mean([left.keypoint_confidence, right.keypoint_confidence], axis=0)
        seal_seen = float(mean[z > 0].mean()) >= float(mean[z < 0].mean())
        s_c = s_hi - length_m / 2 if seal_seen else s_lo + length_m / 2
    centre = x0 + s_c * axis
    return _remade(est, centre, axis, "ends_apart_stereo", angle, ENDS_APART_MAX_MOVE_M)


MASK_LINE_SIGMA_PX = 1.0
"""Precision of a mask's principal line across the tube (frame pixels)."""
MASK_LINE_YAW_SIGMA_DEG = 0.5
MASK_ALONG_SIGMA_M = 0.015
"""A mask centroid's precision along the tube (a buried or hidden end shifts it)."""
NO_PNP_TILT_SIGMA_DEG = 8.0
NO_PNP_DEPTH_SIGMA_M = 0.03
PRIOR_HEIGHT_GAP_M = 0.15
"""A top-down view's PnP centre this far above or below the prior's (the NavCam
estimate's, off by at most about 12 cm on an occluded tube on development seeds) has
the keypoints' scale wrong: a dusty tube's PnP once put it 29 cm under the ground."""
MASK_FULL_TOL_M = 0.010
"""A mask whose length along its line is within this of the tube's shows both ends; one
shorter shows one end (the other under dust, a neighbour or a rock, or beyond the
image); one longer holds something else, and its ends say nothing."""
MASK_MIN_EXTENT = 0.25
"""A mask shorter than this fraction of the tube's length gives no end to trust."""
MASK_ENDS_SIGMA_M = 0.002
"""Precision along the axis of the midpoint of a mask that shows both ends (development
seeds 100,000-100,015: 1.1 mm median, 2.2 mm p90 error over 109 masks, against the PnP
centre's 1.2 and 3.6 mm on the same masks)."""
MASK_END_SIGMA_M = 0.004
"""Precision along the axis of a centre placed half a tube's length from a mask's one
true end (the same seeds: 0.1-6 mm, most under 2 mm, where the end was known)."""


@dataclass(frozen=True)
class MaskEnds:
    """What a mask's ends said along the tube (:func:`mask_along`).

    Attributes:
        extent_mm: the mask's length along the axis on the tube's plane.
        ends: 2 (the mask is the tube's length: both ends seen) or 1 (shorter: one hidden).
        hidden: with one end hidden, which (-1: before the mask's low end along the axis,
            1: past its high end, 0: the pair could not tell, or both ends seen).
    """

    extent_mm: float
    ends: int
    hidden: int = 0


def mask_along(mask_uv: np.ndarray, camera: CameraModel, plane_z: float,
               centroid: np.ndarray, axis_h: np.ndarray, tube: TubeGeometry, tilt_rad: float,
               pair: MovedPair | None = None, ground_z: float | None = None
               ) -> tuple[float, float, MaskEnds] | None:
    """The tube's centre along its axis from the ends of its mask and the tube's length.

    The mask's pixels, back-projected onto the plane z = ``plane_z``, span [lo, hi]
    along ``axis_h`` (from ``centroid``). When that span is the tube's length (its
    horizontal length at ``tilt_rad``, within :data:`MASK_FULL_TOL_M`) both ends are
    seen and the centre is its midpoint. When it is shorter, one end is hidden (dust
    lies on a dusty tube's body and leaves an end clean; the predicted mask stops where
    the dust begins), and the centre lies half a length from the one true end. The wrist
    ``pair`` tells which end that is (:func:`hidden_side`, with the ground's height
    ``ground_z``); without it, or where it cannot tell, the centre is the span's
    midpoint with the spread of the two choices (half the missing length), so a look
    that cannot tell the ends apart says so. The NavCam estimate cannot break the tie:
    its keypoints see the same short tube, and on development seeds it lay on the
    visible part's middle as well. (The centroid of such a mask lies a median 30 mm off
    along the axis, and a dusty tube's PnP centre 24 mm.)

    Returns (offset from ``centroid`` along ``axis_h``, its sigma, :class:`MaskEnds`), or
    None when the mask is longer than the tube, shorter than :data:`MASK_MIN_EXTENT` of
    it, or its pixels miss the plane.
    """
    uv = np.asarray(mask_uv, float)
    rays = (camera.T_world_cam[:3, :3] @ (np.linalg.inv(camera.K) @
                                           np.c_[uv, np.ones(len(uv))].T)).T
    c = camera.centre_world
    if np.any(np.abs(rays[:, 2]) < 1e-6):
        return None
    t = (plane_z - c[2]) / rays[:, 2]
    if np.any(t <= 0):
        return None
    s = (c + t[:, None] * rays - centroid) @ axis_h
    lo, hi = float(s.min()), float(s.max())
    extent, length = hi - lo, tube.length_m * float(np.cos(tilt_rad))
    extent_mm = round(extent * 1000, 1)
    if extent > length + MASK_FULL_TOL_M or extent < MASK_MIN_EXTENT * length:
        return None
    if extent >= length - MASK_FULL_TOL_M:
        return 0.5 * (lo + hi), MASK_ENDS_SIGMA_M, MaskEnds(extent_mm, 2)
    missing = length - extent
    side = 0
    if pair is not None and ground_z is not None:
        side = hidden_side(pair, camera, (centroid + lo * axis_h, centroid + hi * axis_h),
                           axis_h, missing, ground_z, tube.outer_diameter_m / 2)
    record = MaskEnds(extent_mm, 1, side)
    if side < 0:  # the rest lies before lo: hi is the true end
        return hi - length / 2, MASK_END_SIGMA_M, record
    if side > 0:
        return lo + length / 2, MASK_END_SIGMA_M, record
    return 0.5 * (lo + hi), float(np.hypot(missing / 2, MASK_END_SIGMA_M)), record


def line_estimate(view: ViewResult, camera: CameraModel, prior: TubeEstimate,
                  pnp: TubeEstimate | None = None, depth: PairDepth | None = None,
                  tube: TubeGeometry | None = None, pair: MovedPair | None = None
                  ) -> TubeEstimate | None:
    """A top-down view's estimate from the predicted mask's principal line.

    The line through the mask's centroid along its principal direction is
    back-projected onto the horizontal plane at the tube's height: the pair's
    ``depth``; else, with the wrist ``pair``, the ground's height around the mask plus
    the ``tube``'s radius (:func:`pair_ground`); else the PnP pose's, else ``prior``'s.
    That gives the position across the axis and the yaw. Along the axis, with the
    ``tube``'s model, the mask's ends place the centre (:func:`mask_along`); otherwise
    the PnP centre is kept (the mask's centroid without one). The tilt is the PnP
    pose's (horizontal without one). The covariance follows: tight across the line
    (:data:`MASK_LINE_SIGMA_PX`) and in yaw, the ends' or the PnP pose's along the axis,
    the height's source along the viewing ray (:data:`GROUND_SIGMA_M`; the PnP pose's
    or :data:`NO_PNP_DEPTH_SIGMA_M`), the PnP tilt's (or :data:`NO_PNP_TILT_SIGMA_DEG`).

    With ``depth``, the uncertainty along the ray is the pair's, and the tilt is the
    slope of the pair's pieces (``depth.axis_world``), with its uncertainty: on
    development seeds the PnP tilt was off by a median 3.4 deg (p90 11 deg), the
    pieces' slope by 0.5 deg (p90 2.4 deg).

    Returns None when the mask is not elongated or its line misses the plane.
    """
    ground_z = None
    if pair is not None and tube is not None:
        ground_z = pair_ground(pair, camera, view)
        if ground_z is not None and abs(ground_z + tube.outer_diameter_m / 2 -
                                        float(prior.centre_world[2])) > PRIOR_HEIGHT_GAP_M:
            ground_z = None  # no ground a tube near the prior lies on
    if depth is not None:
        z_ref = float(depth.centre_world[2])
    elif ground_z is not None:
        z_ref = ground_z + tube.outer_diameter_m / 2
    else:
        z_ref = float((pnp or prior).centre_world[2])
    est = mask_estimate(view.mask_uv, camera.K, camera.T_world_cam, z_ref)
    if est is None:
        return None
    centroid, axis_h = est
    across = np.array([-axis_h[1], axis_h[0], 0.0])
    ray = centroid - camera.centre_world
    dist = float(np.linalg.norm(ray))
    ray /= dist
    fx = float(camera.K[0, 0])
    if pnp is not None:
        if float(np.dot(axis_h, pnp.axis_world)) < 0:
            axis_h = -axis_h  # the seal end as the keypoints say
        centre = centroid + float(np.dot(pnp.centre_world - centroid, axis_h)) * axis_h
        cov_p = pnp.cov_centre if pnp.cov_centre is not None else np.eye(3) * 1e-4
        sigma_along = float(np.sqrt(max(axis_h @ cov_p @ axis_h, 0.0)))
        sigma_depth = float(np.sqrt(max(cov_p[2, 2], 0.0))) / max(abs(ray[2]), 0.2)
        tilt = float(np.arcsin(np.clip(pnp.axis_world[2], -1.0, 1.0)))
        sigma_tilt = pnp.sigma_axis_deg if pnp.sigma_axis_deg is not None else \
            NO_PNP_TILT_SIGMA_DEG
        source = pnp.source
        extras = replace(TwoStageExtras.of(pnp), refined="mask_line",
                         pnp_centre_world=pnp.centre_world)
        confidence = pnp.confidence
    else:
        centre = centroid
        sigma_along, sigma_depth = MASK_ALONG_SIGMA_M, NO_PNP_DEPTH_SIGMA_M
        tilt, sigma_tilt = 0.0, NO_PNP_TILT_SIGMA_DEG
        source, extras = str(Source(view.camera, Method.MASK)), TwoStageExtras((view,))
        confidence = 0.05 * view.detection.score
    if depth is not None:
        sigma_depth = depth.sigma_m * dist / depth.depth_m  # along the ray, not the axis
        extras = replace(extras, pair_depth=depth)
        slope = depth.axis_world if float(np.dot(depth.axis_world[:2], axis_h[:2])) >= 0 \
            else -depth.axis_world
        tilt, sigma_tilt = float(np.arcsin(np.clip(slope[2], -1.0, 1.0))), depth.sigma_tilt_deg
    elif ground_z is not None:
        sigma_depth = GROUND_SIGMA_M / max(abs(ray[2]), 0.2)
        extras = replace(extras, pair_ground_z=round(ground_z, 5))
    if tube is not None:
        along = mask_along(view.mask_uv, camera, z_ref, centroid, axis_h, tube, tilt, pair,
                           ground_z)
        if along is not None:
            centre = centroid + along[0] * axis_h
            sigma_along = along[1]
            extras = replace(extras, mask_ends=along[2])
    A = np.column_stack([across, axis_h, ray])
    sig = np.array([MASK_LINE_SIGMA_PX * dist / fx, sigma_along, sigma_depth])
    cov_c = A @ np.diag(sig**2) @ A.T
    axis = np.cos(tilt) * axis_h + np.sin(tilt) * np.array([0.0, 0.0, 1.0])
    up = np.cross(axis, across)  # across the axis, in the vertical plane through it
    cov_a = np.radians(MASK_LINE_YAW_SIGMA_DEG) ** 2 * np.outer(across, across) + \
        np.radians(sigma_tilt) ** 2 * np.outer(up, up)
    return TubeEstimate(centre, axis, confidence, source, extras, cov_c, cov_a)


# -- the wrist pair: a mask's depth from the ground look's two frames -------------------
PAIR_SEGMENTS = 3
"""A wrist mask is matched in the pair as this many pieces along its length (a tilted
tube's ends lie at different depths: one disparity for the whole mask fits it poorly)."""
PAIR_MIN_NCC = 0.95
"""A piece matched with a lower correlation gives no depth; a mask needs two pieces
that match. (Right matches on development seeds 100,000-100,007 peaked at 0.98-0.99,
wrong ones at 0.25-0.85.)"""
PAIR_AXIS_BEYOND_M = 0.003
"""How far beyond the matched depth, along the ray, the tube's axis lies. The match
holds the tube's top and its outline, so less than a radius (8 mm): on development
seeds 100,000-100,007 a push by one radius left the centre 4.9 mm deep (47 masks; 1.0 mm
spread)."""
PAIR_DISPARITY_SIGMA_PX = 0.25
"""One-sigma disparity of a matched piece (sub-pixel correlation peak): about 1.4 mm
of depth at 0.35 m, against the 1.0 mm spread measured there."""


@dataclass(frozen=True)
class PairDepth:
    """A wrist detection's depth from the pair (:func:`pair_depth`).

    Attributes:
        centre_world: (3,) the tube's axis under the mask's centroid.
        depth_m: its depth along the first camera's optical axis.
        sigma_m: the one-sigma uncertainty of that depth.
        disparity_px: the pieces' mean disparity; ncc: their poorest correlation;
        pieces: how many pieces matched.
        axis_world: (3,) unit direction of the line through the pieces' points (either
            sign): the tube's tilt.
        sigma_tilt_deg: the one-sigma uncertainty of that tilt (the pieces' depth
            uncertainty over their spread along the tube).
    """

    centre_world: np.ndarray
    depth_m: float
    sigma_m: float
    disparity_px: float
    ncc: float
    pieces: int
    axis_world: np.ndarray
    sigma_tilt_deg: float

    def to_json(self) -> dict:
        tilt = np.degrees(np.arcsin(np.clip(abs(self.axis_world[2]), 0.0, 1.0)))
        return {"depth_m": round(self.depth_m, 5), "sigma_mm": round(self.sigma_m * 1000, 2),
                "disparity_px": round(self.disparity_px, 2), "ncc": round(self.ncc, 3),
                "pieces": self.pieces, "tilt_deg": round(float(tilt), 2),
                "sigma_tilt_deg": round(self.sigma_tilt_deg, 2)}


def _wrist_pair(observation: Observation) -> MovedPair | None:
    """The observation's wrist pair (``wrist`` and a side frame), rectified; None without
    one or when the two are not side by side."""
    frames = observation.frames
    side = next((frames[c] for c in SIDE_FRAMES if c in frames), None)
    if side is None or "wrist" not in frames:
        return None
    try:
        return rectify_moved_pair(frames["wrist"], side)
    except NotRectifiedError:
        return None


def pair_depth(pair: MovedPair, camera: CameraModel, view: ViewResult) -> PairDepth | None:
    """The depth of a wrist detection's tube from the wrist pair, needing no keypoints and
    no tube length.

    The mask, mapped into the rectified first image, is cut into
    :data:`PAIR_SEGMENTS` pieces along its principal direction; each is searched for
    along the same rows of the second image (:func:`match_along_rows`, over the wrist
    pair's depth range :data:`WRIST_RANGE_M`). The pieces that match
    (:data:`PAIR_MIN_NCC`) become points on the axis (:data:`PAIR_AXIS_BEYOND_M`), and a
    line through them gives the point under the mask's centroid, and the tube's tilt.
    None with fewer than two such pieces.
    """
    uv = pair.to_rectified(camera, view.mask_uv)
    f, b = pair.focal_px, pair.baseline_m
    c = uv.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((uv - c).T))
    s = (uv - c) @ vecs[:, -1]
    edges = np.quantile(s, np.linspace(0.0, 1.0, PAIR_SEGMENTS + 1))
    R = camera.T_world_cam[:3, :3]
    points, at, found = [], [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (s >= lo) & (s <= hi)
        piece = uv[sel]
        if len(piece) < MIN_MASK_POINTS:
            continue
        m = _match_in_pair(pair, piece)
        if m is None or m[1] < PAIR_MIN_NCC:
            continue
        p = _pair_point(pair, camera, piece, m[0])
        ray = p - camera.centre_world
        points.append(p + PAIR_AXIS_BEYOND_M * ray / np.linalg.norm(ray))
        at.append(float(s[sel].mean()))
        found.append(m)
    if len(points) < 2:
        return None
    points = np.array(points)
    coef, *_ = np.linalg.lstsq(np.column_stack([np.ones(len(at)), at]), points, rcond=None)
    centre = coef[0]  # the line at the mask's centroid
    direction = coef[1] / np.linalg.norm(coef[1])
    z = float((R.T @ (centre - camera.T_world_cam[:3, 3]))[2])
    sigma = float(z * z / (f * b) * PAIR_DISPARITY_SIGMA_PX)
    along = (points - centre) @ direction
    spread = max(float(np.sqrt(np.sum((along - along.mean()) ** 2))), 1e-3)  # never 0
    sigma_tilt = float(np.degrees(sigma / spread))
    d = np.array([m[0] for m in found])
    return PairDepth(centre, z, sigma, float(d.mean()), float(min(m[1] for m in found)),
                     len(found), direction, sigma_tilt)


def _pair_point(pair: MovedPair, camera: CameraModel, piece_rect: np.ndarray,
                disparity_px: float) -> np.ndarray:
    """The world point of a piece of the rectified first image matched at ``disparity_px``
    (its pixels' mean, at the depth the disparity gives)."""
    P = pair.P1
    z = pair.focal_px * pair.baseline_m / disparity_px
    u, v = piece_rect.mean(axis=0)
    p_rect = np.array([(u - P[0, 2]) / P[0, 0] * z, (v - P[1, 2]) / P[1, 1] * z, z])
    return camera.T_world_cam[:3, :3] @ pair.to_first_camera(p_rect[None])[0] + \
        camera.T_world_cam[:3, 3]


def _match_in_pair(pair: MovedPair, piece_rect: np.ndarray, dilate_px: int = 1
                   ) -> tuple[float, float] | None:
    """:func:`match_along_rows` of a piece of the rectified first image (its pixels, in
    their bounding box) over the wrist's depth range :data:`WRIST_RANGE_M`."""
    f, b = pair.focal_px, pair.baseline_m
    return match_along_rows(pair.rgb[0], pair.rgb[1],
                            (*piece_rect.min(axis=0), *piece_rect.max(axis=0)), piece_rect, 1,
                            (f * b / WRIST_RANGE_M[1], f * b / WRIST_RANGE_M[0]),
                            dilate_px=dilate_px)


def _pair_height(pair: MovedPair, camera: CameraModel, piece_rect: np.ndarray,
                 min_ncc: float) -> float | None:
    """The world height of a piece of the rectified first image, matched in the pair over
    the wrist's depth range; None where it does not match with ``min_ncc``."""
    if len(piece_rect) < MIN_MASK_POINTS:
        return None
    m = _match_in_pair(pair, piece_rect, dilate_px=0)
    if m is None or m[1] < min_ncc:
        return None
    return float(_pair_point(pair, camera, piece_rect, m[0])[2])


GROUND_RING_PX = (6, 20)
"""The ring of ground around a wrist mask that :func:`pair_ground` matches: from this
many pixels off the mask to this many (clear of the tube's outline and its neighbours')."""
GROUND_MIN_NCC = 0.90
GROUND_AGREE_M = 0.020
"""The quarters of :func:`pair_ground`'s ring that match must lie within this of each
other. On one side of a tube the ring can match well at a depth that is no ground's
(100-320 mm under the tube in two occluded report-seed episodes, 1,000,250 and
1,000,274, whose grasps it spoilt; likely the arm's shadow, which moves with the camera
between the pair's two frames, or an edge a rock hides in one frame). On
development seeds 100,000-100,015 the matched quarters spanned a median 4.1 mm (p90
11.4 mm): 121 of 126 rings kept, and the 5 refused had their median within 4 mm."""
GROUND_SIGMA_M = 0.0025
"""One-sigma precision of a tube's height read from the ground around it: on
development seeds 100,000-100,015 the ground's height plus the tube's radius lay a
median 1.2 mm from the true centre's (p90 3.4 mm, at most 6.4 mm, 136 of 141 masks);
a wrist PnP's height there was off by a median 3.9 mm, p90 18 mm."""


def pair_ground(pair: MovedPair, camera: CameraModel, view: ViewResult) -> float | None:
    """The height of the ground around a wrist detection, from the wrist pair.

    A ring of pixels around the mask (:data:`GROUND_RING_PX`), mapped into the rectified
    first image, is cut into four (either side of the mask's line, either half along
    it); each is searched for along the same rows of the second image. The median height
    of the quarters that match (:data:`GROUND_MIN_NCC`; two needed, all within
    :data:`GROUND_AGREE_M` of each other) is the ground's: a tube lies on it, so its axis
    is a radius higher. It holds where the tube's own pieces do not match (a low sun's
    glare, dust; :func:`pair_depth` needs two), and it rests neither on the keypoints'
    scale nor on the NavCam estimate. None otherwise.
    """
    uv = pair.to_rectified(camera, view.mask_uv)
    H, W = pair.rgb[0].shape[:2]
    px = np.rint(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    if inside.sum() < MIN_MASK_POINTS:
        return None
    mask = np.zeros((H, W), np.uint8)
    mask[px[inside, 1], px[inside, 0]] = 1
    near, far = (cv2.dilate(mask, np.ones((2 * r + 1,) * 2, np.uint8)) for r in GROUND_RING_PX)
    ys, xs = np.nonzero(far & (1 - near))
    ring = np.column_stack([xs, ys]).astype(float)
    c = uv.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((uv - c).T))
    along, across = (ring - c) @ vecs[:, -1], (ring - c) @ vecs[:, 0]
    heights = [h for side in (-1, 1) for half in (-1, 1)
               if (h := _pair_height(pair, camera, ring[(np.sign(across) == side) &
                                                        (np.sign(along) == half)],
                                     GROUND_MIN_NCC)) is not None]
    if len(heights) < 2 or max(heights) - min(heights) > GROUND_AGREE_M:
        return None
    return float(np.median(heights))


HIDDEN_STRIP_M = (0.003, 0.8, 0.005)
"""The strip :func:`hidden_side` matches beyond each end of a short mask: from 3 mm past
the end over 0.8 of the missing length, 5 mm either side of the line."""


def hidden_side(pair: MovedPair, camera: CameraModel, ends: tuple[np.ndarray, np.ndarray],
                axis_h: np.ndarray, missing_m: float, ground_z: float,
                radius_m: float) -> int:
    """Which end of a mask shorter than its tube hides the rest: -1 (before ``ends[0]``),
    +1 (beyond ``ends[1]``), or 0 when the pair cannot tell.

    The pair matches a strip along the tube's line beyond each end
    (:data:`HIDDEN_STRIP_M`). Dust on a tube hides its colours, not its shape: the
    strip over the hidden part stands the tube's diameter over the ground, the one past
    a true end lies on it. A side stands when its height is a radius or more over
    ``ground_z``; the hidden side is the one that stands while the other does not, or,
    when neither stands, the one that did not match (beyond the image, or another tube
    over it) while the other lies on the ground. On development seeds 100,000-100,015
    every dusty mask's hidden strip stood 17-20 mm over the ground and the other within
    6 mm of it (18 masks).
    """
    start, frac, half_w = HIDDEN_STRIP_M
    across = np.array([-axis_h[1], axis_h[0], 0.0])
    a = np.arange(start, start + frac * missing_m, 0.0005)
    b = np.arange(-half_w, half_w + 1e-9, 0.0005)
    A, B = (g.reshape(-1, 1) for g in np.meshgrid(a, b))
    kinds = []
    for sign, end in zip((-1, 1), ends, strict=True):
        pts = end + sign * A * axis_h + B * across
        uv, z = camera.project(pts)
        if not np.all(z > 0):
            kinds.append(None)
            continue
        h = _pair_height(pair, camera, pair.to_rectified(camera, uv), GROUND_MIN_NCC)
        kinds.append(None if h is None else h - ground_z >= radius_m)
    if kinds[0] is True and kinds[1] is not True:
        return -1
    if kinds[1] is True and kinds[0] is not True:
        return 1
    if kinds == [None, False]:
        return -1
    if kinds == [False, None]:
        return 1
    return 0


def at_depth(est: TubeEstimate, camera: CameraModel, depth: PairDepth) -> TubeEstimate:
    """A monocular estimate moved along its camera ray to the depth of ``depth``'s centre
    (its direction from the camera is what the image says; its range is not)."""
    T_cam_world = np.linalg.inv(camera.T_world_cam)
    z_new = float((T_cam_world[:3, :3] @ depth.centre_world + T_cam_world[:3, 3])[2])
    p = T_cam_world[:3, :3] @ est.centre_world + T_cam_world[:3, 3]
    if p[2] <= 1e-6:
        return est
    p = p * (z_new / p[2])
    centre = camera.T_world_cam[:3, :3] @ p + camera.T_world_cam[:3, 3]
    extras = replace(TwoStageExtras.of(est), unscaled_centre_world=est.centre_world)
    return TubeEstimate(centre, est.axis_world, est.confidence, est.source, extras,
                        est.cov_centre, est.cov_axis)


def _elongated_pca(mask_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centroid and principal directions (columns, minor first) of mask pixels, or None
    when the mask is not elongated (major variance under 4x the minor)."""
    c = mask_uv.mean(axis=0)
    w, vecs = np.linalg.eigh(np.cov((mask_uv - c).T))
    return None if w[-1] < 4 * max(w[0], 1e-9) else (c, vecs)


def _drop_duplicates(estimates: list[TubeEstimate], radius_m: float = 0.05) -> list[TubeEstimate]:
    """One estimate per tube: a monocular NavCam estimate near a more confident one goes."""
    kept: list[TubeEstimate] = []
    for e in sorted(estimates, key=lambda e: (Source.parse(e.source).method is not Method.STEREO,
                                           -e.confidence)):
        if all(np.linalg.norm(e.centre_world - k.centre_world) > radius_m for k in kept):
            kept.append(e)
    return kept


# -- anchors: a detection's depth without keypoints ------------------------------------
def match_along_rows(src_rgb: np.ndarray, dst_rgb: np.ndarray, box_xyxy, mask_uv: np.ndarray,
                     sign: int, disparity_range: tuple[float, float], *,
                     dilate_px: int = 1) -> tuple[float, float] | None:
    """Disparity of a detection in a rectified pair: its mask searched along the same rows.

    The source image's pixels under the mask (dilated ``dilate_px`` to take in the
    outline) are the template of a masked normalised cross-correlation along the very
    same rows of ``dst_rgb`` (a row offset would trade against the disparity for an
    oblique tube), over ``disparity_range``; the peak is refined to sub-pixel by a
    parabola.

    Args:
        src_rgb / dst_rgb: (H, W, 3) images of the rectified pair.
        box_xyxy: the detection's box in ``src_rgb`` (frame pixels).
        mask_uv: (M, 2) the tube's mask pixels in ``src_rgb``.
        sign: +1 when ``src`` is the left camera (the match lies at u - d), -1 for the right.
        disparity_range: (min, max) pixels.

    Returns:
        (disparity px, peak correlation in [-1, 1]), or None when the search strip does not
        fit in the image or the mask is empty.
    """
    H, W = src_rgb.shape[:2]
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    tx0, ty0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
    tx1, ty1 = min(int(np.ceil(x1)) + 1, W), min(int(np.ceil(y1)) + 1, H)
    if tx1 - tx0 < 2 or ty1 - ty0 < 2:
        return None
    uv = np.rint(np.asarray(mask_uv, float)).astype(int)
    ok = (uv[:, 0] >= tx0) & (uv[:, 0] < tx1) & (uv[:, 1] >= ty0) & (uv[:, 1] < ty1)
    if ok.sum() < 4:
        return None
    mask = np.zeros((ty1 - ty0, tx1 - tx0), np.uint8)
    mask[uv[ok, 1] - ty0, uv[ok, 0] - tx0] = 1
    if dilate_px > 0:
        mask = cv2.dilate(mask, np.ones((2 * dilate_px + 1,) * 2, np.uint8))
    d_lo, d_hi = int(np.floor(disparity_range[0])), int(np.ceil(disparity_range[1]))
    if sign > 0:
        sx0, sx1 = max(tx0 - d_hi, 0), min(tx1 - d_lo, W)
    else:
        sx0, sx1 = max(tx0 + d_lo, 0), min(tx1 + d_hi, W)
    if sx1 - sx0 < tx1 - tx0 + 2:
        return None
    templ = src_rgb[ty0:ty1, tx0:tx1].astype(np.float32)
    strip = dst_rgb[ty0:ty1, sx0:sx1].astype(np.float32)
    m = np.repeat(mask[:, :, None], templ.shape[2], axis=2).astype(np.float32)
    r = cv2.matchTemplate(strip, templ, cv2.TM_CCOEFF_NORMED, mask=m)[0]
    r = np.nan_to_num(r, nan=-1.0, posinf=-1.0, neginf=-1.0)
    i = int(np.argmax(r))
    dx = 0.0
    if 0 < i < len(r) - 1:
        den = r[i - 1] - 2 * r[i] + r[i + 1]
        if den < 0:
            dx = float(np.clip(0.5 * (r[i - 1] - r[i + 1]) / den, -0.5, 0.5))
    disparity = sign * (tx0 - (sx0 + i + dx))
    if disparity <= 0:
        return None
    return float(disparity), float(r[i])


def size_depth(mask_uv: np.ndarray, fx: float, diameter_m: float) -> float | None:
    """Depth at which a tube of ``diameter_m`` is as wide as its mask.

    The width is read across the mask's principal direction: the 90th percentile of
    the distances to the principal line is 0.45 of the width of a uniform strip. Holds
    for any tube orientation (a cylinder's outline is its diameter wide), not for a
    mask that is not elongated.
    """
    uv = np.asarray(mask_uv, float)
    if len(uv) < MIN_MASK_POINTS:
        return None
    pca = _elongated_pca(uv)
    if pca is None:
        return None
    c, vecs = pca
    width = float(np.percentile(np.abs((uv - c) @ vecs[:, 0]), 90)) / 0.45
    return fx * diameter_m / width if width > 0.5 else None


def ray_point(camera: CameraModel, uv: np.ndarray, depth_m: float,
              push_m: float = 0.0) -> np.ndarray:
    """World point on the ray through pixel ``uv`` at ``depth_m`` along the optical
    axis, moved ``push_m`` further along the ray."""
    ray = np.linalg.solve(camera.K, np.array([uv[0], uv[1], 1.0]))
    p_cam = ray * depth_m + push_m * ray / np.linalg.norm(ray)
    return camera.T_world_cam[:3, :3] @ p_cam + camera.T_world_cam[:3, 3]


def _best_anchor(anchors: dict[tuple[str, int], Anchor],
                 keys: list[tuple[str, int]]) -> Anchor | None:
    """Of a tube's views' anchors: a disparity one before a size one, best correlation first."""
    found = [anchors[k] for k in keys if k in anchors]
    return max(found, key=lambda a: (a.method == "disparity", a.ncc), default=None)


def _recentred(est: TubeEstimate, anchor: Anchor | None) -> TubeEstimate:
    """``est`` moved onto ``anchor`` (with the anchor's mask axis where it has one) when
    they are more than :data:`RECENTRE_M` apart; the move is noted in ``extras``, and the
    estimate takes the anchor's uncertainty."""
    if anchor is None or np.linalg.norm(est.centre_world - anchor.centre_world) <= RECENTRE_M:
        return est
    axis = est.axis_world if anchor.axis_world is None else anchor.axis_world
    cov_axis = est.cov_axis if anchor.axis_world is None else \
        axis_covariance(axis, np.radians(MASK_AXIS_SIGMA_DEG))
    extras = replace(TwoStageExtras.of(est), anchor=anchor, centre_before_anchor=est.centre_world)
    return TubeEstimate(anchor.centre_world, axis, est.confidence, est.source, extras,
                        anchor.cov_centre, cov_axis)


def _anchor_estimate(anchor: Anchor, name: str, camera: CameraModel,
                     view: ViewResult) -> TubeEstimate:
    """An estimate from an anchor alone (no pose), named ``<camera>_anchor``; its low
    confidence (lower still for a size depth, the coarser) ranks it after the PnP-based
    ones."""
    axis = anchor.axis_world
    if axis is None:  # not elongated: seen end-on, along the horizontal viewing direction
        axis = anchor.centre_world - camera.centre_world
        axis[2] = 0.0
        if np.linalg.norm(axis) < 1e-9:
            axis = np.array([1.0, 0.0, 0.0])
    scale = 0.05 if anchor.method == "disparity" else 0.02
    sigma_axis = MASK_AXIS_SIGMA_DEG if anchor.axis_world is not None else 45.0
    return TubeEstimate(anchor.centre_world, axis, scale * view.detection.score,
                        str(Source(name, Method.ANCHOR)),
                        TwoStageExtras((view,), anchor=anchor),
                        anchor.cov_centre, axis_covariance(axis, np.radians(sigma_axis)))
