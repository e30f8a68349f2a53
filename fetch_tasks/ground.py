"""What the planner knows of the ground and the obstacles: one interface, two models.

- :class:`ExactGround` is the simulator's own world: the terrain heightfield under the
  fingers and every rock as modelled. The oracle plans on it.
- :class:`PerceivedGround` is built from the NavCam stereo pair alone
  (:mod:`perception.ground`): the fingertip height comes from its ground map, and the
  arm is checked against its surface map (ground and rocks as seen, unseen cells as
  high as what hides them). The only geometry it takes from the model is the rover's
  own body (the rover knows itself), on a copy of the model in which the terrain,
  rocks and tubes do not collide. Everything under test plans on it.

The planner (:mod:`fetch_tasks.grasp`) and the arm's collision checks
(:meth:`fetch_tasks.arm.Arm.collisions`) take a :class:`Ground` and nothing else of the
world's geometry. Simulating the physics and judging the outcome stay the world's.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Protocol

import mujoco
import numpy as np

from perception.estimate import TubeEstimate
from perception.ground import (
    ElevationMap,
    MapBounds,
    RangeView,
    SelfBox,
    TubeFootprint,
    elevation_map,
    moved_pair_points,
    perceive_ground,
    self_mask,
)
from sim.render import Frame
from sim.tube import TubeGeometry

if TYPE_CHECKING:
    from sim.scene import World

GROUNDS = ("exact", "perceived")
WRIST_BASELINE_M = 0.05
"""At the look pose the wrist camera takes a second frame this far to its right: a
stereo pair that maps the ground around the tube from above."""
WRIST_MAP_HALF_M = 0.20
"""Half the side of the square the wrist pair maps around the look pose."""
PENETRATION_TOL_M = 0.001
"""An arm point this far under the perceived surface is a collision (the exact check's
contact depth)."""
MAX_CLEARANCE_M = 0.003
"""The fingertips keep up to this much more clearance where the perceived ground is
uncertain (one sigma of the map under the fingers)."""


class ArmGeoms(Protocol):
    """What a ground's collision check reads of the arm: its model and which geoms are the
    arm's and which are obstacles (:class:`fetch_tasks.arm.Arm` is one; the arm takes a
    :class:`Ground`, so the ground names only this much of it)."""

    model: mujoco.MjModel
    is_arm_geom: np.ndarray
    """(ngeom,) bool: the geoms of the arm's links and fingers."""
    is_obstacle_geom: np.ndarray
    """(ngeom,) bool: colliding geoms that are neither the arm's nor a tube's."""
    arm_collision_geoms: np.ndarray
    """(k,) int: ids of the arm's colliding geoms."""


class Ground(Protocol):
    """The ground and obstacle model the planner and the collision checks use."""

    kind: str

    def ground_at(self, x, y) -> np.ndarray:
        """Ground height (rocks taken out) at world (x, y)."""

    def clearance_at(self, x, y) -> np.ndarray:
        """Extra fingertip clearance for the ground's uncertainty at (x, y) (m)."""

    def for_target(self, estimate: TubeEstimate) -> Ground:
        """The model to grasp ``estimate``'s tube with (its own tube is no obstacle)."""

    def arm_collisions(self, arm: ArmGeoms, d: mujoco.MjData) -> list[str]:
        """Arm-vs-obstacle contacts at the kinematic state in ``d`` (the arm's scratch
        data, after ``mj_kinematics``)."""


class ExactGround:
    """The simulator's terrain and rocks (for the oracle)."""

    kind = "exact"

    def __init__(self, world: World) -> None:
        self.world = world

    def ground_at(self, x, y) -> np.ndarray:
        return self.world.terrain.height_at(x, y)

    def clearance_at(self, x, y) -> np.ndarray:
        return np.zeros(np.shape(x))

    def for_target(self, estimate: TubeEstimate) -> ExactGround:
        return self

    def arm_collisions(self, arm: ArmGeoms, d: mujoco.MjData) -> list[str]:
        m = arm.model
        mujoco.mj_collision(m, d)
        obstacle = arm.is_obstacle_geom
        hits = []
        for c in d.contact[:d.ncon]:
            g1, g2 = c.geom1, c.geom2
            if (arm.is_arm_geom[g1] and obstacle[g2]) or (arm.is_arm_geom[g2] and obstacle[g1]):
                if c.dist < -PENETRATION_TOL_M:
                    a, b = (g1, g2) if arm.is_arm_geom[g1] else (g2, g1)
                    hits.append(f"{m.geom(a).name or a}~{m.geom(b).name or b}")
        return hits


