"""Scene assembly: one validated scenario + one seed -> one MuJoCo world.

:func:`build_scene` samples the scenario's ranges, generates the ground,
scatters rocks, drops the tubes and lets physics settle them, then adds what
depends on where they came to rest (dust film, sand drifts, occluding
rocks) and compiles the final model with ``mujoco.MjSpec``.

Randomness: one :class:`numpy.random.SeedSequence` per (seed, scenario), split into
independent streams (terrain, rocks, tubes, looks), so the same scenario and
seed always give the same world, and a change to one part of a scenario does
not reshuffle the others. The scenario's name is part of the root
(:func:`scene_seed_sequence`): seed S of ``nominal`` and seed S of ``dusty`` are two
independent scenes. Scenarios that set the same ``seed_group`` share their draws
instead (paired layouts, for sweeps over one condition).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from sim import rover as rover_mod
from sim.camera import CameraModel, T_world_cam_from_mujoco, intrinsics_from_fovy
from sim.errors import SceneBuildError
from sim.physics import check_physics
from sim.scenario import Scenario
from sim.terrain import (
    Rock,
    Terrain,
    TerrainParams,
    drift_mesh,
    generate_terrain,
    rock_colour,
    rock_shape,
)
from sim.transforms import make_T, mat_to_quat, rot_x, rot_z
from sim.tube import TITANIUM_RGB, Mesh, TubeGeometry, dust_texture

# Segmentation labels (int32 ids in segmentation images).
LABEL_SKY = 0
LABEL_TERRAIN = 1
LABEL_ROCK = 2
LABEL_ROVER = 3
LABEL_TUBE0 = 10
"""Tube i has label ``LABEL_TUBE0 + i``."""

TUBE_VISUAL_GROUP = 1
"""Geom group of the tubes' visual meshes; everything else visible is in group 2."""

ROVER_FOOTPRINT_M = (-0.70, -0.55, 0.62, 0.55)
"""x0, y0, x1, y1 kept free of rocks and levelled: chassis, wheels, stowed arm."""

GRIPPER_CORRIDOR_M = (0.055, 0.085)
"""Half-extents (along the tube axis, across it) of the vertical corridor the open
gripper descends through over a tube's centre; occluding rocks stay out of it."""

_SETTLE_MAX_S = 4.0
_SETTLE_SPEED = 2e-3  # m/s and rad/s (x tube length) below which a tube is at rest


@dataclass(frozen=True)
class TubeParams:
    """A tube's sampled drop pose and looks."""

    x: float
    y: float
    yaw: float
    roll: float
    dust: float
    burial: float
    burial_from_seal: bool
    occlusion: float
    occlude_seal_end: bool


@dataclass(frozen=True)
class SceneParams:
    """Everything sampled from a scenario for one seed."""

    seed: int
    terrain: TerrainParams
    tubes: tuple[TubeParams, ...]
    sun_elevation_deg: float
    sun_azimuth_deg: float
    navcam: rover_mod.NavcamRig
    wrist: rover_mod.WristCam
    geometry: TubeGeometry


@dataclass
class Tube:
    """A tube in a built world.

    Attributes:
        index: position in ``World.tubes``; label ``LABEL_TUBE0 + index``.
        name: body name ('tube_0', ...).
        body_id: MuJoCo body id.
        T_world_tube_rest: (4, 4) pose after settling.
        dust, burial, occlusion_target: what the scenario asked for this tube.
    """

    index: int
    name: str
    body_id: int
    T_world_tube_rest: np.ndarray
    dust: float
    burial: float
    occlusion_target: float

    @property
    def label(self) -> int:
        return LABEL_TUBE0 + self.index


