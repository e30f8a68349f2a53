"""Uncertainty of tube estimates: covariances, their calibration, agreement and fusion.

Every estimate of the two-stage estimator carries a covariance of its centre and of its
axis (:class:`perception.estimate.TubeEstimate` ``cov_centre`` / ``cov_axis``, world
frame). PnP and stereo poses get theirs from the keypoint residuals
(:func:`perception.pose.pose_covariance`); estimates without keypoints (a detection's
depth anchor, a wrist mask on the ground plane) from the pixel and depth precision of
what they measured (:func:`ray_covariance`).

First-order covariances describe noise, not outliers, so each source's covariance is
scaled by a factor measured on development seeds (:data:`CALIBRATION_FILE`, written by
``scripts/calibrate_uncertainty.py``): one factor per principal direction of the
centre's covariance (a first-order covariance gets the shape wrong too), each fitted so
that 90 % of that source's errors along it lie within 1.645 sigmas (the tails are
heavier than a Gaussian's: the agreement test must hold for nine estimates in ten), and
one for the axis. Calibration is
tied to the keypoint weights it was measured with (their SHA-256); other weights get
the factor 1 with a warning.

Agreement (:func:`agree`) is a chi-square test on the centres (and the axes); fusion
(:func:`fuse`) is the information-weighted mean: a look adds information and never
throws away a better estimate.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from perception.defaults import KEYPOINT_WEIGHTS
from perception.estimate import NAVCAMS, Method, Source, TubeEstimate

CALIBRATION_FILE = Path(__file__).resolve().parent / "weights" / "uncertainty.json"
CHI2_3_MEDIAN = 2.366
"""Median of the chi-square distribution with 3 degrees of freedom (tests use it)."""
CHI2_3_AGREE = 16.27
"""Chi-square with 3 degrees of freedom at p = 0.001: centres farther apart disagree."""
AXIS_AGREE_SIGMAS = 3.5
"""Axes whose (sign-free) angle exceeds this many combined sigmas disagree."""
MODEL_FLOOR_M = 0.0015
"""A floor on every centre's spread: the tube model and the renderer are not exact."""
AXIS_FLOOR_RAD = np.radians(1.0)


def ray_covariance(camera_centre_world: np.ndarray, point_world: np.ndarray,
                   sigma_lateral_m: float, sigma_depth_m: float) -> np.ndarray:
    """(3, 3) covariance of a point measured along a camera ray: ``sigma_depth_m`` along
    the ray, ``sigma_lateral_m`` across it."""
    d = np.asarray(point_world, float) - np.asarray(camera_centre_world, float)
    d /= max(np.linalg.norm(d), 1e-9)
    P = np.outer(d, d)
    return sigma_depth_m**2 * P + sigma_lateral_m**2 * (np.eye(3) - P)


def axis_covariance(axis_world: np.ndarray, sigma_rad: float) -> np.ndarray:
    """(3, 3) covariance of a unit axis known to ``sigma_rad`` in every direction across it."""
    a = np.asarray(axis_world, float)
    a = a / np.linalg.norm(a)
    return sigma_rad**2 * (np.eye(3) - np.outer(a, a))


def _floored(cov: np.ndarray, floor: float) -> np.ndarray:
    return cov + floor**2 * np.eye(3)


def _aligned(axis: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``axis`` with the sign that points it along ``reference`` (the grasp is sign-free)."""
    return axis if float(np.dot(axis, reference)) >= 0 else -axis


def axis_angle_rad(a: np.ndarray, b: np.ndarray) -> float:
    """Sign-free angle between two axes."""
    c = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.arccos(np.clip(c, 0.0, 1.0)))


def mahalanobis2(a: TubeEstimate, b: TubeEstimate) -> float:
    """Squared Mahalanobis distance between two estimates' centres (their covariances
    added); inf when either has none."""
    if a.cov_centre is None or b.cov_centre is None:
        return float("inf")
    S = _floored(a.cov_centre + b.cov_centre, MODEL_FLOOR_M)
    d = a.centre_world - b.centre_world
    return float(d @ np.linalg.solve(S, d))


def axis_sigmas(a: TubeEstimate, b: TubeEstimate) -> float:
    """The axes' sign-free angle in combined sigmas (inf when either has no covariance)."""
    if a.cov_axis is None or b.cov_axis is None:
        return float("inf")
    s2 = float(np.linalg.eigvalsh(a.cov_axis)[-1] + np.linalg.eigvalsh(b.cov_axis)[-1])
    return axis_angle_rad(a.axis_world, b.axis_world) / np.sqrt(s2 + 2 * AXIS_FLOOR_RAD**2)


def agree(a: TubeEstimate, b: TubeEstimate) -> bool:
    """True when two estimates of one tube are consistent within their uncertainty."""
    return mahalanobis2(a, b) <= CHI2_3_AGREE and axis_sigmas(a, b) <= AXIS_AGREE_SIGMAS