class PerceivedGround:
    """The ground and obstacles from the NavCam stereo pair (for everything under test).

    Args:
        emap: the elevation map (:func:`perception.ground.perceive_ground`).
        model: the scene's model; only the rover's own bodies are kept for collisions.
        tube_radius_m, tube_half_length_m: the tube model's size (the estimator's own
            model of the tube), for the footprint a target's tube leaves out of the map.
    """

    kind = "perceived"

    def __init__(self, emap: ElevationMap, model: mujoco.MjModel, *, tube_radius_m: float,
                 tube_half_length_m: float) -> None:
        self.map = emap
        self.tube_radius_m = tube_radius_m
        self.tube_half_length_m = tube_half_length_m
        own = rover_geoms(model)
        # The rover's own body, nothing else: a model copy in which only it collides.
        self.self_model = copy.deepcopy(model)
        self.self_model.geom_contype[~own] = 0
        self.self_model.geom_conaffinity[~own] = 0
        self.self_data = mujoco.MjData(self.self_model)
        self.is_self_geom = own & (model.geom_contype > 0)
        self._samples: dict[int, np.ndarray] = {}
        self._targets: dict[tuple[bytes, bytes], PerceivedGround] = {}

    def ground_at(self, x, y) -> np.ndarray:
        return self.map.ground_at(x, y)

    def clearance_at(self, x, y) -> np.ndarray:
        return np.minimum(self.map.sigma_at(x, y), MAX_CLEARANCE_M)

    def refine(self, first: Frame, second: Frame, rover: list[SelfBox] = ()) -> int:
        """Takes in the ground the wrist camera's pair (two frames from poses
        :data:`WRIST_BASELINE_M` apart, over the tube): where it saw the ground, its
        overhead view replaces the NavCams'; where it saw through the air over a cell
        neither view matched, it bounds that cell (:meth:`ElevationMap.refined`; the
        pixels of ``rover``, the rover's own boxes at the first frame, e.g. the open
        fingers, tell nothing). Returns the cells it saw."""
        pts = moved_pair_points(first, second)
        m = self.map
        c = first.camera.T_world_cam[:3, 3]
        x0 = m.x0 + np.floor((c[0] - WRIST_MAP_HALF_M - m.x0) / m.cell_m) * m.cell_m
        y0 = m.y0 + np.floor((c[1] - WRIST_MAP_HALF_M - m.y0) / m.cell_m) * m.cell_m
        n = int(round(2 * WRIST_MAP_HALF_M / m.cell_m))
        local = elevation_map(pts, bounds=MapBounds(x0, x0 + n * m.cell_m, y0,
                                                    y0 + n * m.cell_m), cell_m=m.cell_m)
        own = self_mask(first.camera, list(rover)) if rover else None
        self.map = m.refined(local, RangeView.of_points(first.camera, pts.p_world, own))
        self._targets = {}
        return int(local.observed.sum())  # cells it saw (those on the map were taken)

    def for_target(self, estimate: TubeEstimate) -> PerceivedGround:
        key = (estimate.centre_world.tobytes(), estimate.axis_world.tobytes())
        if key not in self._targets:
            fp = TubeFootprint(estimate.centre_world, estimate.axis_world,
                               self.tube_half_length_m, self.tube_radius_m)
            other = copy.copy(self)
            other.map = self.map.without([fp], rest_on=True)
            other._targets = {}
            self._targets = {key: other}  # one target at a time
        return self._targets[key]

    def arm_collisions(self, arm: ArmGeoms, d: mujoco.MjData) -> list[str]:
        hits = self._self_collisions(arm, d)
        if hits:
            return hits
        for g in arm.arm_collision_geoms:
            p_local = self._geom_samples(arm.model, int(g))
            R = d.geom_xmat[g].reshape(3, 3)
            # Beyond the map's edge its edge heights go on (the sampling clamps).
            p = p_local @ R.T + d.geom_xpos[g]
            depth = self.map.surface_at(p[:, 0], p[:, 1]) - p[:, 2]
            if depth.max() > PENETRATION_TOL_M:
                k = int(np.argmax(depth))
                return [f"{arm.model.geom(int(g)).name or g}~perceived ground "
                        f"({depth[k] * 1000:.0f} mm under the surface at "
                        f"{p[k, 0]:.2f}, {p[k, 1]:.2f} m)"]
        return []

    def _self_collisions(self, arm: ArmGeoms, d: mujoco.MjData) -> list[str]:
        m, sd = self.self_model, self.self_data
        sd.qpos[:] = d.qpos
        mujoco.mj_kinematics(m, sd)
        mujoco.mj_collision(m, sd)
        hits = []
        for c in sd.contact[:sd.ncon]:
            g1, g2 = c.geom1, c.geom2
            for a, b in ((g1, g2), (g2, g1)):
                if arm.is_arm_geom[a] and self.is_self_geom[b] and not arm.is_arm_geom[b] \
                        and c.dist < -PENETRATION_TOL_M:
                    hits.append(f"{m.geom(a).name or a}~{m.geom(b).name or b}")
        return hits

    def _geom_samples(self, model: mujoco.MjModel, g: int) -> np.ndarray:
        if g not in self._samples:
            self._samples[g] = geom_surface_points(int(model.geom_type[g]),
                                                   model.geom_size[g].copy())
        return self._samples[g]