@dataclass
class World:
    """A built scene: the MuJoCo model and state plus the ground truth behind it.

    ``data`` starts in the ``stow`` keyframe (arm folded, tubes at rest).
    Geometry-derived truth (tube poses, camera models) is read from ``data``,
    so it follows the arm and the tubes as the simulation runs.
    """

    scenario: Scenario
    seed: int
    params: SceneParams
    model: mujoco.MjModel
    data: mujoco.MjData
    terrain: Terrain
    tubes: list[Tube]
    rocks: list[Rock]
    geom_labels: np.ndarray  # (ngeom,) int32 label of each geom
    camera_sizes: dict[str, tuple[int, int]]  # name -> (width, height)
    geometry: TubeGeometry
    label_names: dict[int, str] = field(default_factory=dict)
    _textures_written: bool = field(default=False, repr=False)

    # -- drawing -----------------------------------------------------------------------
    def ensure_textures(self) -> None:
        """Writes the regolith images into the model's textures if they are not there yet.

        A world is built with its ground textures black (making them is most of a build,
        and physics never reads them); whatever draws it (:class:`sim.Renderer` when bound,
        a bare ``mujoco.Renderer``) calls this first. The images are the same bytes an
        eager build gave (their random stream is drawn at the same point of the build).
        """
        if self._textures_written:
            return
        for k, patch in enumerate(self.terrain.textures):
            tid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_TEXTURE, f"regolith_{k}")
            adr = int(self.model.tex_adr[tid])
            img = patch.image
            self.model.tex_data[adr:adr + img.size] = img.reshape(-1)
        self._textures_written = True

    # -- state -------------------------------------------------------------------------
    def reset(self, keyframe: str = "stow") -> None:
        """Restores a keyframe ('stow' or 'home'): tubes at rest, arm in that pose."""
        key = self.model.key(keyframe).id
        mujoco.mj_resetDataKeyframe(self.model, self.data, key)
        mujoco.mj_forward(self.model, self.data)

    def set_arm_pose(self, pose: str) -> None:
        """Moves the arm kinematically to a named pose (no physics), e.g. for rendering."""
        q = rover_mod.arm_qpos(pose)
        for name, value in zip((*rover_mod.ARM_JOINTS, *rover_mod.FINGER_JOINTS), q,
                               strict=True):
            self.data.joint(name).qpos[0] = value
        self.data.ctrl[:len(q)] = q
        mujoco.mj_forward(self.model, self.data)

    def set_arm_q(self, q: np.ndarray) -> None:
        """Moves the six arm joints kinematically to ``q`` (radians; no physics)."""
        q = np.asarray(q, dtype=float).reshape(len(rover_mod.ARM_JOINTS))
        for name, value in zip(rover_mod.ARM_JOINTS, q, strict=True):
            self.data.joint(name).qpos[0] = value
        self.data.ctrl[:len(q)] = q
        mujoco.mj_forward(self.model, self.data)

    # -- truth -------------------------------------------------------------------------
    def tube_pose(self, index: int) -> np.ndarray:
        """(4, 4) current ``T_world_tube`` of tube ``index``."""
        b = self.tubes[index].body_id
        return make_T(self.data.xmat[b].reshape(3, 3), self.data.xpos[b])

    def camera_model(self, name: str) -> CameraModel:
        """Pinhole model (OpenCV convention) of a camera in the current state."""
        if name not in self.camera_sizes:
            raise KeyError(f"unknown camera {name!r}; cameras: {', '.join(self.camera_sizes)}")
        cam_id = self.model.camera(name).id
        width, height = self.camera_sizes[name]
        K = intrinsics_from_fovy(float(self.model.cam_fovy[cam_id]), width, height)
        T = T_world_cam_from_mujoco(self.data.cam_xpos[cam_id], self.data.cam_xmat[cam_id])
        return CameraModel(name, K, T, width, height)

    def tube_geom_ids(self, index: int) -> np.ndarray:
        return np.flatnonzero(self.model.geom_bodyid == self.tubes[index].body_id)


def scene_seed_sequence(scenario: Scenario, seed: int) -> np.random.SeedSequence:
    """The root of every random draw of the scene of ``scenario`` and ``seed``.

    It holds the seed and a stable 64-bit hash of the scenario's ``seed_group`` (its
    name unless the file sets one), so two scenarios give independent scenes for the
    same seed unless they share a group on purpose.
    """
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
        raise SceneBuildError(f"seed must be a non-negative integer, got {seed!r}")
    group = scenario.seed_group or scenario.name
    key = int.from_bytes(hashlib.sha256(group.encode("utf-8")).digest()[:8], "little")
    return np.random.SeedSequence([int(seed), key])


