"""One episode: scenario + seed -> world -> estimate -> target -> pickup -> outcome.

``Outcome.to_json()`` is one line of ``results.jsonl``. Wall-clock timings sit
under ``"timings"`` and are the only part that differs between two runs of the
same seeds.

An estimator that computes a NaN/inf pose fails as it builds the
:class:`~perception.estimate.TubeEstimate` (``ValueError``); physics that goes
wrong (a MuJoCo warning: instability, a full contact or constraint buffer)
raises :class:`~sim.errors.PhysicsError`. The runner records both as the
episode's failure ``error``.

The renderer and the loaded estimator come from an
:class:`~fetch_tasks.resources.EpisodeResources`: the caller's (the runner keeps one per
worker process), else one made for the episode and closed after it.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fetch_tasks.closed_loop import NAVCAMS, CameraPerception, wrist_look
from fetch_tasks.grasp import finger_sweep_points
from fetch_tasks.ground import GROUNDS, ExactGround, perceived_ground
from fetch_tasks.oracle import OracleEstimator, OracleNoise
from fetch_tasks.pickup import Pickup, PickupResult
from fetch_tasks.resources import EpisodeResources
from perception.defaults import DETECTOR_THRESHOLD
from perception.estimate import TubeEstimate
from perception.two_stage import TwoStageConfig
from sim.physics import check_physics
from sim.scenario import Scenario
from sim.scene import World, build_scene
from sim.transforms import axis_angle_deg

WORKSPACE_CENTRE_XY = np.array([1.35, 0.0])


ESTIMATORS = ("learned", "oracle", "plugin")
DEFAULT_GROUND = {"learned": "perceived", "oracle": "exact", "plugin": "perceived"}
"""The ground each estimator plans on unless told: an estimator under test plans on what
the rover perceives (docs/ground.md); the oracle, which is no estimator, keeps the exact
world."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Which estimator an episode uses (plain data, so it crosses process boundaries).

    ``learned``: the two-stage estimator (:mod:`perception.two_stage`) on the rendered
    NavCam pair and wrist camera, with the weights named here ('' = the shipped ones).
    ``oracle``: the true poses plus the oracle errors.
    ``plugin``: a user's estimator on the public interface, named by ``plugin`` (an
    installed name or ``module:function``, :mod:`fetch_tasks.plugins`); it runs in the
    learned estimator's loop (NavCam pair, wrist looks) and its label is ``plugin``.

    ``ground``: what the planner knows of the ground and the rocks
    (:mod:`fetch_tasks.ground`): 'perceived' (from the NavCam stereo pair) or 'exact'
    (the simulator's); '' picks the estimator's default (:data:`DEFAULT_GROUND`).
    """

    kind: str = "oracle"
    oracle_position_mm: float = 0.0
    oracle_axis_deg: float = 0.0
    oracle_direction: str = "random"
    detector_weights: str = ""
    keypoint_weights: str = ""
    detector_threshold: float = DETECTOR_THRESHOLD
    stereo: bool = True
    min_pose_confidence: float = 0.0
    uncertainty_calibrated: bool = True
    ground: str = ""
    plugin: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.kind!r}; allowed: {', '.join(ESTIMATORS)}")
        if (self.kind == "plugin") != bool(self.plugin):
            raise ValueError("a plug-in estimator needs kind 'plugin' and its name in plugin "
                             f"(got kind {self.kind!r}, plugin {self.plugin!r})")
        if not self.ground:
            object.__setattr__(self, "ground", DEFAULT_GROUND[self.kind])
        if self.ground not in GROUNDS:
            raise ValueError(f"unknown ground {self.ground!r}; allowed: {', '.join(GROUNDS)}")
        OracleNoise(self.oracle_position_mm, self.oracle_axis_deg, self.oracle_direction)
        self.two_stage  # noqa: B018 (validates the thresholds)

    @property
    def two_stage(self) -> TwoStageConfig:
        return TwoStageConfig(self.detector_weights, self.keypoint_weights,
                              self.detector_threshold, self.stereo, self.min_pose_confidence,
                              self.uncertainty_calibrated)

    @property
    def oracle_noise(self) -> OracleNoise:
        return OracleNoise(self.oracle_position_mm, self.oracle_axis_deg, self.oracle_direction)

    def label(self) -> str:
        ground = "" if self.ground == DEFAULT_GROUND[self.kind] else f"[{self.ground} ground]"
        return self._label() + ground

    def _label(self) -> str:
        if self.kind == "plugin":
            return self.plugin
        if self.kind == "learned":
            custom = [Path(w).stem for w in (self.detector_weights, self.keypoint_weights) if w]
            if not self.stereo:
                custom.append("no-stereo")
            if self.detector_threshold != DETECTOR_THRESHOLD:
                custom.append(f"det>={self.detector_threshold:g}")
            if self.min_pose_confidence:
                custom.append(f"pose>={self.min_pose_confidence:g}")
            if not self.uncertainty_calibrated:
                custom.append("uncalibrated")
            return "learned" + (f"({'+'.join(custom)})" if custom else "")
        if self.oracle_position_mm or self.oracle_axis_deg:
            return (f"oracle+{self.oracle_position_mm:g}mm/{self.oracle_axis_deg:g}deg"
                    f"({self.oracle_direction})")
        return "oracle"


@dataclass
class Outcome:
    """The record of one episode (one line of ``results.jsonl``)."""

    scenario: str
    seed: int
    estimator: str
    success: bool
    failure: str | None
    detail: str
    ground: str | None = None
    n_tubes: int = 0
    target: str | None = None
    true_centre: list[float] | None = None
    true_axis: list[float] | None = None
    estimated_centre: list[float] | None = None
    estimated_axis: list[float] | None = None
    position_error_mm: float | None = None
    axis_error_deg: float | None = None
    grasp_ground_error_mm: float | None = None
    lift_m: float = 0.0
    held_at_close: bool = False
    pad_contacts: int = 0
    sim_time_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    traceback: str | None = None  # only when the episode crashed (failure 'error')
    # Learned estimator only: what each stage saw and how far off it was.
    navcam_detected: bool | None = None
    navcam_position_error_mm: float | None = None
    navcam_axis_error_deg: float | None = None
    wrist_looks: int = 0
    wrist_detected: bool | None = None
    wrist_position_error_mm: float | None = None
    wrist_axis_error_deg: float | None = None
    estimate_source: str | None = None
    perception: dict | None = None

    def to_json(self) -> dict:
        return asdict(self)


def rank_estimates(estimates: list[TubeEstimate]) -> list[TubeEstimate]:
    """Most confident first; ties go to the one nearest the workspace centre."""
    return sorted(estimates, key=lambda e: (-round(e.confidence, 6),
                                            float(np.linalg.norm(e.centre_world[:2]
                                                                 - WORKSPACE_CENTRE_XY))))


def _round(v: np.ndarray) -> list[float]:
    return [round(float(x), 6) for x in v]


def run_episode(scenario: Scenario, seed: int, config: EstimatorConfig = EstimatorConfig(),
                *, world: World | None = None, record_to: Path | None = None,
                recording_id: str | None = None,
                resources: EpisodeResources | None = None) -> Outcome:
    """Runs one episode.

    Args:
        scenario: validated scenario.
        seed: scene seed (also seeds the estimator's noise).
        config: the estimator.
        world: an already built world of this scenario and seed, in its start state
            (saves the build; used by sweeps). It is reset first.
        record_to: write a rerun recording of the episode to this ``.rrd``
            (:mod:`fetch_tasks.recording`); it does not change the outcome.
        recording_id: the rerun recording the episode belongs to (a run's episodes
            share one, each on its own timeline); default: the episode's own.
        resources: the renderer and estimators to use (they stay open); default: made
            for this episode and closed after it.
    """
    if resources is None:
        with EpisodeResources() as own:
            return run_episode(scenario, seed, config, world=world, record_to=record_to,
                               recording_id=recording_id, resources=own)
    t0 = time.perf_counter()
    if world is None:
        world = build_scene(scenario, seed)
    else:
        world.reset("stow")
    build_s = time.perf_counter() - t0
    recorder = None
    if record_to is not None:
        from fetch_tasks.recording import EpisodeRecorder  # local: rerun only when recording

        recorder = EpisodeRecorder.to_file(Path(record_to), world, resources.renderer(world),
                                           recording_id=recording_id)
    try:
        outcome = _run(world, config, recorder, resources)
    finally:
        if recorder is not None:
            recorder.close()
    outcome.timings = _rounded({"build_s": build_s, **outcome.timings,
                                "total_s": time.perf_counter() - t0})
    return outcome


def _run(world: World, config: EstimatorConfig, recorder,
         resources: EpisodeResources) -> Outcome:
    timings: dict[str, float] = {}
    scenario, seed = world.scenario, world.seed

    t1 = time.perf_counter()
    perception = look = None
    if config.kind != "oracle":
        estimator = resources.plugin(config.plugin) if config.kind == "plugin" else \
            resources.estimator(config.two_stage)
        perception = CameraPerception(world, estimator, resources, recorder=recorder)
        estimates = perception.navcam()  # stereo first, then by confidence
        look = wrist_look(perception)
    else:
        estimator = OracleEstimator(config.oracle_noise)
        estimator.bind(world, np.random.default_rng(np.random.SeedSequence([seed, 101])))
        estimates = rank_estimates(estimator.estimate())
    timings["estimate_s"] = time.perf_counter() - t1
    navcam_obs = perception.navcam_observation if perception is not None else None
    if (recorder is not None or config.ground == "perceived") and navcam_obs is None:
        navcam_obs = resources.observe(world, NAVCAMS)
    if recorder is not None and perception is None:
        recorder.observation(navcam_obs)
        recorder.estimates("oracle", estimates)
    t_g = time.perf_counter()
    ground = ExactGround(world) if config.ground == "exact" else perceived_ground(
        world.model, world.data, world.geometry, navcam_obs.frames["navcam_left"],
        navcam_obs.frames["navcam_right"])
    timings["ground_s"] = time.perf_counter() - t_g
    if recorder is not None and config.ground == "perceived":
        recorder.ground(ground.map)

    base = Outcome(scenario.name, seed, config.label(), False, None, "", ground=config.ground,
                   n_tubes=len(world.tubes))
    if not estimates:
        base.failure, base.detail = "not_detected", "the estimator reported no tube"
        if perception is not None:
            base.navcam_detected = False
            base.perception = perception.log.to_json()
        base.timings = timings
        if recorder is not None:
            recorder.outcome(base)
        return base

    t2 = time.perf_counter()
    pickup = Pickup(world, ground=ground,
                    renderer=resources.renderer(world) if config.ground == "perceived" else None)
    result: PickupResult | None = None
    used = estimates[0]
    for est in estimates:
        # Skip estimates the arm cannot take; the first feasible one is attempted.
        result = pickup.attempt(est, look=look,
                                step_hook=recorder.step_hook if recorder else None,
                                on_plan=recorder.plan if recorder else None)
        used = est
        if result.failure not in ("unreachable", "ik_failed") or result.sim_time_s > 0:
            break
        world.reset("stow")
    timings["pickup_s"] = time.perf_counter() - t2
    assert result is not None
    check_physics(world.data, "the pickup")  # the executor checks as it steps; this is the end
    navcam_est = used
    if result.plan is not None:
        used = result.plan.estimate  # the wrist camera's, when the look replaced it

    T = world.tubes[result.target].T_world_tube_rest
    pos_err = float(np.linalg.norm(used.centre_world - T[:3, 3]) * 1000)
    ax_err = axis_angle_deg(used.axis_world, T[:3, 2])
    base.success = result.success
    base.failure = result.failure
    base.detail = result.detail
    base.target = world.tubes[result.target].name
    base.true_centre = _round(T[:3, 3])
    base.true_axis = _round(T[:3, 2])
    base.estimated_centre = _round(used.centre_world)
    base.estimated_axis = _round(used.axis_world)
    base.position_error_mm = round(pos_err, 3)
    base.axis_error_deg = round(ax_err, 3)
    if result.plan is not None:
        pts = finger_sweep_points(result.plan.T_grasp, pickup.finger_open_m)
        true_ground = float(np.max(world.terrain.height_at(pts[:, 0], pts[:, 1])))
        base.grasp_ground_error_mm = round((result.plan.ground_z - true_ground) * 1000, 3)
    base.lift_m = round(result.lift_m, 4)
    base.held_at_close = result.held_at_close
    base.pad_contacts = result.pad_contacts
    base.sim_time_s = round(result.sim_time_s, 3)
    if perception is not None:
        for key, value in perception.record(result.target, navcam_est, used).items():
            setattr(base, key, value)
        timings.update(perception.log.timings)
    base.timings = timings
    if recorder is not None:
        recorder.estimates("used", [used])
        for text in result.events:
            recorder.event(text)
        recorder.outcome(base)
    return base


def _rounded(t: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 4) for k, v in t.items()}
