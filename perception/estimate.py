"""What every tube pose estimator returns, and the public interface they share.

An estimate is the 5-DoF grasping pose of DESIGN.md: a centre and a signed
axis (toward the seal/cap end) in the world frame, plus a confidence and, where the
estimator has one, an uncertainty. The roll about the axis is not observable on a
symmetric tube and is not part of the estimate.

An estimator under test (:class:`TubeEstimator`; ``docs/estimators.md``) receives
:class:`Observation` objects: camera frames, their camera models and the arm's state,
never the world. The learned two-stage estimator is one; users plug in their own
(:mod:`fetch_tasks.plugins`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np

from sim.camera import CameraModel
from sim.render import Frame


@dataclass(frozen=True)
class EstimateExtras:
    """Base of an estimator's typed :attr:`TubeEstimate.extras` (the two-stage
    estimator's is :class:`perception.two_stage.TwoStageExtras`)."""


@dataclass(frozen=True)
class TubeEstimate:
    """One tube's estimated pose.

    Attributes:
        centre_world: (3,) tube centre in metres, world frame.
        axis_world: (3,) unit vector along the tube axis toward the seal end.
        confidence: in [0, 1]; planners may refuse low-confidence estimates.
        source: which estimator or camera produced it ('oracle', 'navcam', 'wrist', ...).
        extras: estimator-specific details (detections, keypoints, errors), kept out of
            the records: an :class:`EstimateExtras` (the two-stage estimator's
            :class:`~perception.two_stage.TwoStageExtras`), or a plain mapping (a plug-in
            estimator's, the oracle's ``{"tube": name}``, :func:`~perception.uncertainty.fuse`'s
            ``{"fused_from": [...]}``). Read the two-stage views with
            :meth:`~perception.two_stage.TwoStageExtras.of`, which takes either.
        cov_centre: (3, 3) covariance of the centre in the world frame (m²), or None when
            the estimator gives no uncertainty.
        cov_axis: (3, 3) covariance of the unit axis in the world frame (rank 2: it lies
            across the axis), or None.
    """

    centre_world: np.ndarray
    axis_world: np.ndarray
    confidence: float = 1.0
    source: str = ""
    extras: EstimateExtras | Mapping[str, object] = field(default_factory=dict)
    cov_centre: np.ndarray | None = None
    cov_axis: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.centre_world, dtype=float).reshape(3)
        a = np.asarray(self.axis_world, dtype=float).reshape(3)
        n = np.linalg.norm(a)
        if not (np.isfinite(c).all() and np.isfinite(a).all()) or n < 1e-9:
            raise ValueError(f"invalid tube estimate: centre {c}, axis {a}")
        object.__setattr__(self, "centre_world", c)
        object.__setattr__(self, "axis_world", a / n)
        for name in ("cov_centre", "cov_axis"):
            cov = getattr(self, name)
            if cov is None:
                continue
            cov = np.asarray(cov, dtype=float).reshape(3, 3)
            if not np.isfinite(cov).all():
                raise ValueError(f"invalid tube estimate: {name} is not finite: {cov}")
            lam, V = np.linalg.eigh((cov + cov.T) / 2)
            # Rank-2 axis covariances are singular, and a matrix read back from rounded
            # JSON can have a slightly negative eigenvalue: clipped, not refused.
            if lam.min() < -1e-3 * max(float(lam.max()), 1e-30):
                raise ValueError(f"invalid tube estimate: {name} is not a covariance: {cov}")
            object.__setattr__(self, name, V @ np.diag(np.maximum(lam, 0.0)) @ V.T)

    @property
    def sigma_centre_m(self) -> np.ndarray | None:
        """(3,) standard deviations of the centre along world x, y, z, or None."""
        return None if self.cov_centre is None else np.sqrt(np.maximum(
            np.diag(self.cov_centre), 0.0))

    @property
    def sigma_axis_deg(self) -> float | None:
        """The axis's angular spread (deg, one sigma, the larger of its two directions)."""
        if self.cov_axis is None:
            return None
        return float(np.degrees(np.sqrt(max(float(np.linalg.eigvalsh(self.cov_axis)[-1]),
                                            0.0))))

    def to_json(self) -> dict:
        out = {"centre_world": [round(float(x), 6) for x in self.centre_world],
               "axis_world": [round(float(x), 6) for x in self.axis_world],
               "confidence": round(float(self.confidence), 4), "source": self.source}
        if self.cov_centre is not None:
            out["sigma_centre_mm"] = [round(float(x) * 1000, 3) for x in self.sigma_centre_m]
            out["cov_centre_mm2"] = _significant(self.cov_centre * 1e6)
        if self.cov_axis is not None:
            out["sigma_axis_deg"] = round(self.sigma_axis_deg, 3)
            out["cov_axis_rad2"] = _significant(self.cov_axis)
        return out

    @classmethod
    def from_json(cls, d: dict) -> TubeEstimate:
        """The estimate :meth:`to_json` wrote (a run's ``perception`` log), without its
        ``extras``; the covariances as rounded there."""
        return cls(np.array(d["centre_world"], float), np.array(d["axis_world"], float),
                   float(d["confidence"]), d["source"], {},
                   np.array(d["cov_centre_mm2"], float) * 1e-6 if "cov_centre_mm2" in d
                   else None,
                   np.array(d["cov_axis_rad2"], float) if "cov_axis_rad2" in d else None)


def _significant(a: np.ndarray, digits: int = 6) -> list:
    """A matrix as nested lists of floats with ``digits`` significant digits (JSON)."""
    return [[float(f"{x:.{digits}g}") for x in row] for row in np.asarray(a, float)]


