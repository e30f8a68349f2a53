"""The agents of an episode: an estimator in the loop, and the privileged oracle.

An agent plays :class:`fetch_tasks.env.TubeFetchEnv` (``wrist_looks=2``) from what the
environment gives it: the frames, the camera models and the arm's joints. This module is
the one place of the look policy (:func:`settle`) and of the rule that a pose the planner
refuses before the arm moves makes way for the next estimate. The flow of an episode
(:meth:`EstimatorAgent.policy`; ``fetchbench run`` plays it through
:func:`fetch_tasks.episode.run_episode`):

1. NavCam stereo at the stow pose -> estimates of every tube in view;
2. the target: the first estimate (most confident) the planner does not refuse;
3. the arm moves (physically) to the look pose over it and the wrist camera looks
   (:func:`settle` fuses what agrees with the NavCam estimate);
4. a second look when the first contradicts the NavCam estimate or found nothing;
5. the grasp of the final estimate.

An estimator says how many looks it wants (``wrist_looks``, 0..2; default 2). Every
agent keeps an :class:`AgentLog` of what it saw and estimated per stage; scoring that
against the truth is the episode's business (:mod:`fetch_tasks.episode`), never the
agent's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fetch_tasks.oracle import OracleEstimator, OracleNoise
from fetch_tasks.resources import networks_on_every_cpu
from perception.estimate import (
    NAVCAMS,
    SIDE_FRAMES,
    Method,
    Observation,
    Source,
    TubeEstimate,
    TubeEstimator,
    estimate_near,
    fused_source,
    wrist_looks,
)
from perception.two_stage import TwoStageConfig, TwoStageEstimator
from perception.uncertainty import CHI2_3_AGREE, agree, fuse, mahalanobis2
from sim.camera import CameraModel
from sim.render import Frame
from sim.scene import World

WRIST_MATCH_RADIUS_M = 0.12
WRIST_SEARCH_RADIUS_M = 0.25
"""With no wrist estimate within :data:`WRIST_MATCH_RADIUS_M` of the NavCam estimate, the
look takes one within this radius (an occluded tube's NavCam estimate can be 10-20 cm
off while the wrist sees the tube; tubes lie at least 18 cm apart in the shipped
scenarios, so it may be a neighbour, which is a tube to fetch too)."""
WORKSPACE_CENTRE_XY = np.array([1.35, 0.0])


def wrist_estimate(estimator: TubeEstimator, obs: Observation, near: TubeEstimate
                   ) -> tuple[TubeEstimate | None, list[TubeEstimate]]:
    """The wrist frame's estimate of the tube ``near`` points at (within
    :data:`WRIST_MATCH_RADIUS_M`, else :data:`WRIST_SEARCH_RADIUS_M`), and all the
    candidates.

    Of the candidates (PnP poses, and mask poses on the plane at ``near``'s height), the
    most certain one that agrees with ``near`` within their uncertainty
    (:func:`perception.uncertainty.agree`); when none agrees, the nearest PnP pose (else
    the nearest mask pose), for :func:`settle` to weigh.
    """
    found = estimate_near(estimator, obs, near)
    dist = [float(np.linalg.norm(e.centre_world - near.centre_world)) for e in found]
    ests = [e for e, d in zip(found, dist, strict=True) if d <= WRIST_MATCH_RADIUS_M] or \
        [e for e, d in zip(found, dist, strict=True) if d <= WRIST_SEARCH_RADIUS_M]
    agreeing = [e for e in ests if agree(e, near)]
    if agreeing:
        return min(agreeing, key=_spread), ests
    best = min(ests, key=lambda e: (Source.parse(e.source).method is Method.MASK,
                                    np.linalg.norm(e.centre_world - near.centre_world)),
               default=None)
    return best, ests


def _spread(est: TubeEstimate) -> float:
    """A scalar size of an estimate's centre uncertainty (m²; inf without one)."""
    return float(np.trace(est.cov_centre)) if est.cov_centre is not None else float("inf")


CONFIDENT_NAVCAM_SIGMA_M = 0.010
"""A NavCam estimate whose centre spread (largest sigma) is under this is trusted over
wrist estimates that contradict it and each other."""

LOOKS_NEARER_RATIO = 0.5
"""Two looks whose centres lie less than this share of the distance from either to the
NavCam estimate outvote it even when they disagree with each other within their
uncertainty: two views from near the tube that both place it far from where the NavCam
pair did."""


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
      estimates whose centres agree, or lie much nearer each other than either lies to
      the NavCam estimate (:data:`LOOKS_NEARER_RATIO`), outvote the NavCam (fused);
      otherwise a confident NavCam estimate (:data:`CONFIDENT_NAVCAM_SIGMA_M`) stands,
      else the most certain wrist estimate; with none at all, the NavCam estimate.
    """
    found = [w for w in looks if w is not None]
    agreeing = [w for w in found if agree(w, navcam_est)]
    if agreeing:
        return Settled(fuse([navcam_est, *agreeing], fused_source(agreeing[-1].source)),
                       wrist=agreeing[-1])
    if not final:
        return Settled(None, found[-1] if found else shifted(navcam_est, -0.04))
    if len(found) >= 2 and (mahalanobis2(found[0], found[1]) <= CHI2_3_AGREE
                            or _nearer_each_other(found[0], found[1], navcam_est)):
        # Two looks at one place outvote the NavCam; their axes are fused by their
        # spreads (a tilt the PnP got wrong in one look need not agree).
        return Settled(fuse(found[:2], fused_source(found[-1].source)), wrist=found[-1])
    sigma = navcam_est.sigma_centre_m
    if not found or (sigma is not None and float(sigma.max()) <= CONFIDENT_NAVCAM_SIGMA_M):
        return Settled(navcam_est)
    best = min(found, key=_spread)
    return Settled(best, wrist=best)


def _nearer_each_other(a: TubeEstimate, b: TubeEstimate, navcam_est: TubeEstimate) -> bool:
    """True when looks ``a`` and ``b`` lie nearer each other than
    :data:`LOOKS_NEARER_RATIO` times the distance from either to ``navcam_est``.

    The wrist covariance is close to the model floor (1.5 mm), so two good looks a few
    millimetres apart already disagree at chi-square; against a NavCam estimate tens of
    millimetres from both, they are still the consensus.
    """
    d_ab = float(np.linalg.norm(a.centre_world - b.centre_world))
    d_nav = min(float(np.linalg.norm(w.centre_world - navcam_est.centre_world)) for w in (a, b))
    return d_ab < LOOKS_NEARER_RATIO * d_nav


def shifted(est: TubeEstimate, dx_m: float) -> TubeEstimate:
    """The same estimate with its centre moved ``dx_m`` along world x (a second viewpoint)."""
    c = est.centre_world.copy()
    c[0] += dx_m
    return TubeEstimate(c, est.axis_world, est.confidence, est.source, est.extras,
                        est.cov_centre, est.cov_axis)


@dataclass
class Stage:
    """One perception stage of an agent: what it saw and what it estimated.

    Attributes:
        name: ``navcam``, ``wrist_1``, ``wrist_2`` (``oracle`` for the oracle's truth).
        observation: the frames and joints it was given (None for the oracle).
        views: the estimator's per-camera detections of the stage (its ``last_views``;
            {} for an estimator that keeps none).
        estimates: the NavCam stage's estimates (in the agent's order); a wrist stage's
            chosen estimate, or none.
        n_candidates: how many estimates the stage's estimator call returned.
        seconds: time spent estimating.
    """

    name: str
    observation: Observation | None
    views: dict
    estimates: list[TubeEstimate]
    n_candidates: int
    seconds: float


@dataclass
class AgentLog:
    """What an agent did in one episode (:meth:`EstimatorAgent.policy` starts a new one).

    Attributes:
        stages: its perception stages in order.
        target: the NavCam estimate of the attempt under way (the last one tried).
        settled: what the looks of that attempt settled on (None before a look).
        commands: every command sent, as (estimate, look?).
    """

    stages: list[Stage] = field(default_factory=list)
    target: TubeEstimate | None = None
    settled: Settled | None = None
    commands: list[tuple[TubeEstimate, bool]] = field(default_factory=list)

    def wrist(self) -> list[Stage]:
        return [s for s in self.stages if s.name.startswith("wrist")]

    def wrist_estimates(self) -> list[TubeEstimate | None]:
        """One per look: its chosen estimate or None."""
        return [s.estimates[0] if s.estimates else None for s in self.wrist()]


def play(env, agent: EstimatorAgent, *, seed: int | None = None, options: dict | None = None,
         on_decision: Callable[[], None] | None = None) -> dict:
    """Plays one episode of ``env`` with ``agent`` and returns the last step's info; when
    the agent gives up (no tube seen, or the planner refused every estimate) an info with
    ``success`` False and ``failure`` ``not_detected`` or the refusal's reason.

    ``on_decision()`` runs after each of the agent's decisions, before the environment
    acts on it (the world is still as the agent saw it), and once when the agent gives up.
    """
    obs, info = env.reset(seed=seed, options=options)
    policy = agent.policy(obs, info)
    refused = None
    try:
        action = next(policy)
        while True:
            if on_decision is not None:
                on_decision()
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                return info
            refused = info.get("failure") or refused
            action = policy.send((obs, info))
    except StopIteration:
        if on_decision is not None:
            on_decision()
        return {"success": False, "failure": refused or "not_detected",
                "detail": "the agent gave up"}


class EstimatorAgent:
    """An estimator (:class:`perception.estimate.TubeEstimator`) as the agent of
    ``fetchbench/TubeFetch-v2`` with ``wrist_looks=2``: the decisions of ``fetchbench run``
    (NavCam estimates in order, skipping those refused before the arm moved, a wrist look,
    a re-look when unsure, the grasp), made from the observation's images, the arm's
    joints and the camera models in ``info`` alone.

    ``run(env, seed)`` plays one episode (:func:`play`). ``log`` is the last episode's
    :class:`AgentLog`. ``frames`` are the images it reads (the environment's ``frames``
    argument): the NavCam pair at reset, the wrist camera after a look.
    """

    frames = {"reset": NAVCAMS, "look": ("wrist",), "grasp": ()}

    def __init__(self, estimator: TubeEstimator) -> None:
        self.estimator = estimator
        self.log = AgentLog()

    @property
    def n_looks(self) -> int:
        return wrist_looks(self.estimator)

    def run(self, env, seed: int) -> dict:
        return play(env, self, seed=seed)

    def policy(self, obs: dict, info: dict):
        """A generator: yields actions, is sent ``(obs, info)`` after each step that did
        not end the episode."""
        self.log = log = AgentLog()
        n_looks = self.n_looks
        for target in self._navcam(obs, info):  # none: the agent gives up at once
            log.target, log.settled = target, None
            if n_looks == 0:  # grasp at the NavCam estimate; refused before moving: the next
                yield self._command(target, look=False)
                continue
            obs, info = yield self._command(target, look=True)
            if not info.get("looked"):
                continue  # the planner refused this one before the arm moved: the next one
            first = self._wrist(obs, info, target)
            settled = log.settled = settle(target, [first], final=n_looks == 1)
            if settled.estimate is None:
                obs, info = yield self._command(settled.look_at, look=True)
                second = self._wrist(obs, info, target) if info.get("looked") else None
                settled = log.settled = settle(target, [first, second], final=True)
            yield self._command(settled.estimate, look=False)
            return

    def _command(self, est: TubeEstimate, *, look: bool) -> np.ndarray:
        self.log.commands.append((est, look))
        return np.r_[est.centre_world, est.axis_world, 1.0 if look else 0.0]

    def _views(self) -> dict:
        """The estimator's detections of its last call, per camera ({} if it keeps none)."""
        views = getattr(self.estimator, "last_views", None)
        return dict(views) if isinstance(views, dict) else {}

    def _navcam(self, obs: dict, info: dict) -> list[TubeEstimate]:
        t0 = time.perf_counter()
        observation = _observation(obs, info["cameras"], NAVCAMS)
        ests = self.estimator.estimate(observation)
        self.log.stages.append(Stage("navcam", observation, self._views(), list(ests),
                                     len(ests), time.perf_counter() - t0))
        return ests

    def _wrist(self, obs: dict, info: dict, near: TubeEstimate) -> TubeEstimate | None:
        t0 = time.perf_counter()
        # With the ground look's second frame when the environment gives it (a pair).
        observation = _observation(obs, info["cameras"], ("wrist", *(
            c for c in SIDE_FRAMES if c in info["cameras"])))
        best, ests = wrist_estimate(self.estimator, observation, near)
        n = len(self.log.wrist()) + 1
        self.log.stages.append(Stage(f"wrist_{n}", observation, self._views(),
                                     [best] if best is not None else [], len(ests),
                                     time.perf_counter() - t0))
        return best


