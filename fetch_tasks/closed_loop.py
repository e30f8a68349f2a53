"""An estimator in the loop: cameras rendered from the world, perception on the frames,
and the per-stage record of what it saw (scored against the truth here, in
``fetch_tasks``, never inside the estimator).

The estimator is the learned two-stage one or any other on the public interface
(:class:`perception.estimate.TubeEstimator`, :mod:`fetch_tasks.plugins`). The flow of
an episode (see :func:`fetch_tasks.episode.run_episode`):

1. NavCam stereo at the stow pose -> estimates of every tube in view;
2. the target: the most confident estimate the arm can reach;
3. the arm moves (physically) to the look pose over it and the wrist camera looks
   (:func:`settle` fuses what agrees with the NavCam estimate);
4. a second look when the first contradicts the NavCam estimate or found nothing;
5. the grasp is planned from the final estimate and executed.

An estimator says how many looks it wants (``wrist_looks``, 0..2; default 2).

The frames come from the renderer of the episode's
:class:`~fetch_tasks.resources.EpisodeResources`, and so does the loaded estimator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from fetch_tasks.metrics import errors_to_truth
from fetch_tasks.resources import EpisodeResources
from perception.detector.evaluate import match
from perception.estimate import Observation, TubeEstimate, TubeEstimator, estimate_near, wrist_looks
from perception.two_stage import TwoStageConfig, TwoStageEstimator
from perception.uncertainty import agree, fuse
from sim.camera import CameraModel
from sim.render import Frame
from sim.scene import World
from sim.truth import tube_views

if TYPE_CHECKING:
    from fetch_tasks.recording import EpisodeRecorder

NAVCAMS = ("navcam_left", "navcam_right")
WRIST_MATCH_RADIUS_M = 0.12


@dataclass
class StageLog:
    """What perception did in one episode (merged into ``results.jsonl``)."""

    navcam: dict = field(default_factory=dict)
    wrist: list[dict] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"navcam": self.navcam, "wrist": self.wrist}


class CameraPerception:
    """Renders the cameras of a world (with ``resources``' renderer, which stays the
    caller's) and runs ``estimator`` on them.

    The detection records (``navcam_detected``, ``wrist_detected``) need the estimator's
    per-camera detections (the two-stage estimator's ``last_views``); for an estimator
    without them those fields are None.
    """

    def __init__(self, world: World, estimator: TubeEstimator, resources: EpisodeResources, *,
                 recorder: EpisodeRecorder | None = None) -> None:
        self.world = world
        self.resources = resources
        self.estimator = estimator
        self.log = StageLog()
        self.wrist_estimates: list[TubeEstimate | None] = []  # one per look
        self.settled: Settled | None = None  # what the looks settled on
        self.recorder = recorder
        self.navcam_observation: Observation | None = None  # the stereo pair, once taken

    def observe(self, cameras: tuple[str, ...]) -> Observation:
        return self.resources.observe(self.world, cameras)

    def _views(self) -> dict:
        """The estimator's detections of its last call, per camera ({} if it keeps none)."""
        views = getattr(self.estimator, "last_views", None)
        return views if isinstance(views, dict) else {}

    def navcam(self) -> list[TubeEstimate]:
        """Estimates of every tube the NavCam pair sees (most confident first)."""
        t0 = time.perf_counter()
        obs = self.observe(NAVCAMS)
        self.navcam_observation = obs
        ests = self.estimator.estimate(obs)
        self.log.timings["navcam_perception_s"] = time.perf_counter() - t0
        self.log.navcam = {"estimates": [e.to_json() for e in ests],
                           "detections": self._detection_record(obs, ests)}
        if self.recorder is not None:
            self.recorder.perception("navcam", obs, self._views(), ests)
        return ests

    def wrist(self, near: TubeEstimate) -> TubeEstimate | None:
        """The wrist camera's estimate nearest ``near`` (within 0.12 m), from where the arm is."""
        t0 = time.perf_counter()
        obs = self.observe(("wrist",))
        best, ests = wrist_estimate(self.estimator, obs, near)
        self.wrist_estimates.append(best)
        dt = time.perf_counter() - t0
        self.log.timings["wrist_perception_s"] = self.log.timings.get("wrist_perception_s",
                                                                      0.0) + dt
        self.log.wrist.append({"estimate": best.to_json() if best else None,
                               "n_estimates": len(ests), "detections": self._detection_record(
                                   obs, [best] if best else [])})
        if self.recorder is not None:
            self.recorder.perception(f"wrist_{len(self.log.wrist)}", obs,
                                     self._views(), [best] if best else [])
        return best

    def record(self, target: int, navcam_estimate: TubeEstimate | None,
               used: TubeEstimate | None) -> dict:
        """Per-stage fields of ``results.jsonl`` for the target tube (index ``target``)."""
        name = self.world.tubes[target].name
        T = self.world.tubes[target].T_world_tube_rest
        nav = errors_to_truth(navcam_estimate, T)
        found = [e for e in self.wrist_estimates if e is not None]
        # The wrist estimate the looks settled on (fused into the grasped one, or grasped
        # itself), else the last one.
        settled = self.settled.wrist if self.settled is not None else None
        chosen = settled if settled is not None else (found[-1] if found else None)
        wr = errors_to_truth(chosen, T)
        navdet = self.log.navcam.get("detections", {})
        scored = bool(navdet)  # the estimator reported its detections
        return {
            "navcam_detected": any(name in d["tubes_found"] for d in navdet.values())
            if scored else None,
            "navcam_position_error_mm": nav["position_error_mm"],
            "navcam_axis_error_deg": nav["axis_error_deg"],
            "wrist_looks": len(self.log.wrist),
            "wrist_detected": any(name in w["detections"].get("wrist", {}).get("tubes_found", [])
                                  for w in self.log.wrist) if self.log.wrist and scored
            else None,
            "wrist_position_error_mm": wr["position_error_mm"],
            "wrist_axis_error_deg": wr["axis_error_deg"],
            "estimate_source": used.source if used is not None else None,
            "perception": self.log.to_json(),
        }

    def _detection_record(self, obs: Observation, ests: list[TubeEstimate]) -> dict:
        """Per camera: detections, and which true tubes they found (IoU >= 0.5); {} for
        an estimator that reports no detections."""
        if not self._views():
            return {}
        r = self.resources.renderer(self.world)
        out = {}
        views = {v.camera: v for e in ests[:1] for v in e.extras.get("views", [])}
        for cam in obs.frames:
            dets = [v.detection for v in self._views().get(cam, [])]
            tvs = tube_views(self.world, r, cam)
            boxes = np.array([tv.bbox_xyxy for tv in tvs if tv.bbox_xyxy is not None], float)
            names = [self.world.tubes[i].name for i, tv in enumerate(tvs)
                     if tv.bbox_xyxy is not None]
            found = match(boxes.reshape(-1, 4), dets) if len(boxes) else np.zeros(0, bool)
            out[cam] = {"n_detections": len(dets),
                        "tubes_in_view": names,
                        "tubes_found": [n for n, f in zip(names, found, strict=True) if f],
                        "used": views[cam].to_json() if cam in views else None}
        return out


def wrist_estimate(estimator: TubeEstimator, obs: Observation, near: TubeEstimate
                   ) -> tuple[TubeEstimate | None, list[TubeEstimate]]:
    """The wrist frame's estimate of the tube ``near`` points at (within
    :data:`WRIST_MATCH_RADIUS_M`), and all the candidates.

    Of the candidates (PnP poses, and mask poses on the plane at ``near``'s height), the
    most certain one that agrees with ``near`` within their uncertainty
    (:func:`perception.uncertainty.agree`); when none agrees, the nearest PnP pose (else
    the nearest mask pose), for :func:`settle` to weigh.
    """
    ests = [e for e in estimate_near(estimator, obs, near)
            if np.linalg.norm(e.centre_world - near.centre_world) <= WRIST_MATCH_RADIUS_M]
    agreeing = [e for e in ests if agree(e, near)]
    if agreeing:
        return min(agreeing, key=_spread), ests
    best = min(ests, key=lambda e: (e.source.endswith("_mask"),
                                    np.linalg.norm(e.centre_world - near.centre_world)),
               default=None)
    return best, ests


def _spread(est: TubeEstimate) -> float:
    """A scalar size of an estimate's centre uncertainty (m²; inf without one)."""
    return float(np.trace(est.cov_centre)) if est.cov_centre is not None else float("inf")


CONFIDENT_NAVCAM_SIGMA_M = 0.010
"""A NavCam estimate whose centre spread (largest sigma) is under this is trusted over
wrist estimates that contradict it and each other."""


@dataclass(frozen=True)
class Settled:
    """What :func:`settle` made of the looks so far.

    Attributes:
        estimate: the estimate to grasp, or None while another look is wanted.
        look_at: where to look from next (when ``estimate`` is None).
        wrist: the wrist estimate the decision rests on (None when the NavCam estimate
            stands alone): what ``wrist_position_error_mm`` scores.
    """

    estimate: TubeEstimate | None
    look_at: TubeEstimate | None = None
    wrist: TubeEstimate | None = None


def settle(navcam_est: TubeEstimate, looks: list[TubeEstimate | None], *,
           final: bool) -> Settled:
    """What the looks so far say: the estimate to grasp, or where to look again.

    - Wrist estimates that agree with the NavCam estimate within their uncertainty
      (:func:`perception.uncertainty.agree`) are fused with it
      (:func:`perception.uncertainty.fuse`): a look adds information and cannot throw
      away a better estimate.
    - A first look that found nothing, or something that contradicts the NavCam
      estimate, asks for another look from another viewpoint: over the wrist estimate,
      or 4 cm nearer the rover when there was none.
    - After the last look, when no wrist estimate agrees with the NavCam one: two wrist
      estimates that agree with each other outvote the NavCam (fused); otherwise a
      confident NavCam estimate (:data:`CONFIDENT_NAVCAM_SIGMA_M`) stands, else the most
      certain wrist estimate; with none at all, the NavCam estimate.
    """
    found = [w for w in looks if w is not None]
    agreeing = [w for w in found if agree(w, navcam_est)]
    if agreeing:
        return Settled(fuse([navcam_est, *agreeing], "fused_" + agreeing[-1].source),
                       wrist=agreeing[-1])
    if not final:
        return Settled(None, found[-1] if found else shifted(navcam_est, -0.04))
    if len(found) >= 2 and agree(found[0], found[1]):
        return Settled(fuse(found[:2], "fused_" + found[-1].source), wrist=found[-1])
    sigma = navcam_est.sigma_centre_m
    if not found or (sigma is not None and float(sigma.max()) <= CONFIDENT_NAVCAM_SIGMA_M):
        return Settled(navcam_est)
    best = min(found, key=_spread)
    return Settled(best, wrist=best)


def shifted(est: TubeEstimate, dx_m: float) -> TubeEstimate:
    """The same estimate with its centre moved ``dx_m`` along world x (a second viewpoint)."""
    c = est.centre_world.copy()
    c[0] += dx_m
    return TubeEstimate(c, est.axis_world, est.confidence, est.source, est.extras,
                        est.cov_centre, est.cov_axis)


def wrist_look(perception: CameraPerception):
    """The pickup's look hook: a wrist look, another one when :func:`settle` asks for it
    (and the estimator wants two), and the estimate the looks settled on (fused with the
    NavCam estimate where they agree); None when the estimator wants no look."""
    n_looks = wrist_looks(perception.estimator)
    if n_looks == 0:
        return None

    def look(navcam_est: TubeEstimate, move_to_look) -> TubeEstimate | None:
        first = perception.wrist(navcam_est)
        settled = settle(navcam_est, [first], final=n_looks == 1)
        if settled.estimate is None:
            second = perception.wrist(navcam_est) if move_to_look(settled.look_at) else None
            settled = settle(navcam_est, [first, second], final=True)
        perception.settled = settled
        return settled.estimate

    return look


class EstimatorAgent:
    """An estimator (:class:`perception.estimate.TubeEstimator`) as the agent of
    ``fetchbench/TubeFetch-v1`` with ``wrist_looks=2``: the same decisions as
    ``fetchbench run`` (NavCam estimates in rank order, a wrist look, a re-look when
    unsure, the grasp), made from the observation's images, the arm's joints and the
    camera models in ``info`` alone.

    ``run(env, seed)`` plays one episode and returns the last step's info; when the
    agent gives up (no tube seen, or the planner refused every estimate) an info with
    ``success`` False and ``failure`` ``not_detected`` or the refusal's reason.
    """

    def __init__(self, estimator: TubeEstimator) -> None:
        self.estimator = estimator

    def run(self, env, seed: int) -> dict:
        obs, info = env.reset(seed=seed)
        policy = self.policy(obs, info)
        refused = None
        try:
            action = next(policy)
            while True:
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    return info
                refused = info.get("failure") or refused
                action = policy.send((obs, info))
        except StopIteration:
            return {"success": False, "failure": refused or "not_detected",
                    "detail": "the agent gave up"}

    def policy(self, obs: dict, info: dict):
        """A generator: yields actions, is sent ``(obs, info)`` after each step."""
        cams = info["cameras"]
        n_looks = wrist_looks(self.estimator)
        targets = self.estimator.estimate(_observation(obs, cams, NAVCAMS))
        for target in targets:  # none: the agent gives up at once
            if n_looks == 0:  # grasp at the NavCam estimate; refused before moving: the next
                yield _action(target, look=False)
                continue
            obs, info = yield _action(target, look=True)
            if not info.get("looked"):
                continue  # the planner refused this one before the arm moved: the next one
            first = self._wrist(obs, info, target)
            settled = settle(target, [first], final=n_looks == 1)
            if settled.estimate is None:
                obs, info = yield _action(settled.look_at, look=True)
                second = self._wrist(obs, info, target) if info.get("looked") else None
                settled = settle(target, [first, second], final=True)
            yield _action(settled.estimate, look=False)
            return

    def _wrist(self, obs: dict, info: dict, near: TubeEstimate) -> TubeEstimate | None:
        best, _ = wrist_estimate(self.estimator, _observation(obs, info["cameras"], ("wrist",)),
                                 near)
        return best


class LearnedAgent(EstimatorAgent):
    """:class:`EstimatorAgent` with the learned two-stage estimator: ``estimator``, an
    already loaded one, else loaded from ``config`` (default: the shipped weights)."""

    def __init__(self, config: TwoStageConfig | None = None, *,
                 estimator: TwoStageEstimator | None = None) -> None:
        super().__init__(estimator or TwoStageEstimator.from_config(config or TwoStageConfig()))


def _observation(obs: dict, cameras: dict, names: tuple[str, ...]) -> Observation:
    return Observation({n: Frame(CameraModel.from_json(n, cameras[n]), obs[n]) for n in names},
                       np.asarray(obs["joints"], float) if "joints" in obs else None)


def _action(est: TubeEstimate, *, look: bool) -> np.ndarray:
    return np.r_[est.centre_world, est.axis_world, 1.0 if look else 0.0]
