"""The two-stage estimator: detector -> full-resolution crops -> keypoint U-Net -> PnP / stereo.

It looks at camera frames and camera models only (an :class:`Observation`),
never at the simulator. Per frame: the detector runs on the letterboxed frame,
every detection is cut from the full-resolution frame into a stage-2 crop, the
U-Net's keypoints are decoded and PnP + RANSAC gives the pose in that camera.
With both NavCams in the observation, detections are matched between the
rectified views (same rows, positive disparity, similar size) and each matched
pair is solved jointly by stereo; an unmatched detection keeps its PnP pose.

Every tube becomes one :class:`TubeEstimate` in the world frame with the
detections, keypoints and poses behind it in ``extras``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.crops import make_crop
from perception.detector import SCORE_THRESHOLD, Detection, TubeDetector
from perception.estimate import Observation, TubeEstimate
from perception.keypoints import KeypointModel
from perception.pose import solve_pnp, solve_stereo

NAVCAMS = ("navcam_left", "navcam_right")
STEREO_MAX_DY_PX = 16.0
STEREO_MAX_SIZE_RATIO = 1.6
CONFIDENCE_REPROJ_PX = 4.0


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
    constrained at 1.5-2.5 m)."""
    return 1 if source in NAVCAMS else 0


@dataclass(frozen=True)
class TwoStageConfig:
    """Settings of the two-stage estimator (plain data: scenario files and CLIs fill it).

    Attributes:
        detector_weights / keypoint_weights: checkpoints ('' = the shipped ones).
        detector_threshold: minimum detection score.
        stereo: fuse the NavCam pair by stereo where a detection matches in both views.
        min_pose_confidence: estimates below are dropped.
    """

    detector_weights: str = ""
    keypoint_weights: str = ""
    detector_threshold: float = SCORE_THRESHOLD
    stereo: bool = True
    min_pose_confidence: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.detector_threshold <= 1.0:
            raise ValueError(f"detector_threshold must be in [0, 1], got "
                             f"{self.detector_threshold}")
        if not 0.0 <= self.min_pose_confidence <= 1.0:
            raise ValueError(f"min_pose_confidence must be in [0, 1], got "
                             f"{self.min_pose_confidence}")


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

    def to_json(self) -> dict:
        return {"camera": self.camera, **self.detection.to_json(),
                "keypoints_uv": np.round(self.keypoints_uv, 2).tolist(),
                "keypoint_confidence": np.round(self.keypoint_confidence, 3).tolist(),
                "pnp": self.T_world_tube is not None,
                "pose_confidence": round(self.pose_confidence, 4)}


class TwoStageEstimator:
    """Frames + camera models in, tube estimates out: stereo and wrist estimates first,
    then single-NavCam ones, each group most confident first."""

    def __init__(self, detector: TubeDetector, keypoints: KeypointModel,
                 config: TwoStageConfig = TwoStageConfig()) -> None:
        self.detector = detector
        self.detector.score_threshold = config.detector_threshold
        self.keypoints = keypoints
        self.config = config
        self.last_views: dict[str, list[ViewResult]] = {}  # of the latest estimate()

    @classmethod
    def from_config(cls, config: TwoStageConfig = TwoStageConfig()) -> TwoStageEstimator:
        from perception.detector import DEFAULT_WEIGHTS as DET
        from perception.keypoints import DEFAULT_WEIGHTS as KP

        det = TubeDetector.load(Path(config.detector_weights or DET))
        kp = KeypointModel.load(Path(config.keypoint_weights or KP))
        return cls(det, kp, config)

    # -- per camera -------------------------------------------------------------------
    def views(self, observation: Observation) -> dict[str, list[ViewResult]]:
        """Detections with keypoints and PnP poses, per camera of the observation."""
        out: dict[str, list[ViewResult]] = {}
        for name, frame in observation.frames.items():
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
                                image_size=(S, S))
                T = est.in_world(cam.T_world_cam) if est is not None else None
                conf = 0.0 if est is None else estimate_confidence(
                    d.score, est.n_inliers, len(p.keypoints_uv), est.reprojection_px)
                ys, xs = np.nonzero(p.mask)
                mask_uv = c.to_frame(np.column_stack([xs, ys]).astype(float)) if len(xs) else None
                res.append(ViewResult(name, d, c.to_frame(p.keypoints_uv), p.confidence, T,
                                      conf, mask_uv=mask_uv))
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

    def estimate(self, observation: Observation) -> list[TubeEstimate]:
        views = self.last_views = self.views(observation)
        out: list[TubeEstimate] = []
        used: set[tuple[str, int]] = set()
        stereo = self.config.stereo and all(c in views for c in NAVCAMS)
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
                out.append(self._estimate(T, conf, "navcam_stereo", [a, b], info))
                used |= {("navcam_left", i), ("navcam_right", j)}
        for name, results in views.items():
            for k, v in enumerate(results):
                if (name, k) in used or v.T_world_tube is None:
                    continue
                out.append(self._estimate(v.T_world_tube, v.pose_confidence, name, [v], {}))
        if stereo:
            out = _drop_duplicates(out)
        out = [e for e in out if e.confidence >= self.config.min_pose_confidence]
        return sorted(out, key=lambda e: (source_rank(e.source), -e.confidence))

    def estimate_near(self, observation: Observation, prior: TubeEstimate) -> list[TubeEstimate]:
        """:meth:`estimate`, plus a mask-based estimate for every detection whose PnP
        refused: the predicted mask's centroid and principal direction back-projected onto
        the horizontal plane at ``prior``'s height (a look from above a tube lying on the
        ground; the NavCam estimate gives the height). Ranked after the PnP estimates."""
        out = self.estimate(observation)
        for name, results in self.last_views.items():
            cam = observation.camera(name)
            for v in results:
                if v.T_world_tube is not None or v.mask_uv is None or len(v.mask_uv) < 20:
                    continue
                est = mask_estimate(v.mask_uv, cam.K, cam.T_world_cam, float(prior.centre_world[2]))
                if est is not None:
                    c, a = est
                    out.append(TubeEstimate(c, a, 0.05 * v.detection.score, f"{name}_mask",
                                            {"views": [v]}))
        return out

    @staticmethod
    def _estimate(T: np.ndarray, conf: float, source: str, views: list[ViewResult],
                  info: dict) -> TubeEstimate:
        return TubeEstimate(T[:3, 3].copy(), T[:3, 2].copy(), float(np.clip(conf, 0, 1)), source,
                            {"T_world_tube": T, "views": views,
                             "stereo": {k: v for k, v in info.items()
                                        if isinstance(v, (int, float, str))}})


def mask_estimate(mask_uv: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                  plane_z: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre and horizontal axis of a tube from its mask: the centroid and the principal
    direction (PCA) of the mask pixels, back-projected onto the plane z = ``plane_z``."""
    c = mask_uv.mean(axis=0)
    w, vecs = np.linalg.eigh(np.cov((mask_uv - c).T))
    if w[-1] < 4 * max(w[0], 1e-9):  # not elongated: no axis to read
        return None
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


def _drop_duplicates(estimates: list[TubeEstimate], radius_m: float = 0.05) -> list[TubeEstimate]:
    """One estimate per tube: a monocular NavCam estimate near a more confident one goes."""
    kept: list[TubeEstimate] = []
    for e in sorted(estimates, key=lambda e: (e.source != "navcam_stereo", -e.confidence)):
        if all(np.linalg.norm(e.centre_world - k.centre_world) > radius_m for k in kept):
            kept.append(e)
    return kept