def sample_params(scenario: Scenario, seed: int) -> SceneParams:
    """Draws one concrete scene description from a scenario."""
    streams = scene_seed_sequence(scenario, seed).spawn(4)
    rng = np.random.default_rng(streams[0])
    t = scenario.terrain

    def u(r: tuple[float, float], g: np.random.Generator = rng) -> float:
        return float(g.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])

    n_craters = int(rng.integers(t.craters.count[0], t.craters.count[1] + 1))
    craters = []
    for _ in range(n_craters):
        # Keep craters off the rover and out from under the tubes' region centre.
        for _attempt in range(50):
            cx = float(rng.uniform(t.x_range_m[0] + 0.5, t.x_range_m[1] - 0.5))
            cy = float(rng.uniform(t.y_range_m[0] + 0.5, t.y_range_m[1] - 0.5))
            radius = u(t.craters.radius_m)
            if not _rect_near(ROVER_FOOTPRINT_M, cx, cy, radius + 0.4):
                craters.append((cx, cy, radius))
                break
    terrain = TerrainParams(
        x_range_m=t.x_range_m, y_range_m=t.y_range_m, resolution_m=t.resolution_m,
        roughness_m=u(t.roughness_m), undulation_wavelength_m=u(t.undulation_wavelength_m),
        ripple_amplitude_m=u(t.ripples.amplitude_m), ripple_wavelength_m=u(t.ripples.wavelength_m),
        ripple_direction_rad=float(np.radians(u(t.ripples.direction_deg))),
        craters=tuple(craters), texture_px=t.texture_px,
        detail_rect_m=(t.detail_region_x_m[0], t.detail_region_y_m[0], t.detail_region_x_m[1],
                       t.detail_region_y_m[1]),
        detail_texture_px=t.detail_texture_px, level_rect_m=ROVER_FOOTPRINT_M)

    trng = np.random.default_rng(streams[2])
    tc = scenario.tubes
    count = int(trng.integers(tc.count[0], tc.count[1] + 1))
    positions: list[tuple[float, float]] = []
    for i in range(count):
        for _attempt in range(500):
            x, y = u(tc.region_x_m, trng), u(tc.region_y_m, trng)
            if all(np.hypot(x - px, y - py) >= tc.min_separation_m for px, py in positions):
                positions.append((x, y))
                break
        else:
            raise SceneBuildError(
                f"scenario {scenario.name!r}: cannot place tube {i + 1} of {count} at least "
                f"tubes.min_separation_m={tc.min_separation_m} m from the others inside "
                f"tubes.region_x_m={list(tc.region_x_m)}, region_y_m={list(tc.region_y_m)}; "
                "widen the region, lower the count or the separation")
    tubes = tuple(
        TubeParams(x=x, y=y, yaw=float(trng.uniform(-np.pi, np.pi)),
                   roll=float(trng.uniform(-np.pi, np.pi)), dust=u(tc.dust, trng),
                   burial=u(tc.burial, trng), burial_from_seal=bool(trng.random() < 0.5),
                   occlusion=u(tc.occlusion, trng), occlude_seal_end=bool(trng.random() < 0.5))
        for x, y in positions)

    srng = np.random.default_rng(streams[3])
    geometry_overrides = {k: v for k, v in tc.geometry.model_dump().items() if v is not None}
    nav = scenario.navcam.resolved()
    return SceneParams(
        seed=int(seed), terrain=terrain, tubes=tubes,
        sun_elevation_deg=u(scenario.sun.elevation_deg, srng),
        sun_azimuth_deg=u(scenario.sun.azimuth_deg, srng),
        navcam=rover_mod.NavcamRig(height_m=nav["height_m"], baseline_m=nav["baseline_m"],
                                   tilt_deg=nav["tilt_deg"], fovy_deg=scenario.navcam.fovy_deg,
                                   width=scenario.navcam.width, height=scenario.navcam.height),
        wrist=rover_mod.WristCam(fovy_deg=scenario.wrist_camera.fovy_deg,
                                 width=scenario.wrist_camera.width,
                                 height=scenario.wrist_camera.height),
        geometry=TubeGeometry(**geometry_overrides))


def build_scene(scenario: Scenario, seed: int) -> World:
    """Builds the world of one scenario and seed.

    Args:
        scenario: a validated scenario (see :func:`sim.load_scenario`).
        seed: non-negative integer; the same seed gives the same world.

    Returns:
        A :class:`World` in the ``stow`` keyframe.

    Raises:
        SceneBuildError: the scenario cannot be realised (no room for the tubes,
            a tube would not come to rest).
    """
    params = sample_params(scenario, seed)
    streams = scene_seed_sequence(scenario, seed).spawn(8)[4:]
    terrain = generate_terrain(params.terrain, np.random.default_rng(streams[0]),
                               sun_direction(params.sun_elevation_deg, params.sun_azimuth_deg))
    rocks = _scatter_rocks(scenario, params, terrain, np.random.default_rng(streams[1]))
    rest_poses = _settle_tubes(scenario, params, terrain, rocks)
    looks_rng = np.random.default_rng(streams[2])
    occluders = _place_occluders(params, terrain, rest_poses, rocks, looks_rng)
    rocks = rocks + occluders
    return _assemble(scenario, params, terrain, rocks, rest_poses, looks_rng)


# -- rocks ----------------------------------------------------------------------------------

def _rect_near(rect: tuple[float, float, float, float], x: float, y: float, margin: float) -> bool:
    x0, y0, x1, y1 = rect
    return x0 - margin <= x <= x1 + margin and y0 - margin <= y <= y1 + margin


