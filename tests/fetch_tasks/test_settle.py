"""The look policy (fetch_tasks.closed_loop.settle): fuse what agrees, look again at what
contradicts, never let a look throw away a better estimate."""

from __future__ import annotations

import numpy as np

from fetch_tasks.closed_loop import settle
from perception.estimate import TubeEstimate
from perception.uncertainty import axis_covariance


def _est(x, sigma_mm, source, axis=(0.0, 1.0, 0.0)):
    a = np.asarray(axis, float)
    return TubeEstimate(np.array([x, 0.0, 0.02]), a, 0.5, source, {},
                        np.diag(np.asarray(sigma_mm, float) ** 2) * 1e-6,
                        axis_covariance(a, np.radians(3.0)))


NAV = _est(1.300, [6, 4, 3], "navcam_stereo")


def test_a_wrist_estimate_that_agrees_is_fused_with_the_navcam_one():
    wrist = _est(1.306, [2, 2, 15], "wrist")
    s = settle(NAV, [wrist], final=False)
    assert s.estimate is not None and s.wrist is wrist and s.look_at is None
    assert s.estimate.source == "fused_wrist"
    assert 1.300 < s.estimate.centre_world[0] < 1.306


def test_a_contradicting_look_asks_for_another_from_over_it():
    far = _est(1.360, [2, 2, 15], "wrist")
    s = settle(NAV, [far], final=False)
    assert s.estimate is None and s.look_at is far
    nothing = settle(NAV, [None], final=False)
    assert nothing.estimate is None
    assert nothing.look_at.centre_world[0] == NAV.centre_world[0] - 0.04


def test_two_agreeing_looks_outvote_the_navcam():
    w1, w2 = _est(1.360, [2, 2, 15], "wrist"), _est(1.362, [2, 2, 15], "wrist")
    s = settle(NAV, [w1, w2], final=True)
    assert 1.360 <= s.estimate.centre_world[0] <= 1.362 and s.wrist is w2


def test_a_confident_navcam_estimate_stands_against_contradicting_looks():
    w1, w2 = _est(1.360, [2, 2, 15], "wrist"), _est(1.240, [2, 2, 15], "wrist")
    assert settle(NAV, [w1, w2], final=True).estimate is NAV
    assert settle(NAV, [None, None], final=True).estimate is NAV
    unsure = _est(1.300, [40, 30, 20], "navcam_left_anchor")
    far = _est(1.420, [2, 2, 15], "wrist")
    assert settle(unsure, [far, None], final=True).estimate.centre_world[0] > 1.4
