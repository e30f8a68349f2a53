"""One episode: scenario + seed -> world -> estimate -> target -> pickup -> outcome.

The episode is :class:`~fetch_tasks.env.TubeFetchEnv` (``wrist_looks=2``) over the
built world, played by an agent (:mod:`fetch_tasks.closed_loop`): the estimator under
test as an :class:`~fetch_tasks.closed_loop.EstimatorAgent`, or the privileged
:class:`~fetch_tasks.closed_loop.OracleAgent`, which is given the world. What the agent
saw and estimated (its :class:`~fetch_tasks.closed_loop.AgentLog`) is scored against the
truth here, stage by stage while the world is as the stage saw it, never in the agent.

The record is an :class:`~fetch_tasks.records.Outcome` (its perception log a
:class:`~fetch_tasks.records.PerceptionLog`); ``Outcome.to_json()`` is one line of
``results.jsonl``. Wall-clock timings sit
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
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fetch_tasks.arm import FINGER_OPEN
from fetch_tasks.closed_loop import NAVCAMS, AgentLog, EstimatorAgent, OracleAgent, Stage, play
from fetch_tasks.env import TubeFetchEnv, action_estimate
from fetch_tasks.grasp import finger_sweep_points
from fetch_tasks.ground import GROUNDS
from fetch_tasks.metrics import errors_to_truth
from fetch_tasks.oracle import OracleNoise
from fetch_tasks.pickup import PickupResult
from fetch_tasks.records import (
    CameraDetections,
    Detections,
    NavcamLog,
    Outcome,
    PerceptionLog,
    WristLook,
)
from fetch_tasks.resources import EpisodeResources
from perception.defaults import DETECTOR_THRESHOLD
from perception.detector.evaluate import match
from perception.estimate import TubeEstimate
from perception.two_stage import TwoStageConfig, TwoStageExtras
from sim.physics import check_physics
from sim.scenario import Scenario
from sim.scene import World, build_scene
from sim.truth import tube_views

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
    """Plays the episode of ``world`` (in its start state): :class:`TubeFetchEnv` over it,
    with the resources' renderer and the recorder's hooks, and the agent of ``config``;
    then scores what the agent saw and estimated against the truth."""
    timings: dict[str, float] = {}
    if config.kind == "oracle":
        agent: EstimatorAgent = OracleAgent(world, config.oracle_noise)
    else:
        agent = EstimatorAgent(resources.plugin(config.plugin) if config.kind == "plugin"
                               else resources.estimator(config.two_stage))
    # An oracle episode on the exact ground, unrecorded, renders nothing: no GL context.
    renders = any(agent.frames.values()) or config.ground == "perceived" or recorder
    env = TubeFetchEnv(world.scenario, wrist_looks=2, ground=config.ground, wrist_pair=True,
                       frames=agent.frames, replan_after_look=True,
                       renderer=resources.renderer(world) if renders else None,
                       step_hook=recorder.step_hook if recorder else None,
                       on_plan=recorder.plan if recorder else None)
    scorer = _StageScorer(world, agent, resources, recorder)
    t_start = t_decided = time.perf_counter()

    def on_decision() -> None:
        nonlocal t_decided
        if "estimate_s" not in timings:  # the first decision: the reset, then the NavCam
            t_decided = time.perf_counter()
            stage = agent.log.stages[0]
            timings["reset_s"] = t_decided - t_start - stage.seconds  # frames + ground map
            timings["estimate_s"] = stage.seconds
            if recorder is not None and config.ground == "perceived":
                recorder.ground(env.ground_model.map)
        scorer.score_new()

    try:
        play(env, agent, seed=world.seed, options={"world": world}, on_decision=on_decision)
    finally:
        env.close()  # the renderer stays the resources'
    # looks and wrist perception too, not the scoring that ran meanwhile (scoring_s)
    timings["pickup_s"] = time.perf_counter() - t_decided - scorer.seconds
    result = env.last_attempt
    log = agent.log
    base = Outcome(world.scenario.name, world.seed, config.label(), False, None, "",
                   ground=config.ground, n_tubes=len(world.tubes))
    perceiving = config.kind != "oracle"
    if perceiving:
        timings.update(scorer.timings())
        timings["scoring_s"] = scorer.seconds
    if result is None:  # nothing to grasp
        del timings["pickup_s"]  # none was attempted
        base.failure, base.detail = "not_detected", "the estimator reported no tube"
        if perceiving:
            base.navcam_detected = False
            base.perception = scorer.log()
        base.timings = timings
        if recorder is not None:
            recorder.outcome(base)
        return base
    check_physics(world.data, "the pickup")  # the executor checks as it steps; this is the end
    used = _planned_for(log, result)
    T = world.tubes[result.target].T_world_tube_rest
    errors = errors_to_truth(used, T)
    base.success = result.success
    base.failure = result.failure
    base.detail = result.detail
    base.target = world.tubes[result.target].name
    base.true_centre = _round(T[:3, 3])
    base.true_axis = _round(T[:3, 2])
    base.estimated_centre = _round(used.centre_world)
    base.estimated_axis = _round(used.axis_world)
    base.position_error_mm = errors["position_error_mm"]
    base.axis_error_deg = errors["axis_error_deg"]
    if result.plan is not None:
        pts = finger_sweep_points(result.plan.T_grasp, FINGER_OPEN)
        true_ground = float(np.max(world.terrain.height_at(pts[:, 0], pts[:, 1])))
        base.grasp_ground_error_mm = round((result.plan.ground_z - true_ground) * 1000, 3)
    base.lift_m = round(result.lift_m, 4)
    base.held_at_close = result.held_at_close
    base.pad_contacts = result.pad_contacts
    base.sim_time_s = round(result.sim_time_s, 3)
    if perceiving:
        base = scorer.scored(base, result.target, log.target, used)
    base.timings = timings
    if recorder is not None:
        recorder.estimates("used", [used])
        for text in result.events:
            recorder.event(text)
        recorder.outcome(base)
    return base


def _planned_for(log: AgentLog, result: PickupResult) -> TubeEstimate:
    """The agent's estimate the attempt's plan was made for (the environment plans from
    the commanded pose, :func:`fetch_tasks.env.action_estimate`): the last command of that
    pose, else the last command."""
    if result.plan is not None:
        planned = result.plan.estimate
        for est, look in reversed(log.commands):
            e = action_estimate(np.r_[est.centre_world, est.axis_world, float(look)])
            if np.array_equal(e.centre_world, planned.centre_world) and \
                    np.array_equal(e.axis_world, planned.axis_world):
                return est
    return log.commands[-1][0]


class _StageScorer:
    """Scores an agent's perception stages against the truth as they come (the world is
    then as the stage saw it), logs them to the recorder, and makes the per-stage fields
    of the record. It reads the world; the agent never does."""

    def __init__(self, world: World, agent: EstimatorAgent, resources: EpisodeResources,
                 recorder) -> None:
        self.world, self.agent, self.resources, self.recorder = world, agent, resources, recorder
        self.navcam: NavcamLog | None = None
        self.wrist: list[WristLook] = []
        self._done = 0
        self.seconds = 0.0
        """Time spent scoring (the truth's segmentation renders, matching, logging): the
        judge's, not the estimator's, so it is left out of the stages' timings."""

    def score_new(self) -> None:
        t0 = time.perf_counter()
        stages = self.agent.log.stages
        for stage in stages[self._done:]:
            self._score(stage)
        self._done = len(stages)
        self.seconds += time.perf_counter() - t0

    def _score(self, stage: Stage) -> None:
        rec = self.recorder
        if stage.name == "oracle":
            if rec is not None:
                rec.observation(self.resources.observe(self.world, NAVCAMS))
                rec.estimates("oracle", stage.estimates)
            return
        detections = self._detection_record(stage)
        if stage.name == "navcam":
            self.navcam = NavcamLog(tuple(e.to_json() for e in stage.estimates), detections)
        else:
            best = stage.estimates[0] if stage.estimates else None
            self.wrist.append(WristLook(best.to_json() if best else None, stage.n_candidates,
                                        detections))
        if rec is not None:
            rec.perception(stage.name, stage.observation, stage.views, stage.estimates)

    def _detection_record(self, stage: Stage) -> Detections:
        """Per camera: detections, and which true tubes they found (IoU >= 0.5); {} for
        an estimator that reports no detections."""
        if not stage.views:
            return {}
        r = self.resources.renderer(self.world)
        out = {}
        views = {v.camera: v for e in stage.estimates[:1] for v in TwoStageExtras.of(e).views}
        for cam in stage.observation.view_frames:
            dets = [v.detection for v in stage.views.get(cam, [])]
            tvs = tube_views(self.world, r, cam)
            boxes = np.array([tv.bbox_xyxy for tv in tvs if tv.bbox_xyxy is not None], float)
            names = [self.world.tubes[i].name for i, tv in enumerate(tvs)
                     if tv.bbox_xyxy is not None]
            found = match(boxes.reshape(-1, 4), dets) if len(boxes) else np.zeros(0, bool)
            out[cam] = CameraDetections(
                len(dets), tuple(names),
                tuple(n for n, f in zip(names, found, strict=True) if f),
                views[cam].to_json() if cam in views else None)
        return out

    def log(self) -> PerceptionLog:
        return PerceptionLog(self.navcam, tuple(self.wrist))

    def timings(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for stage in self.agent.log.stages:
            key = "navcam_perception_s" if stage.name == "navcam" else "wrist_perception_s"
            out[key] = out.get(key, 0.0) + stage.seconds
        return out

    def scored(self, outcome: Outcome, target: int, navcam_estimate: TubeEstimate | None,
               used: TubeEstimate | None) -> Outcome:
        """``outcome`` with its per-stage fields for the target tube (index ``target``)."""
        name = self.world.tubes[target].name
        T = self.world.tubes[target].T_world_tube_rest
        nav = errors_to_truth(navcam_estimate, T)
        found = [e for e in self.agent.log.wrist_estimates() if e is not None]
        # The wrist estimate the looks settled on (fused into the grasped one, or grasped
        # itself), else the last one.
        settled = self.agent.log.settled
        chosen = settled.wrist if settled is not None and settled.wrist is not None else \
            (found[-1] if found else None)
        wr = errors_to_truth(chosen, T)
        navdet = self.navcam.detections if self.navcam is not None else {}
        scored = bool(navdet)  # the estimator reported its detections
        return replace(
            outcome,
            navcam_detected=any(name in d.tubes_found for d in navdet.values())
            if scored else None,
            navcam_position_error_mm=nav["position_error_mm"],
            navcam_axis_error_deg=nav["axis_error_deg"],
            wrist_looks=len(self.wrist),
            wrist_detected=any("wrist" in w.detections and
                               name in w.detections["wrist"].tubes_found
                               for w in self.wrist) if self.wrist and scored else None,
            wrist_position_error_mm=wr["position_error_mm"],
            wrist_axis_error_deg=wr["axis_error_deg"],
            estimate_source=used.source if used is not None else None,
            perception=self.log())


def _rounded(t: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 4) for k, v in t.items()}