def _scatter_rocks(scenario: Scenario, params: SceneParams, terrain: Terrain,
                   rng: np.random.Generator) -> list[Rock]:
    rc = scenario.rocks
    area = (terrain.x1 - terrain.x0) * (terrain.y1 - terrain.y0)
    density = float(rng.uniform(*rc.density_per_m2))
    n = int(rng.poisson(density * area))
    d_min, d_max = rc.size_m
    # Truncated power law on sizes: N(>D) ~ D^-k.
    k = rc.size_exponent
    uu = rng.random(n)
    sizes = (d_min**-k - uu * (d_min**-k - d_max**-k)) ** (-1 / k)
    dust_lo, dust_hi = rc.dust
    placed = []
    for size in sizes:
        x = float(rng.uniform(terrain.x0 + 0.2, terrain.x1 - 0.2))
        y = float(rng.uniform(terrain.y0 + 0.2, terrain.y1 - 0.2))
        if _rect_near(ROVER_FOOTPRINT_M, x, y, size / 2 + 0.03):
            continue
        if any(np.hypot(x - t.x, y - t.y) < rc.clear_radius_m + size / 2 for t in params.tubes):
            continue
        verts = rock_shape(float(size), rng)
        R = rot_z(rng.uniform(-np.pi, np.pi)) @ rot_x(rng.normal(0, 0.15))
        v_world = verts @ R.T
        sink = rng.uniform(0.2, 0.45) * (v_world[:, 2].max() - v_world[:, 2].min())
        rgb = rock_colour(rng, float(rng.uniform(dust_lo, dust_hi)))
        placed.append((x, y, float(size), verts, R, v_world[:, 2].min(), sink, rgb))
    if not placed:
        return []
    # The ground under every rock in one call (the draws above do not depend on it).
    ground = terrain.height_at([r[0] for r in placed], [r[1] for r in placed])
    return [Rock(verts, np.array([x, y, float(z_ground - v_min - sink)]), mat_to_quat(R), rgb,
                 size)
            for (x, y, size, verts, R, v_min, sink, rgb), z_ground in zip(placed, ground,
                                                                          strict=True)]


# -- settling -------------------------------------------------------------------------------

def _add_ground(spec: mujoco.MjSpec, terrain: Terrain, *, collision_group: int) -> None:
    h = terrain.heights_m
    z_min = float(h.min())
    z_range = max(float(h.max()) - z_min, 1e-3)
    rows, cols = h.shape
    hf = spec.add_hfield(name="ground", nrow=rows, ncol=cols,
                         size=[(terrain.x1 - terrain.x0) / 2, (terrain.y1 - terrain.y0) / 2,
                               z_range, 0.1])
    hf.userdata = ((h - z_min) / z_range).ravel().tolist()
    spec.worldbody.add_geom(
        name="ground", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="ground",
        pos=[(terrain.x0 + terrain.x1) / 2, (terrain.y0 + terrain.y1) / 2, z_min],
        group=collision_group, rgba=[0.5, 0.35, 0.25, 1], friction=[0.8, 0.005, 0.002],
        condim=3)


def _add_rock_geoms(spec: mujoco.MjSpec, rocks: list[Rock], *, visual: bool) -> None:
    for i, rock in enumerate(rocks):
        spec.add_mesh(name=f"rock_{i}", uservert=rock.vertices.ravel().tolist())
        geom = spec.worldbody.add_geom(
            name=f"rock_{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"rock_{i}",
            pos=rock.pos.tolist(), quat=rock.quat.tolist(), friction=[0.9, 0.005, 0.002],
            group=2 if visual else 3)
        if visual:
            geom.rgba = [*rock.rgb.tolist(), 1.0]


def _tube_drop_pose(geometry: TubeGeometry, tp: TubeParams, terrain: Terrain) -> np.ndarray:
    """Lying pose just above the ground, axis horizontal along ``yaw``."""
    # Tube +Z along the horizontal direction yaw; roll about the tube's own axis.
    R = rot_z(tp.yaw) @ _R_horizontal() @ rot_z(tp.roll)
    ground = terrain.max_height_in(tp.x, tp.y, geometry.length_m / 2)
    z = ground + geometry.cap_radius_m + 0.004
    return make_T(R, np.array([tp.x, tp.y, z]))


