"""What every tube pose estimator returns, and the interface they share.

An estimate is the 5-DoF grasping pose of DESIGN.md: a centre and a signed
axis (toward the seal/cap end) in the world frame, plus a confidence. The
roll about the axis is not observable on a symmetric tube and is not part of
the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sim.camera import CameraModel
from sim.render import Frame


@dataclass(frozen=True)
class TubeEstimate:
    """One tube's estimated pose.

    Attributes:
        centre_world: (3,) tube centre in metres, world frame.
        axis_world: (3,) unit vector along the tube axis toward the seal end.
        confidence: in [0, 1]; planners may refuse low-confidence estimates.
        source: which estimator or camera produced it ('oracle', 'navcam', 'wrist', ...).
        extras: estimator-specific details (detections, keypoints, errors).
    """

    centre_world: np.ndarray
    axis_world: np.ndarray
    confidence: float = 1.0
    source: str = ""
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = np.asarray(self.centre_world, dtype=float).reshape(3)
        a = np.asarray(self.axis_world, dtype=float).reshape(3)
        n = np.linalg.norm(a)
        if not (np.isfinite(c).all() and np.isfinite(a).all()) or n < 1e-9:
            raise ValueError(f"invalid tube estimate: centre {c}, axis {a}")
        object.__setattr__(self, "centre_world", c)
        object.__setattr__(self, "axis_world", a / n)

    def to_json(self) -> dict:
        return {"centre_world": [round(float(x), 6) for x in self.centre_world],
                "axis_world": [round(float(x), 6) for x in self.axis_world],
                "confidence": round(float(self.confidence), 4), "source": self.source}


@dataclass(frozen=True)
class Observation:
    """What an estimator may look at: camera frames and their camera models.

    Attributes:
        frames: camera name -> :class:`sim.Frame` (RGB plus its :class:`CameraModel`).
    """

    frames: dict[str, Frame]

    def camera(self, name: str) -> CameraModel:
        return self.frames[name].camera


class TubeEstimator(Protocol):
    """Frames and camera models in, tube estimates out (most confident first)."""

    def estimate(self, observation: Observation) -> list[TubeEstimate]: ...
