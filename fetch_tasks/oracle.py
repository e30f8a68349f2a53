"""The oracle estimator: the true tube poses, optionally with controlled errors.

It stands in for perception where a test or a sweep needs known errors: the
grasp tolerance map, regression tests of the pickup itself. It reads the
simulator's truth, so it lives in ``fetch_tasks``, never in ``perception``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.estimate import Observation, TubeEstimate
from sim.scene import World

DIRECTIONS = ("random", "across", "along", "up", "down")
VERTICAL_DIRECTIONS = ("up", "down")


@dataclass(frozen=True)
class OracleNoise:
    """Errors the oracle adds to the truth.

    Attributes:
        position_mm: size of the centre error (exactly this long, not a spread).
        axis_deg: angle between the reported and the true axis.
        direction: where the centre error points. 'random' (horizontal, uniform),
            'across' (horizontal, across the axis: the way the jaws close), 'along'
            (horizontal, along the axis), 'up' or 'down' (world +Z or -Z: the
            estimated centre above or below the true one). For every direction but
            'random' the axis error turns about world Z made perpendicular to the
            axis: a yaw for a tube lying flat.
    """

    position_mm: float = 0.0
    axis_deg: float = 0.0
    direction: str = "random"

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(f"oracle error direction {self.direction!r}; allowed: "
                             f"{', '.join(DIRECTIONS)}")
        if self.position_mm < 0 or self.axis_deg < 0:
            raise ValueError("oracle errors must be >= 0")


class OracleEstimator:
    """Reports every tube's true centre and axis, plus :class:`OracleNoise`.

    Call :meth:`bind` with the episode's world and a random stream first.
    """

    def __init__(self, noise: OracleNoise = OracleNoise()) -> None:
        self.noise = noise
        self.world: World | None = None
        self.rng = np.random.default_rng(0)

    def bind(self, world: World, rng: np.random.Generator) -> None:
        self.world = world
        self.rng = rng

    def estimate(self, observation: Observation | None = None) -> list[TubeEstimate]:
        if self.world is None:
            raise RuntimeError("OracleEstimator.bind(world, rng) must be called first")
        out = []
        for tube in self.world.tubes:
            T = self.world.tube_pose(tube.index)
            centre, axis = perturb(T[:3, 3], T[:3, 2], self.noise, self.rng)
            out.append(TubeEstimate(centre, axis, 1.0, "oracle", {"tube": tube.name}))
        return out


def perturb(centre: np.ndarray, axis: np.ndarray, noise: OracleNoise,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Centre moved by exactly ``position_mm`` and axis turned by exactly ``axis_deg``.

    Every direction draws the same sign first (so 'up' and 'down' consume the stream
    as 'across' and 'along' do, and the older directions' draws are unchanged).
    """
    centre = np.asarray(centre, dtype=float).copy()
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    a_h = np.array([axis[0], axis[1], 0.0])
    if np.linalg.norm(a_h) < 1e-9:
        a_h = np.array([1.0, 0.0, 0.0])
    a_h /= np.linalg.norm(a_h)
    across = np.array([-a_h[1], a_h[0], 0.0])
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if noise.position_mm > 0:
        if noise.direction == "across":
            d = sign * across
        elif noise.direction == "along":
            d = sign * a_h
        elif noise.direction == "up":
            d = np.array([0.0, 0.0, 1.0])
        elif noise.direction == "down":
            d = np.array([0.0, 0.0, -1.0])
        else:
            phi = rng.uniform(0, 2 * np.pi)
            d = np.array([np.cos(phi), np.sin(phi), 0.0])
        centre += noise.position_mm / 1000.0 * d
    if noise.axis_deg > 0:
        # Turn about the vertical for 'across'/'along'/'up'/'down' (the yaw error the
        # jaws feel); about a random perpendicular for 'random'.
        if noise.direction == "random":
            perp = np.cross(axis, rng.standard_normal(3))
            perp /= np.linalg.norm(perp)
        else:
            perp = np.array([0.0, 0.0, 1.0]) * sign
            if abs(np.dot(perp, axis)) > 0.99:
                perp = across
        angle = np.radians(noise.axis_deg)
        k = perp - np.dot(perp, axis) * axis
        k /= np.linalg.norm(k)
        # Rodrigues rotation of axis about k by angle (k is perpendicular to axis).
        axis = axis * np.cos(angle) + np.cross(k, axis) * np.sin(angle)
    return centre, axis / np.linalg.norm(axis)


__all__ = ["DIRECTIONS", "VERTICAL_DIRECTIONS", "OracleEstimator", "OracleNoise", "perturb"]
