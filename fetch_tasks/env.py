"""``fetchbench/TubeFetch-v2``: pick a sample tube off the Martian ground.

Task:
    A parked rover looks at sample tubes lying in its arm's workspace. The agent
    sees the NavCam stereo pair and the wrist camera and answers with a grasp
    command: where the target tube is (centre and axis in the world frame). The
    environment plans a top-down grasp across that axis, drives the arm (joint
    position control), closes the parallel jaws against their force limit,
    lifts 0.15 m and holds for 1 s, all in MuJoCo contact physics. By default
    the episode ends after that one step.

    With ``wrist_looks=N`` (N >= 1) the agent may first look: a look command
    moves the arm (physically) to the look pose above a pose and returns the wrist
    camera's frame from there; up to N looks (a refused pose does not count), then
    the grasp command. ``fetchbench run`` plays this environment
    (:func:`fetch_tasks.episode.run_episode`): an estimator as
    :class:`fetch_tasks.closed_loop.EstimatorAgent`, the oracle as the privileged
    :class:`fetch_tasks.closed_loop.OracleAgent`.

Randomisations (per world seed, from the scenario file):
    terrain relief, texture, rocks, tube count, placement, dust, burial and
    occluders, sun elevation and azimuth, NavCam rig (by scenario).

Success:
    at the end of the hold the target tube (the true tube nearest the commanded
    centre) is at least 0.10 m above its resting height and touches both finger
    pads. It can rise only by friction between the pads and the tube.

Observations (``gymnasium.spaces.Dict``, keys sorted):
    ``joints``        float32 (8,): arm joint positions (6, rad) then fingers (2, m).
    ``navcam_left``   uint8 (H, W, 3): left NavCam, arm stowed (default 960x1280).
    ``navcam_right``  uint8 (H, W, 3): right NavCam, same instant.
    ``wrist``         uint8 (h, w, 3): wrist camera with the arm at its ``home`` pose
                      over the workspace (default 480x640); the arm itself stays stowed.
    ``wrist_side``    uint8 (h, w, 3), with ``wrist_pair`` (v2): after a look on the
                      perceived ground, the second frame of the ground look there: the
                      wrist camera ``fetch_tasks.ground.WRIST_BASELINE_M`` (5 cm) to its
                      right, the arm back at the look pose since; with ``wrist`` a
                      stereo pair. Zeros when the look took none (the exact ground, a
                      refused sideways move, a second look from where the arm already
                      was) and at other steps.
    After ``step`` the images show the scene as the attempt left it.

Action (``Box`` float32 (6,), or (7,) with ``wrist_looks``):
    ``[x, y, z, ax, ay, az]``: tube centre (m, world frame; x in [0.5, 2.5],
    y in [-1, 1], z in [-0.3, 0.5]) and axis direction (normalised here; any
    sign: the grasp is symmetric about the jaws). With ``wrist_looks`` a 7th
    value: >= 0.5 looks at that pose (a look beyond the N-th grasps), < 0.5 grasps
    it. Every value must be finite (else :class:`InvalidActionError`, and the step
    does not count). The grasp is planned from
    where the arm is; grasping the very pose of the first look keeps the plan made
    for it. Poses are used in float64 as given (pass float64 to avoid rounding).

Reward:
    1.0 on success, else 0.0. ``terminated`` is True after the grasp (or a look
    that ends in a collision). With ``wrist_looks``, a pose the planner refuses
    before the arm has moved (``unreachable``, ``ik_failed``) does not end the
    episode: the arm stays stowed and another pose may be tried; ``truncated``
    after ``4 * (wrist_looks + 1)`` steps. A step after the episode ended (terminated
    or truncated) raises ``gymnasium.error.ResetNeeded``.

Info (deterministic for a given seed and actions):
    reset: ``world_seed``, ``n_tubes``, ``cameras`` (camera name -> ``K``,
    ``T_world_cam`` (OpenCV frame), ``width``, ``height``; the wrist camera's at
    the home pose its frame was taken from).
    grasp step: ``success``, ``failure`` (None or one of
    ``fetch_tasks.pickup.FAILURES``), ``detail``, ``target``, ``position_error_mm``,
    ``axis_error_deg``, ``lift_m``.
    look step: ``looked`` (the arm reached the look pose), ``cameras`` (the wrist
    camera where the frame was taken; ``wrist_side`` too when that frame holds one),
    and ``failure`` / ``detail`` when not.

Arguments (``gymnasium.make("fetchbench/TubeFetch-v2", **kwargs)``):
    ``scenario`` (str, default "nominal"): shipped name or path to a YAML file.
    ``render_mode`` (None | "rgb_array"): ``render()`` returns the three views side by side.
    ``wrist_looks`` (int, default 0): looks allowed before the grasp.
    ``wrist_pair`` (bool; v2's default True, v0's and v1's False): the observation holds
    ``wrist_side``.
    ``ground`` ("exact" | "perceived"; v1's and v2's default "perceived", v0's "exact"): what
    the planner knows of the ground and the rocks: an elevation map from the NavCam pair
    of the reset observation (:mod:`fetch_tasks.ground`; what an estimator under test
    plans on), or the simulator's exact world (what an oracle agent plans on).

    For a caller that runs many episodes (``fetchbench run``; keyword-only, none changes
    the task):

    ``frames`` (dict, default: every image at every phase): the images rendered into the
    observation at ``"reset"``, after a ``"look"`` and after a ``"grasp"`` (phase ->
    camera names; a missing phase renders all three). An image not rendered holds the
    last one rendered in the episode (zeros before), for an agent that reads only some
    (a NavCam frame costs about a second to render on a CPU).
    ``replan_after_look`` (bool, default False): a grasp after a look is re-planned from
    the look pose even at the very pose of the first look (``fetchbench run``'s rule).
    ``renderer`` (:class:`sim.render.Renderer`): render with this one (the caller's:
    ``close()`` leaves it open) instead of one made by the environment.
    ``step_hook`` (``f(world)`` after every control tick) and ``on_plan`` (``f(plan)``
    with every grasp plan made): what a recording logs.

Seeding:
    ``reset(seed=S)`` builds world seed ``S`` (the same scene ``fetchbench run``
    uses for seed S); ``reset()`` without a seed draws the world seed from the
    environment's generator. ``reset(options={"world": world})`` plays an already built
    :class:`sim.scene.World` of the environment's scenario instead (put back in its start
    state; ``seed``, if given, must be its seed).

Privileged state (for the episode's scoring, never for an agent): ``last_attempt``, the
:class:`fetch_tasks.pickup.PickupResult` of the last attempt (the one that ended the
episode, or the last refused pose; None before any), and ``ground_model``.

Version history:
    v0: initial version; ``wrist_looks`` and the ``cameras`` info added later (the
    default one-step task is unchanged); then ``ground`` (v0's default, "exact", is the
    earlier task).
    v1: the planner plans on the perceived ground by default (``ground="perceived"``),
    as ``fetchbench run`` does for the learned estimator.
    v2: a look's observation holds the ground look's second wrist frame (``wrist_side``,
    ``wrist_pair=True``), as ``fetchbench run`` gives it to an estimator.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

import sim
from fetch_tasks.ground import GROUNDS, ExactGround, perceived_ground
from fetch_tasks.metrics import pose_errors
from fetch_tasks.pickup import Pickup, PickupResult
from perception.estimate import TubeEstimate
from sim.render import Frame, Renderer
from sim.rover import ARM_JOINTS, FINGER_JOINTS
from sim.scenario import Scenario
from sim.scene import World
from sim.snapshot import montage

ACTION_LOW = np.array([0.5, -1.0, -0.3, -1.0, -1.0, -1.0], np.float32)
ACTION_HIGH = np.array([2.5, 1.0, 0.5, 1.0, 1.0, 1.0], np.float32)
ACTION_NAMES = ("x", "y", "z", "ax", "ay", "az", "look")
CAMERAS = ("navcam_left", "navcam_right", "wrist")
PHASES = ("reset", "look", "grasp")
REFUSED = ("unreachable", "ik_failed")
"""Failures of a pose the planner refuses before the arm moves (with ``wrist_looks``, the
episode goes on)."""


def action_estimate(action: np.ndarray) -> TubeEstimate:
    """The pose a (finite) action commands, as the environment plans it: the centre
    clipped into the action box, the axis normalised (a zero axis is world x)."""
    a = np.array(action, dtype=np.float64)
    a[:6] = np.clip(a[:6], ACTION_LOW, ACTION_HIGH)
    axis = a[3:6] if np.linalg.norm(a[3:6]) > 1e-6 else np.array([1.0, 0.0, 0.0])
    return TubeEstimate(a[:3], axis, 1.0, "agent")


class InvalidActionError(ValueError):
    """An action value that is NaN or infinite; the step is refused and does not count.

    Attributes:
        index: the action component (0..6).
        name: its name (``x``, ``y``, ``z``, ``ax``, ``ay``, ``az``, ``look``).
        value: what was given.
    """

    def __init__(self, index: int, value: float) -> None:
        self.index, self.name, self.value = index, ACTION_NAMES[index], value
        super().__init__(f"action component {index} ({self.name}) is {value}; every value "
                         "must be finite")


class TubeFetchEnv(gym.Env):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, scenario: str | Scenario = "nominal", render_mode: str | None = None,
                 wrist_looks: int = 0, ground: str = "exact", *,
                 wrist_pair: bool = False,
                 frames: Mapping[str, tuple[str, ...]] | None = None,
                 replan_after_look: bool = False, renderer: Renderer | None = None,
                 step_hook: Callable[[World], None] | None = None,
                 on_plan: Callable | None = None) -> None:

        if ground not in GROUNDS:
            raise ValueError(f"ground {ground!r}; allowed: {', '.join(GROUNDS)}")
        self.ground = ground
        self._ground = None  # the ground model of the episode (built at reset)

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}; allowed: None, 'rgb_array'")
        if not isinstance(wrist_looks, int) or wrist_looks < 0:
            raise ValueError(f"wrist_looks {wrist_looks!r}; allowed: an integer >= 0")
        self.wrist_looks = wrist_looks
        self.wrist_pair = bool(wrist_pair)
        frames = dict(frames or {})
        if set(frames) - set(PHASES) or any(set(c) - set(CAMERAS) for c in frames.values()):
            raise ValueError(f"frames {frames!r}; allowed: phases {', '.join(PHASES)} -> "
                             f"cameras among {', '.join(CAMERAS)}")
        self.frames = {p: tuple(frames.get(p, CAMERAS)) for p in PHASES}
        self.replan_after_look = bool(replan_after_look)
        self.step_hook, self.on_plan = step_hook, on_plan
        self.scenario = scenario if isinstance(scenario, Scenario) else \
            sim.load_scenario(scenario)
        self.render_mode = render_mode
        nav = self.scenario.navcam
        wr = self.scenario.wrist_camera
        # Joint ranges from the robot asset alone (no scene is built until reset).
        model = mujoco.MjModel.from_xml_path(str(sim.rover.ROVER_XML))
        ranges = np.array([model.joint(j).range for j in (*sim.rover.ARM_JOINTS,
                                                          *sim.rover.FINGER_JOINTS)])
        self.observation_space = spaces.Dict({
            "joints": spaces.Box(ranges[:, 0].astype(np.float32), ranges[:, 1].astype(np.float32),
                                 dtype=np.float32),
            "navcam_left": spaces.Box(0, 255, (nav.height, nav.width, 3), np.uint8),
            "navcam_right": spaces.Box(0, 255, (nav.height, nav.width, 3), np.uint8),
            "wrist": spaces.Box(0, 255, (wr.height, wr.width, 3), np.uint8),
        })
        if self.wrist_pair:
            self.observation_space["wrist_side"] = spaces.Box(0, 255, (wr.height, wr.width, 3),
                                                              np.uint8)
        if wrist_looks:
            self.action_space = spaces.Box(np.r_[ACTION_LOW, 0.0].astype(np.float32),
                                           np.r_[ACTION_HIGH, 1.0].astype(np.float32),
                                           dtype=np.float32)
        else:
            self.action_space = spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        # created lazily (safe under fork-based vector envs), unless the caller's
        self._renderer = renderer
        self._own_renderer = renderer is None
        self._world = None
        self._last_obs: dict[str, np.ndarray] | None = None
        self._pickup = None  # the attempt under way (looks)
        self._first_look = None
        self._looked = False  # the attempt under way has looked
        self.last_attempt: PickupResult | None = None
        self._looks = self._steps = 0
        self._ended = False  # terminated or truncated: step() needs a reset first

    # -- helpers -------------------------------------------------------------------------
    @property
    def ground_model(self):
        """The planner's ground model of the episode (built at reset; privileged)."""
        return self._ground

    def _render_obs(self, phase: str, also: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """The observation after ``phase``: the cameras ``frames`` names for it (and
        ``also``) rendered, the others as they were last."""
        cams = [c for c in CAMERAS if c in self.frames[phase] or c in also]
        if self._last_obs is None or phase == "reset":
            obs = {c: np.zeros(self.observation_space[c].shape, np.uint8) for c in CAMERAS}
        else:
            obs = {c: self._last_obs[c].copy() for c in CAMERAS}
        w = self._world
        if cams:
            if self._renderer is None:
                self._renderer = Renderer.for_scenario(self.scenario)
            r = self._renderer
            r.bind(w)
            for c in cams:
                if c == "wrist" and phase == "reset":
                    w.set_arm_pose("home")
                    obs[c] = r.rgb(c)
                    w.reset("stow")
                else:
                    obs[c] = r.rgb(c)
        obs["joints"] = self._joints()
        if self.wrist_pair:  # the look's pair, if it took one, is put in by _look
            obs["wrist_side"] = np.zeros(self.observation_space["wrist_side"].shape, np.uint8)
        return obs

    def _make_ground(self, obs: dict[str, np.ndarray]):
        """The episode's ground model; the perceived one from the reset's NavCam pair."""
        w = self._world
        if self.ground == "exact":
            return ExactGround(w)
        left, right = (Frame(w.camera_model(c), obs[c]) for c in ("navcam_left",
                                                                  "navcam_right"))
        return perceived_ground(w.model, w.data, w.geometry, left, right)

    def _joints(self) -> np.ndarray:
        lo = self.observation_space["joints"].low
        hi = self.observation_space["joints"].high
        q = np.array([self._world.data.joint(j).qpos[0] for j in (*ARM_JOINTS, *FINGER_JOINTS)],
                     np.float32)
        return np.clip(q, lo, hi)

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        world = (options or {}).get("world")
        if world is not None:
            if world.scenario is not self.scenario and world.scenario != self.scenario:
                raise ValueError(f"the world is of scenario {world.scenario.name!r}, the "
                                 f"environment's is {self.scenario.name!r}")
            if seed is not None and int(seed) != world.seed:
                raise ValueError(f"seed {seed} for a world of seed {world.seed}")
            world.reset("stow")
            self._world = world
            world_seed = world.seed
        else:
            world_seed = int(seed) if seed is not None else \
                int(self.np_random.integers(0, 2**31 - 1))
            self._world = sim.build_scene(self.scenario, world_seed)
        self._pickup, self._first_look, self._looks, self._steps = None, None, 0, 0
        self._looked, self.last_attempt = False, None
        self._ended = False
        # The perceived ground is mapped from the reset's NavCam pair, whatever is observed.
        obs = self._render_obs("reset", ("navcam_left", "navcam_right")
                               if self.ground == "perceived" else ())
        self._last_obs = obs
        w = self._world
        self._ground = self._make_ground(obs)
        w.set_arm_pose("home")
        cameras = {c: w.camera_model(c).to_json() for c in ("navcam_left", "navcam_right",
                                                            "wrist")}
        w.reset("stow")
        return obs, {"world_seed": world_seed, "n_tubes": len(w.tubes), "cameras": cameras}

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise ResetNeeded("the episode has ended (terminated or truncated); call reset() "
                              "before step()")
        n = 7 if self.wrist_looks else 6
        a = np.array(action, dtype=np.float64).reshape(n)  # a copy: the caller's stays
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:  # NaN would be clipped into the box (and NaN >= 0.5 is a grasp)
            raise InvalidActionError(int(bad[0]), float(a[bad[0]]))
        result = self._step(a)
        self._ended = bool(result[2] or result[3])
        return result

    def _pickup_for_episode(self) -> Pickup:
        return Pickup(self._world, ground=self._ground, renderer=self._renderer)

    def _step(self, a: np.ndarray):
        est = action_estimate(a)
        if not self.wrist_looks:
            return self._grasp_result(est, self._pickup_for_episode().attempt(
                est, step_hook=self.step_hook, on_plan=self.on_plan))
        self._steps += 1
        truncated = self._steps >= 4 * (self.wrist_looks + 1)
        if a[6] >= 0.5 and self._looks < self.wrist_looks:
            return self._look(est, truncated)
        if self._pickup is None:  # a grasp with no look: go to the look pose first
            ended = self._begin(est, truncated)
            if ended is not None:
                return ended
        keep = self._first_look is not None and np.array_equal(est.centre_world,
                                                               self._first_look.centre_world) \
            and np.array_equal(est.axis_world, self._first_look.axis_world) \
            and not (self._looked and self.replan_after_look)
        return self._grasp_result(est, self._pickup.finish(None if keep else est))

    # -- looks ---------------------------------------------------------------------------
    def _obs_copy(self) -> dict[str, np.ndarray]:
        """The last observation again (new arrays: callers keep what they are given)."""
        return {k: v.copy() for k, v in self._last_obs.items()}

    def _begin(self, est, truncated: bool):
        """Starts the attempt at ``est`` (the arm goes to its look pose); the step's return
        value if the attempt ended or was refused, else None."""
        pickup = self._pickup_for_episode()
        ended = pickup.begin(est, step_hook=self.step_hook, on_plan=self.on_plan)
        if ended is None:
            self._pickup = pickup
            self._first_look = est
            self._looked = False
            return None
        if ended.failure in REFUSED and ended.sim_time_s == 0:
            self.last_attempt = ended
            self._world.reset("stow")  # refused before moving: the agent may try another
            info = {"looked": False, "failure": ended.failure, "detail": ended.detail}
            return self._obs_copy(), 0.0, False, truncated, info
        return self._grasp_result(est, ended, truncated)

    def _look(self, est, truncated: bool):
        if self._pickup is None:
            ended = self._begin(est, truncated)
            if ended is not None:
                return ended
        elif not self._pickup.look_from(est):
            stopped = self._pickup.stopped_result()
            if stopped is not None:
                return self._grasp_result(est, stopped)
            return self._obs_copy(), 0.0, False, truncated, {
                "looked": False, "failure": "unreachable",
                "detail": "no feasible look pose or route; the arm stayed"}
        self._looks += 1  # a refused pose is not a look
        self._looked = True
        obs = self._render_obs("look")
        info = {"looked": True, "cameras": {"wrist": self._world.camera_model("wrist").to_json()}}
        pair = self._pickup.look_pair
        if self.wrist_pair and pair is not None:
            obs["wrist_side"] = pair[1].rgb.copy()
            info["cameras"]["wrist_side"] = pair[1].camera.to_json()
        self._last_obs = obs
        return obs, 0.0, False, truncated, info

    def _grasp_result(self, est, result, truncated: bool = False):
        self.last_attempt = result
        rest = self._world.tubes[result.target].T_world_tube_rest
        position_error_mm, axis_error_deg = pose_errors(est, rest)
        info = {
            "success": bool(result.success),
            "failure": result.failure,
            "detail": result.detail,
            "target": self._world.tubes[result.target].name,
            "position_error_mm": position_error_mm,
            "axis_error_deg": axis_error_deg,
            "lift_m": float(result.lift_m),
        }
        obs = self._render_obs("grasp")
        self._last_obs = obs
        self._pickup = None
        return obs, (1.0 if result.success else 0.0), True, truncated, info

    def render(self):
        if self.render_mode != "rgb_array" or self._last_obs is None:
            return None
        o = self._last_obs
        return montage([o["navcam_left"], o["navcam_right"], o["wrist"]],
                       ["navcam_left", "navcam_right", "wrist"])

    def close(self) -> None:
        if self._renderer is not None and self._own_renderer:
            self._renderer.close()
        self._renderer, self._own_renderer = None, True  # a later reset makes its own
        self._world = None