def geom_surface_points(geom_type: int, size: np.ndarray, spacing_m: float = 0.008
                        ) -> np.ndarray:
    """(N, 3) points on a primitive geom's surface, in the geom's frame, at most about
    ``spacing_m`` apart (boxes, cylinders, capsules and spheres)."""
    G = mujoco.mjtGeom
    if geom_type == G.mjGEOM_BOX:
        h = np.asarray(size[:3], float)
        axes = [np.linspace(-s, s, max(2, int(np.ceil(2 * s / spacing_m)) + 1)) for s in h]
        X, Y, Z = np.meshgrid(*axes, indexing="ij")
        P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
        on_face = (np.abs(np.abs(P) - h) < 1e-9).any(axis=1)
        return P[on_face]
    if geom_type in (G.mjGEOM_CYLINDER, G.mjGEOM_CAPSULE):
        r, hz = float(size[0]), float(size[1])
        n_ang = max(8, int(np.ceil(2 * np.pi * r / spacing_m)))
        ang = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
        zs = np.linspace(-hz, hz, max(2, int(np.ceil(2 * hz / spacing_m)) + 1))
        A, Z = np.meshgrid(ang, zs)
        side = np.stack([r * np.cos(A).ravel(), r * np.sin(A).ravel(), Z.ravel()], axis=1)
        if geom_type == G.mjGEOM_CYLINDER:
            rr = np.linspace(0, r, max(2, int(np.ceil(r / spacing_m)) + 1))
            R_, A_ = np.meshgrid(rr, ang)
            disc = np.stack([(R_ * np.cos(A_)).ravel(), (R_ * np.sin(A_)).ravel()], axis=1)
            caps = [np.c_[disc, np.full(len(disc), s * hz)] for s in (-1, 1)]
            return np.vstack([side, *caps])
        ball = _sphere_points(r, spacing_m)
        return np.vstack([side, ball[ball[:, 2] < 0] + [0, 0, -hz],
                          ball[ball[:, 2] > 0] + [0, 0, hz]])
    if geom_type == G.mjGEOM_SPHERE:
        return _sphere_points(float(size[0]), spacing_m)
    raise ValueError(f"no surface sampler for geom type {geom_type}")


def _sphere_points(r: float, spacing_m: float) -> np.ndarray:
    n = max(12, int(np.ceil(4 * np.pi * r * r / spacing_m**2)))
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return r * np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi),
                         np.cos(phi)], axis=1)


SELF_MARGIN_M = 0.02
"""The rover's own boxes are grown by this much before its points are left out."""


def rover_geoms(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) bool: the geoms of the rover's own body (its kinematic tree)."""
    return model.body_rootid[model.geom_bodyid] == model.body("rover").id


def rover_boxes(model: mujoco.MjModel, data: mujoco.MjData) -> list[SelfBox]:
    """Boxes around every geom of the rover's own body, in its current state (the rover
    knows its own shape and joint positions; nothing else of the model is read)."""
    boxes = []
    for g in np.nonzero(rover_geoms(model))[0]:
        R = data.geom_xmat[g].reshape(3, 3)
        centre_local = model.geom_aabb[g, :3]
        boxes.append(SelfBox(data.geom_xpos[g] + R @ centre_local, R.copy(),
                             model.geom_aabb[g, 3:] + SELF_MARGIN_M))
    return boxes


def wheel_plane(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[float, float, float]:
    """``(a, b, c)`` of the plane ``z = a x + b y + c`` through the lowest points of the
    rover's wheels: the ground it stands on, as the rover knows it."""
    wheels = [g for g in range(model.ngeom) if (model.geom(g).name or "").startswith("wheel_")]
    pts = []
    for g in wheels:
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]  # a cylinder's axis
        down = np.array([0.0, 0.0, -1.0]) - axis * -axis[2]
        down /= max(np.linalg.norm(down), 1e-9)
        pts.append(data.geom_xpos[g] + model.geom_size[g, 0] * down)
    P = np.array(pts)
    A = np.c_[P[:, 0], P[:, 1], np.ones(len(P))]
    a, b, c = np.linalg.lstsq(A, P[:, 2], rcond=None)[0]
    return float(a), float(b), float(c)


def perceived_ground(model: mujoco.MjModel, data: mujoco.MjData, tube: TubeGeometry,
                     left: Frame, right: Frame) -> PerceivedGround:
    """The perceived ground of a rectified NavCam pair's frames (taken in the rover's
    state ``data``), for a tube model."""
    emap = perceive_ground(left, right, rover=rover_boxes(model, data),
                           rover_plane=wheel_plane(model, data))
    return PerceivedGround(emap, model, tube_radius_m=tube.radius_m,
                           tube_half_length_m=tube.length_m / 2)