@dataclass(frozen=True)
class Observation:
    """What an estimator may look at: camera frames, their camera models, the arm's state.

    Attributes:
        frames: camera name -> :class:`sim.Frame` (RGB plus its :class:`CameraModel`):
            ``navcam_left`` and ``navcam_right`` (the pair, one instant, arm stowed) or
            ``wrist`` (the wrist camera where the arm is), with ``wrist_side`` after a
            ground look (:data:`SIDE_FRAMES`).
        joints: (8,) the arm's joint positions when the frames were taken (six arm joints
            in rad, then the two fingers in m), or None where unknown.
    """

    frames: dict[str, Frame]
    joints: np.ndarray | None = None

    def camera(self, name: str) -> CameraModel:
        return self.frames[name].camera

    @property
    def view_frames(self) -> dict[str, Frame]:
        """The frames that are views of their own: :attr:`frames` without the
        :data:`SIDE_FRAMES` (the other half of a wrist pair)."""
        return {n: f for n, f in self.frames.items() if n not in SIDE_FRAMES}


SIDE_FRAMES = ("wrist_side",)
"""Frames an observation may hold beside ``wrist`` that are not views of their own: the
same camera moved 5 cm along its +x with the orientation kept (the ground look's
second frame, the arm back at the look pose since), a stereo pair with ``wrist`` for an
estimator that triangulates; one that does not can ignore it."""

NAVCAMS = ("navcam_left", "navcam_right")
"""The NavCam pair's cameras (the rover's mast)."""
VIEW_CAMERAS = (*NAVCAMS, "wrist")
"""The cameras whose frames are views of their own (a PnP estimate's source is one)."""


class Method(StrEnum):
    """How an estimate was made, as its :attr:`TubeEstimate.source` string says."""

    PNP = "pnp"
    """One view's keypoints by PnP (the source is the camera's name: ``wrist``)."""
    STEREO = "stereo"
    """The NavCam pair's keypoints together (``navcam_stereo``)."""
    MASK = "mask"
    """A view's predicted mask without a pose of its keypoints (``wrist_mask``)."""
    ANCHOR = "anchor"
    """A NavCam detection's depth without keypoints (``navcam_left_anchor``)."""
    OTHER = "other"
    """A label of an estimator's own (``oracle``, a plug-in's name)."""


@dataclass(frozen=True)
class Source:
    """An estimate's source string, read: the camera (or the estimator's own label), the
    :class:`Method`, and whether the closed loop fused it with others (``fused_``).
    ``str()`` gives the string back: ``Source.parse(s)`` and ``str`` round-trip every
    string, so the strings in a run's records stay what they were."""

    camera: str
    method: Method = Method.PNP
    fused: bool = False

    @classmethod
    def parse(cls, source: str) -> Source:
        fused = source.startswith(FUSED_PREFIX)
        rest = source[len(FUSED_PREFIX):] if fused else source
        if rest == "navcam_stereo":
            return cls("navcam", Method.STEREO, fused)
        for method in (Method.MASK, Method.ANCHOR):
            if rest.endswith(f"_{method}"):
                return cls(rest[:-len(method) - 1], method, fused)
        return cls(rest, Method.PNP if rest in VIEW_CAMERAS else Method.OTHER, fused)

    def __str__(self) -> str:
        if self.method is Method.STEREO:
            name = f"{self.camera}_stereo"
        elif self.method in (Method.MASK, Method.ANCHOR):
            name = f"{self.camera}_{self.method}"
        else:
            name = self.camera
        return FUSED_PREFIX + name if self.fused else name

    def as_fused(self) -> Source:
        return replace(self, fused=True)


FUSED_PREFIX = "fused_"


def fused_source(source: str) -> str:
    """The source string of an estimate fused from one of ``source`` and others."""
    return str(Source.parse(source).as_fused())


DEFAULT_WRIST_LOOKS = 2
"""Wrist looks an estimator gets unless it says otherwise: a look over its NavCam estimate,
and another when the first contradicts it or found nothing."""
MAX_WRIST_LOOKS = 2


@runtime_checkable
class TubeEstimator(Protocol):
    """The public estimator interface: frames and camera models in, tube estimates out.

    Required:
        ``estimate(observation) -> list[TubeEstimate]``, most confident first. Called
        with the NavCam pair (stereo is the estimator's to do) and, unless
        ``estimate_near`` exists, with each wrist look's frame.

    Optional:
        ``estimate_near(observation, prior) -> list[TubeEstimate]``: a wrist look's
        frame with the estimate the arm looks at (e.g. its height for a monocular
        back-projection); the loop takes the candidate that agrees with ``prior``
        within their uncertainties, else the nearest one within 0.12 m.
        ``wrist_looks`` (int 0..2, default :data:`DEFAULT_WRIST_LOOKS`): how many
        wrist looks it asks for; 0 grasps at the NavCam estimate.

    Covariances (``cov_centre``, ``cov_axis``) let the loop fuse a wrist estimate with
    the NavCam one and refuse one that contradicts it; without them a wrist estimate
    replaces the NavCam one.
    """

    def estimate(self, observation: Observation) -> list[TubeEstimate]: ...


def estimate_near(estimator: TubeEstimator, observation: Observation,
                  prior: TubeEstimate) -> list[TubeEstimate]:
    """The estimator's estimates for a look at ``prior`` (its ``estimate_near`` if it has
    one, else ``estimate``)."""
    near = getattr(estimator, "estimate_near", None)
    return near(observation, prior) if near is not None else estimator.estimate(observation)


def wrist_looks(estimator: TubeEstimator) -> int:
    """How many wrist looks the estimator asks for (:data:`DEFAULT_WRIST_LOOKS` unless it
    says)."""
    return int(getattr(estimator, "wrist_looks", DEFAULT_WRIST_LOOKS))
