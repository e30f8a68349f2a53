"""Plug-in estimators (``--estimator tests.fetch_tasks.stub_estimators:NAME``) that drive
the loop down its rarer paths: nothing seen, estimates the planner refuses before the
arm moves (first, or all of them), no wrist look. ``test_one_loop_records.py`` replays
their stored records."""

from __future__ import annotations

import numpy as np

from perception.estimate import Observation, TubeEstimate
from perception.two_stage import TwoStageConfig, TwoStageEstimator

# Out of the arm's reach (the first outside the environment's action box: it is clipped).
FAR = [TubeEstimate(np.array([3.0, 0.0, 0.05]), np.array([1.0, 0.0, 0.0]), 0.99, "far"),
       TubeEstimate(np.array([2.4, 0.95, 0.05]), np.array([0.0, 1.0, 0.0]), 0.98, "far")]


class _Nothing:
    def estimate(self, observation: Observation) -> list[TubeEstimate]:
        return []


class _Learned:
    """The learned estimator with ``FAR`` first (``far``: and nothing else)."""

    def __init__(self, *, far: bool, learned: bool, wrist_looks: int = 2) -> None:
        self._inner = TwoStageEstimator.from_config(TwoStageConfig())
        self._far, self._learned, self.wrist_looks = far, learned, wrist_looks

    @property
    def last_views(self):
        return self._inner.last_views

    def estimate(self, observation: Observation) -> list[TubeEstimate]:
        ests = self._inner.estimate(observation) if self._learned else []
        return (list(FAR) if self._far else []) + list(ests)

    def estimate_near(self, observation: Observation, prior: TubeEstimate):
        return self._inner.estimate_near(observation, prior)


def nothing() -> _Nothing:
    return _Nothing()


def far_first() -> _Learned:
    return _Learned(far=True, learned=True)


def far_only() -> _Learned:
    return _Learned(far=True, learned=False)


def no_looks() -> _Learned:
    return _Learned(far=False, learned=True, wrist_looks=0)
