"""The look policy (fetch_tasks.closed_loop.settle): fuse what agrees, look again at what
contradicts, never let a look throw away a better estimate."""

from __future__ import annotations

import numpy as np

from fetch_tasks.closed_loop import settle, wrist_estimate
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


def test_two_looks_at_one_place_outvote_the_navcam_though_their_tilts_differ():
    # Development seed occluded 100033: two looks 6 mm apart, their axes 18 deg apart (a
    # PnP tilt), against a confident NavCam estimate 49 mm off; the NavCam one stood
    # and the descent at it hit the ground.
    tilted = np.array([0.0, np.cos(np.radians(18)), np.sin(np.radians(18))])
    w1, w2 = _est(1.360, [2, 2, 15], "wrist"), _est(1.362, [2, 2, 15], "wrist", tilted)
    s = settle(NAV, [w1, w2], final=True)
    assert s.estimate.source == "fused_wrist" and 1.360 <= s.estimate.centre_world[0] <= 1.362
    # The fused axis lies between the two.
    tilt = np.degrees(np.arcsin(abs(s.estimate.axis_world[2])))
    assert 0.0 < tilt < 18.0


def test_two_looks_far_nearer_each_other_than_the_navcam_outvote_it():
    # Development seed occluded 100176: two looks 1.2 and 13.4 mm from the truth (13.5 mm
    # apart: they disagree at the wrist's 1.5 mm floor), both 40 mm from a confident
    # NavCam estimate 41 mm off; the NavCam estimate stood.
    w1, w2 = _est(1.340, [1, 1, 1], "wrist"), _est(1.353, [1, 1, 1], "wrist")
    s = settle(NAV, [w1, w2], final=True)
    assert s.estimate.source == "fused_wrist" and 1.340 < s.estimate.centre_world[0] < 1.353
    # Looks as far from each other as from the NavCam estimate do not outvote it.
    w3 = _est(1.380, [1, 1, 1], "wrist")
    assert settle(NAV, [w1, w3], final=True).estimate is NAV


def test_a_confident_navcam_estimate_stands_against_contradicting_looks():
    w1, w2 = _est(1.360, [2, 2, 15], "wrist"), _est(1.240, [2, 2, 15], "wrist")
    assert settle(NAV, [w1, w2], final=True).estimate is NAV
    assert settle(NAV, [None, None], final=True).estimate is NAV
    unsure = _est(1.300, [40, 30, 20], "navcam_left_anchor")
    far = _est(1.420, [2, 2, 15], "wrist")
    assert settle(unsure, [far, None], final=True).estimate.centre_world[0] > 1.4


class _Candidates:
    """An estimator whose wrist look returns the given candidates (for wrist_estimate)."""

    def __init__(self, candidates):
        self.candidates = candidates

    def estimate(self, observation):
        return list(self.candidates)

    def estimate_near(self, observation, prior):
        return list(self.candidates)


def test_the_wrist_takes_a_tube_farther_from_the_navcam_estimate_only_when_none_is_near():
    # Development seed occluded 100042: the wrist estimate was 1 mm from the truth and
    # 127 mm from the NavCam one (on the occluding rock); it was dropped, and the grasp
    # at the NavCam estimate closed on nothing.
    far = _est(1.427, [1, 1, 4], "wrist")
    best, cands = wrist_estimate(_Candidates([far]), None, NAV)
    assert best is far and cands == [far]
    near = _est(1.350, [1, 1, 4], "wrist")
    best, cands = wrist_estimate(_Candidates([far, near]), None, NAV)
    assert best is near and cands == [near]
    too_far = _est(1.560, [1, 1, 4], "wrist")
    assert wrist_estimate(_Candidates([too_far]), None, NAV) == (None, [])