class LearnedAgent(EstimatorAgent):
    """:class:`EstimatorAgent` with the learned two-stage estimator: ``estimator``, an
    already loaded one, else loaded from ``config`` (default: the shipped weights)."""

    def __init__(self, config: TwoStageConfig | None = None, *,
                 estimator: TwoStageEstimator | None = None) -> None:
        super().__init__(estimator or TwoStageEstimator.from_config(config or TwoStageConfig()))

    def policy(self, obs: dict, info: dict):
        # PyTorch's thread count changes the networks' sums in the last digits, and with
        # them the estimates: each episode pins the one every learned episode of
        # ``fetchbench run`` has (something else in the process may have changed it).
        networks_on_every_cpu()
        return super().policy(obs, info)


def rank_estimates(estimates: list[TubeEstimate]) -> list[TubeEstimate]:
    """Most confident first; ties go to the one nearest the workspace centre."""
    return sorted(estimates, key=lambda e: (-round(e.confidence, 6),
                                            float(np.linalg.norm(e.centre_world[:2]
                                                                 - WORKSPACE_CENTRE_XY))))


class OracleAgent(EstimatorAgent):
    """The oracle as an agent: a privileged one, not an estimator under test.

    It reads the truth: the episode's :class:`~sim.scene.World`, which whoever runs the
    episode gives it (the runner does), and no image. It reports every tube's true pose
    plus :class:`~fetch_tasks.oracle.OracleNoise` (:class:`~fetch_tasks.oracle.OracleEstimator`,
    drawn from ``rng``; default: the stream ``fetchbench run`` uses for the world's seed),
    ranked by :func:`rank_estimates`, and grasps them in turn without a look, skipping
    those refused before the arm moved as every agent does.
    """

    frames = {"reset": (), "look": (), "grasp": ()}

    def __init__(self, world: World, noise: OracleNoise | None = None,
                 rng: np.random.Generator | None = None) -> None:
        oracle = OracleEstimator(noise if noise is not None else OracleNoise())
        oracle.bind(world, rng if rng is not None else
                    np.random.default_rng(np.random.SeedSequence([world.seed, 101])))
        super().__init__(oracle)

    @property
    def n_looks(self) -> int:
        return 0

    def _navcam(self, obs: dict, info: dict) -> list[TubeEstimate]:
        t0 = time.perf_counter()
        ests = rank_estimates(self.estimator.estimate())
        self.log.stages.append(Stage("oracle", None, {}, ests, len(ests),
                                     time.perf_counter() - t0))
        return ests


def _observation(obs: dict, cameras: dict, names: tuple[str, ...]) -> Observation:
    return Observation({n: Frame(CameraModel.from_json(n, cameras[n]), obs[n]) for n in names},
                       np.asarray(obs["joints"], float) if "joints" in obs else None)