def _R_horizontal() -> np.ndarray:
    """Rotation laying the tube's +Z along world +X (tube +X points down, +Y stays +Y)."""
    return np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _add_tube_body(spec: mujoco.MjSpec, index: int, geometry: TubeGeometry, T: np.ndarray,
                   *, collision_group: int) -> mujoco.MjsBody:
    body = spec.worldbody.add_body(name=f"tube_{index}", pos=T[:3, 3].tolist(),
                                   quat=mat_to_quat(T[:3, :3]).tolist())
    body.add_freejoint(name=f"tube_{index}")
    body.explicitinertial = True
    # ipos/iquat must be set explicitly: left alone they take the body's pos/quat.
    body.ipos = [0.0, 0.0, 0.0]
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.mass = geometry.mass_kg
    body.inertia = geometry.inertia_diag.tolist()
    for g in geometry.collision_geoms():
        body.add_geom(
            name=f"tube_{index}_{g['name']}",
            type=(mujoco.mjtGeom.mjGEOM_CAPSULE if g["type"] == "capsule"
                  else mujoco.mjtGeom.mjGEOM_CYLINDER),
            size=list(g["size"]), pos=list(g["pos"]), group=collision_group,
            # condim 6: rolling resistance (regolith deforms under a rolling tube,
            # which holds it on slopes up to ~atan(0.002 / r) = 14 deg).
            rgba=[0.9, 0.9, 0.9, 1], friction=[0.6, 0.005, 0.002], condim=6,
            solref=[0.004, 1], solimp=[0.95, 0.99, 0.001, 0.5, 2], density=0)
    return body


def _physics_options(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    spec.option.gravity = [0.0, 0.0, -scenario.physics.gravity_m_s2]
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10
    # Soft friction lets a resting tube creep down a slope (~0.2 mm/s); the
    # no-slip pass enforces the friction cones exactly, so a tube at rest stays put.
    spec.option.noslip_iterations = 5


def _settle_tubes(scenario: Scenario, params: SceneParams, terrain: Terrain,
                  rocks: list[Rock]) -> list[np.ndarray]:
    """Drops the tubes on the ground (physics only, no rover) and returns their rest poses."""
    spec = mujoco.MjSpec()
    spec.modelname = "settle"
    _physics_options(spec, scenario)
    _add_ground(spec, terrain, collision_group=0)
    near = [r for r in rocks if any(np.hypot(r.pos[0] - t.x, r.pos[1] - t.y) < 0.6 + r.size_m
                                    for t in params.tubes)]
    _add_rock_geoms(spec, near, visual=False)
    drops = [_tube_drop_pose(params.geometry, tp, terrain) for tp in params.tubes]
    for i, T in enumerate(drops):
        _add_tube_body(spec, i, params.geometry, T, collision_group=0)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    steps = int(_SETTLE_MAX_S / model.opt.timestep)
    L = params.geometry.length_m
    rest_count = 0
    for step in range(steps):
        mujoco.mj_step(model, data)
        if step % 25:
            continue
        v = data.qvel.reshape(-1, 6)
        speed = np.abs(v[:, :3]).max() + np.abs(v[:, 3:]).max() * L / 2
        rest_count = rest_count + 1 if speed < _SETTLE_SPEED and data.time > 0.3 else 0
        if rest_count >= 4:
            break
    else:
        raise SceneBuildError(
            f"scenario {scenario.name!r}, seed {params.seed}: the tubes did not come to rest "
            f"within {_SETTLE_MAX_S} s (max speed {speed:.3f} m/s); try another seed")
    # A reset on instability would leave the tubes at their drop poses: refuse that scene.
    check_physics(data, f"scenario {scenario.name!r}, seed {params.seed}: settling the tubes")
    poses = []
    for i in range(len(params.tubes)):
        b = model.body(f"tube_{i}").id
        poses.append(make_T(data.xmat[b].reshape(3, 3).copy(), data.xpos[b].copy()))
    return poses


# -- occluders ------------------------------------------------------------------------------

def navcam_centre_world(params: SceneParams) -> np.ndarray:
    """Midpoint of the NavCam pair in the world frame at reset (the rover is the world)."""
    return np.array([-0.10 + 0.06, 0.0, params.navcam.height_m])


def _tube_surface_samples(geometry: TubeGeometry, T: np.ndarray, n_s: int = 24,
                          n_t: int = 16) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(geometry.z_tip + 0.004, geometry.z_top - 0.002, n_s)
    th = np.linspace(0, 2 * np.pi, n_t, endpoint=False)
    S, TH = np.meshgrid(s, th)
    r = geometry.radius_m
    p = np.stack([r * np.cos(TH), r * np.sin(TH), S], axis=-1).reshape(-1, 3)
    n = np.stack([np.cos(TH), np.sin(TH), np.zeros_like(TH)], axis=-1).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3], n @ T[:3, :3].T