def fuse(estimates: list[TubeEstimate], source: str = "fused") -> TubeEstimate:
    """The information-weighted mean of estimates of one tube (all with covariances).

    Centre: ``Σ = (Σ Σ_i⁻¹)⁻¹``, ``c = Σ Σ_i⁻¹ c_i``. Axis: the axes signed like the most
    certain one and fused the same way by their covariances (so a top-down view's
    precise yaw and a NavCam pair's precise tilt both count), then normalised. The
    confidence is the largest of the inputs'. One estimate is returned as it is.
    """
    if len(estimates) == 1:
        return estimates[0]
    if any(e.cov_centre is None or e.cov_axis is None for e in estimates):
        raise ValueError("fuse() needs estimates with covariances")
    infos = [np.linalg.inv(_floored(e.cov_centre, MODEL_FLOOR_M)) for e in estimates]
    cov_c = np.linalg.inv(sum(infos))
    centre = cov_c @ sum(info @ e.centre_world for info, e in zip(infos, estimates,
                                                                   strict=True))
    # Axes: sign-aligned unit vectors fused like points (their covariances are rank 2,
    # across the axis; the floor makes them invertible), then normalised.
    ref = estimates[int(np.argmin([np.trace(e.cov_axis) for e in estimates]))].axis_world
    a_infos = [np.linalg.inv(_floored(e.cov_axis, AXIS_FLOOR_RAD)) for e in estimates]
    cov_a = np.linalg.inv(sum(a_infos))
    axis = cov_a @ sum(info @ _aligned(e.axis_world, ref) for info, e in zip(a_infos, estimates,
                                                                              strict=True))
    axis = axis / np.linalg.norm(axis)
    P = np.eye(3) - np.outer(axis, axis)
    cov_a = P @ cov_a @ P
    return TubeEstimate(centre, axis, max(e.confidence for e in estimates), source,
                        {"fused_from": [e.source for e in estimates]}, cov_c, cov_a)


# -- calibration ---------------------------------------------------------------------
def weights_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class Calibration:
    """Per-source factors on the standard deviations: ``source -> (centre, axis)``, where
    ``centre`` holds three factors, one for each principal direction of the centre's
    covariance from its most certain to its least certain (a first-order covariance
    gets the shape wrong as well as the size: a top-down view's depth is worse than its
    residuals say, its position across the axis better)."""

    def __init__(self, factors: dict[str, tuple[tuple[float, float, float], float]] | None = None,
                 info: dict | None = None) -> None:
        self.factors = dict(factors or {})
        self.info = info or {}

    @classmethod
    def from_json(cls, data: dict) -> Calibration:
        """From ``uncertainty.json``'s content (a scalar centre factor applies to all
        three directions)."""
        factors = {}
        for kind, v in data.get("factors", {}).items():
            c = v["centre"]
            c = (float(c),) * 3 if isinstance(c, int | float) else tuple(float(x) for x in c)
            factors[kind] = (c, float(v["axis"]))
        return cls(factors, data)

    @classmethod
    def for_weights(cls, keypoint_weights: str | Path,
                    path: Path | None = None) -> Calibration:
        """The calibration measured with these keypoint weights, else factors of 1.

        Without ``path``, looks beside the weights first (``W.uncertainty.json``, then
        ``uncertainty.json`` in W's folder), then the shipped :data:`CALIBRATION_FILE`: a
        candidate checkpoint carries its own calibration, and the first file measured
        with these weights (their SHA-256) wins."""
        kp = Path(keypoint_weights)
        paths = [path] if path is not None else calibration_candidates(kp)
        found = [p for p in paths if p.is_file()]
        if not found:
            return cls()
        sha = weights_sha256(kp)
        for p in found:
            data = json.loads(p.read_text(encoding="utf-8"))
            if data.get("keypoint_weights_sha256") == sha:
                return cls.from_json(data)
        warnings.warn(f"{', '.join(map(str, found))} were measured with other keypoint weights "
                      f"than {kp}: their uncertainties are not calibrated "
                      "(run scripts/calibrate_uncertainty.py)", stacklevel=2)
        return cls()

    def factor(self, source: str) -> tuple[tuple[float, float, float], float]:
        """(centre factors, axis factor) of ``source`` (a camera name with a suffix is
        looked up by its generic kind, e.g. ``navcam_left`` -> ``navcam_mono``)."""
        return self.factors.get(source_kind(source), ((1.0, 1.0, 1.0), 1.0))

    def apply(self, est: TubeEstimate) -> TubeEstimate:
        fc, fa = self.factor(est.source)
        if fc == (1.0, 1.0, 1.0) and fa == 1.0:
            return est
        cov_c = None
        if est.cov_centre is not None:
            lam, V = np.linalg.eigh(est.cov_centre)
            cov_c = V @ np.diag(np.maximum(lam, 0.0) * np.square(fc)) @ V.T
        return replace(est, cov_centre=cov_c,
                       cov_axis=None if est.cov_axis is None else fa**2 * est.cov_axis)


def calibration_file(keypoint_weights: str | Path) -> Path:
    """Where these weights' own calibration is written: the shipped
    :data:`CALIBRATION_FILE` for the shipped weights, ``W.uncertainty.json`` beside others."""
    kp = Path(keypoint_weights).resolve()
    return CALIBRATION_FILE if kp == KEYPOINT_WEIGHTS.resolve() else \
        kp.with_suffix(".uncertainty.json")


def calibration_candidates(keypoint_weights: str | Path) -> list[Path]:
    """Where :meth:`Calibration.for_weights` looks for these weights' calibration, in order."""
    kp = Path(keypoint_weights)
    out = [calibration_file(kp), kp.parent / "uncertainty.json", CALIBRATION_FILE]
    return list(dict.fromkeys(p.resolve() for p in out))


def source_kind(source: str) -> str:
    """The calibration group of an estimate's source: ``navcam_stereo``, ``navcam_mono``,
    ``navcam_anchor``, ``wrist``, ``wrist_mask``, ... (left/right merged)."""
    s = Source.parse(source)
    if s.camera not in NAVCAMS:
        return str(s)
    if s.method is Method.PNP and not s.fused:
        return "navcam_mono"
    return str(replace(s, camera="navcam"))


__all__ = ["CALIBRATION_FILE", "Calibration", "agree", "axis_covariance",
           "calibration_candidates", "calibration_file", "fuse", "mahalanobis2",
           "ray_covariance", "source_kind"]
