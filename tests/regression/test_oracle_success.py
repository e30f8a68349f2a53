"""Regression: pick success with the zero-noise oracle, per shipped scenario.

Thresholds from the issue: >= 95 % on nominal, >= 85 % on every other scenario.
Seeds: the test range of docs/seeds.md (fast 200,000+, slow 250,000+). The heavier
versions run with ``-m slow``.
"""

from __future__ import annotations

import pytest

import sim
from fetch_tasks.episode import run_episode
from sim.seeds import SLOW_TEST_SEED, TEST_SEED

OTHERS = ("low_sun", "dusty", "occluded", "multi_tube", "high_mast", "mars_yard")
FAST = {"nominal": (10, 0.95)} | {s: (10, 0.85) for s in OTHERS}
SLOW = {"nominal": (100, 0.95)} | {s: (50, 0.85) for s in OTHERS}


def _rate(name: str, n: int, first_seed: int = TEST_SEED) -> tuple[float, list]:
    scenario = sim.load_scenario(name)
    outcomes = [run_episode(scenario, first_seed + i) for i in range(n)]
    failures = [(o.seed, o.failure, o.detail) for o in outcomes if not o.success]
    return sum(o.success for o in outcomes) / n, failures


@pytest.mark.parametrize("name", sorted(FAST))
def test_oracle_pick_success(name):
    n, threshold = FAST[name]
    rate, failures = _rate(name, n)
    assert rate >= threshold, failures


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_oracle_pick_success_slow(name):
    n, threshold = SLOW[name]
    rate, failures = _rate(name, n, first_seed=SLOW_TEST_SEED)
    assert rate >= threshold, failures