def _visible_fraction_estimate(points: np.ndarray, normals: np.ndarray, cams: list[np.ndarray],
                               hull_eq: np.ndarray) -> float:
    """Area-weighted share of front-facing tube samples whose ray to the camera misses the hull."""
    fractions = []
    for c in cams:
        to_cam = c - points
        dist = np.linalg.norm(to_cam, axis=1)
        dirs = to_cam / dist[:, None]
        w = np.einsum("ij,ij->i", normals, dirs)
        front = w > 0
        if not front.any():
            continue
        p, d, ww = points[front], dirs[front], w[front] / dist[front] ** 2
        # Ray p + t d, t in (0, dist): clip against each half-space a.x + b <= 0.
        a, b = hull_eq[:, :3], hull_eq[:, 3]
        num = -(p @ a.T + b)  # (N, F)
        den = d @ a.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        t_enter = np.where(den < 0, t, -np.inf).max(axis=1)
        t_exit = np.where(den > 0, t, np.inf).min(axis=1)
        outside_parallel = ((den == 0) & (num < 0)).any(axis=1)
        blocked = (t_enter < t_exit) & (t_exit > 0) & ~outside_parallel
        fractions.append(float((ww * ~blocked).sum() / ww.sum()))
    return float(np.mean(fractions)) if fractions else 1.0


def _place_occluders(params: SceneParams, terrain: Terrain, rest_poses: list[np.ndarray],
                     rocks: list[Rock], rng: np.random.Generator) -> list[Rock]:
    """Rocks placed on purpose so the NavCams see only part of a tube.

    Each occluder sits on the camera side of one end of the tube, clear of the
    grasp zone around the tube's centre (so the jaws still fit) and not
    touching the tube. A small random search picks size and placement whose
    estimated visible fraction is closest to the scenario's target; the real
    visible fraction is measured by rendering (see :mod:`sim.truth`).
    """
    g = params.geometry
    centre_cam = navcam_centre_world(params)
    half_b = params.navcam.baseline_m / 2
    cams = [centre_cam + [0, half_b, 0], centre_cam - [0, half_b, 0]]
    out: list[Rock] = []
    for tp, T in zip(params.tubes, rest_poses, strict=True):
        if tp.occlusion <= 0:
            continue
        pts, nrm = _tube_surface_samples(g, T)
        axis = T[:3, 2]
        centre = T[:3, 3]
        end_sign = 1.0 if tp.occlude_seal_end else -1.0
        to_cam = centre_cam - centre
        to_cam[2] = 0
        to_cam /= np.linalg.norm(to_cam)
        axis_h = axis.copy()
        axis_h[2] = 0
        axis_h /= max(np.linalg.norm(axis_h), 1e-9)
        lateral = np.array([-axis_h[1], axis_h[0], 0.0])
        if np.dot(lateral, to_cam) < 0:
            lateral = -lateral
        target = 1.0 - tp.occlusion
        best = None
        for _ in range(300):
            size = float(rng.uniform(0.07, 0.26))
            verts = rock_shape(size, rng) * np.array([1.0, 1.0, rng.uniform(1.3, 1.9)])
            R = rot_z(rng.uniform(-np.pi, np.pi))
            v = verts @ R.T
            half = np.abs(v[:, :2]).max()
            # Toward the cameras from a point on the tube's chosen half, clear of the
            # gripper's corridor over the centre (checked below).
            s = end_sign * rng.uniform(0.0, 1.0) * g.length_m / 2
            dist = g.cap_radius_m + half + rng.uniform(0.004, 0.12)
            mix = rng.uniform(0.0, 1.0)
            direction = mix * lateral + (1 - mix) * to_cam
            direction /= np.linalg.norm(direction)
            xy = centre[:2] + s * axis_h[:2] + direction[:2] * dist
            ground = terrain.height_at(xy[0], xy[1])
            sink = rng.uniform(0.1, 0.25) * (v[:, 2].max() - v[:, 2].min())
            pos = np.array([xy[0], xy[1], ground - v[:, 2].min() - sink])
            hull_world = v + pos
            if not _clear_of_tube(hull_world, T, g):
                continue
            hull = ConvexHull(hull_world)
            vis = _visible_fraction_estimate(pts, nrm, cams, hull.equations)
            score = abs(vis - target)
            if best is None or score < best[0]:
                best = (score, Rock(verts, pos, mat_to_quat(R),
                                    rock_colour(rng, float(rng.uniform(0.2, 0.6))), size,
                                    occluder=True))
        if best is not None:
            out.append(best[1])
    return out


