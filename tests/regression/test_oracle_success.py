"""Regression: pick success with the zero-noise oracle, per shipped scenario.

Thresholds from the issue: >= 95 % on nominal, >= 85 % on every other scenario.
Seeds: the test range of docs/seeds.md (fast 200,000+, slow 250,000+). The heavier
versions run with ``-m slow``.
"""

from __future__ import annotations

import pytest

from fetch_tasks.episode import EstimatorConfig
from sim.seeds import SLOW_TEST_SEED, TEST_SEED

OTHERS = ("low_sun", "dusty", "occluded", "multi_tube", "high_mast", "mars_yard")
FAST = {"nominal": (10, 0.95)} | {s: (10, 0.85) for s in OTHERS}
SLOW = {"nominal": (100, 0.95)} | {s: (50, 0.85) for s in OTHERS}
ORACLE = EstimatorConfig("oracle")


def _rates(play, plan: dict[str, tuple[int, float]], first_seed: int,
           out_dir) -> dict[str, tuple[float, list]]:
    """Success rate and failures per scenario of ``plan`` (name: episodes, threshold)."""
    return {name: (sum(r.success for r in rs) / len(rs),
                   [(r.seed, r.failure, r.detail) for r in rs if not r.success])
            for name, rs in play(ORACLE, plan, first_seed, out_dir).items()}


@pytest.fixture(scope="module")
def fast_rates(play_per_scenario, tmp_path_factory):
    return _rates(play_per_scenario, FAST, TEST_SEED, tmp_path_factory.mktemp("oracle"))


@pytest.mark.parametrize("name", sorted(FAST))
def test_oracle_pick_success(name, fast_rates):
    rate, failures = fast_rates[name]
    assert rate >= FAST[name][1], failures


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_oracle_pick_success_slow(name, play_per_scenario, tmp_path):
    n, threshold = SLOW[name]
    rate, failures = _rates(play_per_scenario, {name: SLOW[name]}, SLOW_TEST_SEED,
                            tmp_path)[name]
    assert rate >= threshold, failures
