"""Regression: pick success with the learned two-stage estimator on the shipped weights.

Seeds 5000+ (never used for training: detector seeds 0..63, keypoints 0..95). Episodes
are deterministic for a seed, so the fast thresholds sit one episode under what the
pipeline reached on exactly these seeds (measured 2026-12-13: nominal 12/12, low_sun 5/6,
dusty 2/6, occluded 4/6, multi_tube 6/6, high_mast 6/6): any lost episode beyond one
fails. The ``slow`` versions (seeds 6000+, 100 nominal / 50 per other scenario, enough to
see a 10-point drop) assert the lower end of the 95 % interval of what 20 episodes per
scenario reached on seeds 1000-1019 (README: 95, 100, 75, 65, 100, 100 %).
"""

from __future__ import annotations

import pytest

import sim
from fetch_tasks.episode import EstimatorConfig, run_episode

LEARNED = EstimatorConfig("learned")
# name: (episodes, minimum successes)
FAST = {"nominal": (12, 11), "low_sun": (6, 4), "dusty": (6, 1), "occluded": (6, 3),
        "multi_tube": (6, 5), "high_mast": (6, 5)}
# name: (episodes, minimum success rate)
SLOW = {"nominal": (100, 0.76), "low_sun": (50, 0.84), "dusty": (50, 0.53),
        "occluded": (50, 0.43), "multi_tube": (50, 0.84), "high_mast": (50, 0.84)}


def _rate(name: str, n: int, first_seed: int) -> tuple[float, list]:
    scenario = sim.load_scenario(name)
    outcomes = [run_episode(scenario, first_seed + i, LEARNED) for i in range(n)]
    failures = [(o.seed, o.failure, o.detail, o.navcam_position_error_mm,
                 o.wrist_position_error_mm) for o in outcomes if not o.success]
    return sum(o.success for o in outcomes) / n, failures


@pytest.mark.parametrize("name", sorted(FAST))
def test_learned_pick_success(name):
    n, least = FAST[name]
    rate, failures = _rate(name, n, 5000)
    assert round(rate * n) >= least, failures


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_learned_pick_success_slow(name):
    n, threshold = SLOW[name]
    rate, failures = _rate(name, n, 6000)
    assert rate >= threshold, failures