def _clear_of_tube(hull_world: np.ndarray, T: np.ndarray, g: TubeGeometry) -> bool:
    """True when a rock keeps off the tube and out of the gripper's way.

    The gripper comes straight down over the tube's centre with its jaws across
    the axis, so the whole vertical corridor above the grasp must stay free.
    Checks the hull's vertices and points halfway to its centroid (so a face
    cannot cut through a zone whose corners all lie outside it).
    """
    c = hull_world.mean(axis=0)
    pts = np.concatenate([hull_world, c + 0.5 * (hull_world - c)])
    p = (pts - T[:3, 3]) @ T[:3, :3]  # tube frame
    on_tube = (np.abs(p[:, 2]) < g.length_m / 2 + 0.006) & \
        (np.hypot(p[:, 0], p[:, 1]) < g.cap_radius_m + 0.004)
    axis_h = np.array([T[0, 2], T[1, 2], 0.0])
    axis_h /= max(np.linalg.norm(axis_h), 1e-9)
    across_h = np.array([-axis_h[1], axis_h[0], 0.0])
    rel = pts - T[:3, 3]
    in_corridor = (np.abs(rel @ axis_h) < GRIPPER_CORRIDOR_M[0]) & \
        (np.abs(rel @ across_h) < GRIPPER_CORRIDOR_M[1])
    return not (on_tube.any() or in_corridor.any())


# -- the final model ------------------------------------------------------------------------

def _add_mesh_geom(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str, mesh: Mesh,
                   material: str, group: int = 2, **geom_kwargs) -> None:
    m = spec.add_mesh(name=name, uservert=mesh.vertices.ravel().tolist(),
                      usernormal=mesh.normals.ravel().tolist(),
                      usertexcoord=mesh.texcoords.ravel().tolist(),
                      userface=mesh.faces.ravel().tolist())
    m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    parent.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name,
                    material=material, group=group, contype=0, conaffinity=0, density=0,
                    **geom_kwargs)


def _add_texture(spec: mujoco.MjSpec, name: str, image: np.ndarray | None,
                 size_px: tuple[int, int] | None = None) -> None:
    """An RGB texture of ``image``, or, with ``image`` None, a black one of ``size_px``
    (height, width) whose bytes :meth:`World.ensure_textures` writes in later."""
    h, w = image.shape[:2] if image is not None else size_px
    tex = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h,
                           nchannel=3)
    tex.data = np.ascontiguousarray(image).tobytes() if image is not None else bytes(h * w * 3)


def _assemble(scenario: Scenario, params: SceneParams, terrain: Terrain, rocks: list[Rock],
              rest_poses: list[np.ndarray], rng: np.random.Generator) -> World:
    spec = rover_mod.load_rover_spec(params.navcam, params.wrist)
    spec.modelname = f"fetchbench_{scenario.name}_{params.seed}"
    _physics_options(spec, scenario)
    g = params.geometry

    # Ground: heightfield collides (group 3, hidden); a textured mesh is drawn.
    _add_ground(spec, terrain, collision_group=3)
    for k, patch in enumerate(terrain.textures):  # made when the world is first drawn
        _add_texture(spec, f"regolith_{k}", patch.image if patch.is_made else None,
                     patch.size_px)
        mat = spec.add_material(name=f"regolith_{k}", specular=0.05, shininess=0.05)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"regolith_{k}"
    for mesh, k in terrain.meshes():
        _add_mesh_geom(spec, spec.worldbody, f"ground_visual_{k}", mesh, f"regolith_{k}")

    _add_rock_geoms(spec, rocks, visual=True)

    # Tubes at rest, with their dust film and any sand drift.
    spec.add_material(name="tube_cap", rgba=[*TITANIUM_RGB.tolist(), 1], specular=0.8,
                      shininess=0.7)
    tubes: list[Tube] = []
    for i, (tp, T) in enumerate(zip(params.tubes, rest_poses, strict=True)):
        body = _add_tube_body(spec, i, g, T, collision_group=3)
        up_tube = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        _add_texture(spec, f"tube_{i}_dust", dust_texture(tp.dust, up_tube, rng, g))
        m = spec.add_material(name=f"tube_{i}_coat", specular=0.35 * (1 - 0.7 * tp.dust),
                              shininess=0.5)
        m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"tube_{i}_dust"
        # Tubes draw in group 1 (the rest in 2) so truth can render them alone.
        _add_mesh_geom(spec, body, f"tube_{i}_body_visual", g.body_mesh(), f"tube_{i}_coat",
                       group=TUBE_VISUAL_GROUP)
        _add_mesh_geom(spec, body, f"tube_{i}_cap_visual", g.cap_mesh(), "tube_cap",
                       group=TUBE_VISUAL_GROUP)
        if tp.burial > 0:
            drift, k = drift_mesh(terrain, T, g.length_m, g.radius_m, tp.burial,
                                  tp.burial_from_seal, rng)
            _add_mesh_geom(spec, spec.worldbody, f"drift_{i}", drift, f"regolith_{k}")
        tubes.append(Tube(i, f"tube_{i}", -1, T, tp.dust, tp.burial, tp.occlusion))

    _add_sun_and_sky(spec, params)
    nav, wr = params.navcam, params.wrist
    spec.visual.global_.offwidth = max(nav.width, wr.width)
    spec.visual.global_.offheight = max(nav.height, wr.height)
    spec.visual.quality.shadowsize = scenario.render.shadow_size
    spec.visual.quality.offsamples = scenario.render.msaa_samples
    spec.stat.extent = 3.0
    spec.stat.center = [1.5, 0.0, 0.0]
    # The sun's shadow map spans +-shadowclip*extent = +-2.1 m around the workspace:
    # ~1 mm texels at 4096, so the arm's and the tube's shadows have clean edges.
    spec.visual.map.shadowclip = 0.7
    spec.visual.map.znear = 0.01  # x extent = 3 cm: the wrist camera comes close
    spec.visual.map.zfar = 30.0

    # Keyframes: tubes at rest, arm stowed or at home.
    qpos_tubes = np.concatenate([np.r_[T[:3, 3], mat_to_quat(T[:3, :3])] for T in rest_poses])
    for name in ("stow", "home"):
        q_arm = rover_mod.arm_qpos(name)
        spec.add_key(name=name, qpos=np.r_[q_arm, qpos_tubes].tolist(), ctrl=q_arm.tolist())

    try:
        model = spec.compile()
    except ValueError as exc:
        raise SceneBuildError(f"scenario {scenario.name!r}, seed {params.seed}: MuJoCo could not "
                              f"compile the scene: {exc}") from exc
    data = mujoco.MjData(model)
    for t in tubes:
        t.body_id = model.body(t.name).id
    world = World(
        scenario=scenario, seed=params.seed, params=params, model=model, data=data,
        terrain=terrain, tubes=tubes, rocks=rocks,
        geom_labels=_geom_labels(model, tubes),
        camera_sizes={"navcam_left": (nav.width, nav.height),
                      "navcam_right": (nav.width, nav.height), "wrist": (wr.width, wr.height)},
        geometry=g,
        label_names={LABEL_SKY: "sky", LABEL_TERRAIN: "terrain", LABEL_ROCK: "rock",
                     LABEL_ROVER: "rover", **{t.label: t.name for t in tubes}})
    world.reset("stow")
    return world


def _geom_labels(model: mujoco.MjModel, tubes: list[Tube]) -> np.ndarray:
    labels = np.full(model.ngeom, LABEL_ROVER, np.int32)
    tube_of_body = {t.body_id: t.label for t in tubes}
    for gid in range(model.ngeom):
        name = model.geom(gid).name
        body = int(model.geom_bodyid[gid])
        if body in tube_of_body:
            labels[gid] = tube_of_body[body]
        elif name.startswith(("ground", "drift_")):
            labels[gid] = LABEL_TERRAIN
        elif name.startswith("rock_"):
            labels[gid] = LABEL_ROCK
    return labels


def sun_direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector from the ground toward the sun (azimuth 0 = +X, 90 = +Y)."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _add_sun_and_sky(spec: mujoco.MjSpec, params: SceneParams) -> None:
    to_sun = sun_direction(params.sun_elevation_deg, params.sun_azimuth_deg)
    focus = np.array([1.6, 0.0, 0.0])
    # Exposure: a NavCam auto-exposes, so a low sun does not leave the ground black;
    # sunlit faces keep their contrast against the shadows.
    exposure = float(np.clip(np.sin(np.radians(40.0)) / max(to_sun[2], 1e-3), 1.0, 3.0))
    low = np.clip((params.sun_elevation_deg - 5) / 40, 0, 1)  # warmer light when low
    diffuse = exposure * np.array([1.0, 0.95 - 0.07 * (1 - low), 0.88 - 0.12 * (1 - low)])
    spec.worldbody.add_light(
        name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=True,
        pos=(focus + 8.0 * to_sun).tolist(), dir=(-to_sun).tolist(),
        diffuse=diffuse.tolist(), ambient=[0.0, 0.0, 0.0], specular=[0.25, 0.22, 0.2])
    # Diffuse skylight: the dusty sky fills shadows with a warm tint.
    spec.visual.headlight.active = 1
    spec.visual.headlight.ambient = (np.array([0.30, 0.25, 0.21]) * np.sqrt(exposure)).tolist()
    spec.visual.headlight.diffuse = [0.0, 0.0, 0.0]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.62, 0.47, 0.36],
                     rgb2=[0.86, 0.70, 0.54], width=256, height=1536)

