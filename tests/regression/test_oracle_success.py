"""Regression: pick success with the zero-noise oracle, per shipped scenario.

Thresholds from the issue: >= 95 % on nominal, >= 85 % on every other scenario.
Seeds: the test range of docs/seeds.md (fast 200,000+, slow 250,000+). The heavier
versions run with ``-m slow``.
"""

from __future__ import annotations

import os

import pytest

import sim
from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.runner import EpisodeSpec, run_episodes
from sim.seeds import SLOW_TEST_SEED, TEST_SEED

OTHERS = ("low_sun", "dusty", "occluded", "multi_tube", "high_mast", "mars_yard")
FAST = {"nominal": (10, 0.95)} | {s: (10, 0.85) for s in OTHERS}
SLOW = {"nominal": (100, 0.95)} | {s: (50, 0.85) for s in OTHERS}
ORACLE = EstimatorConfig("oracle")


def _rates(plan: dict[str, tuple[int, float]], first_seed: int,
           out_dir) -> dict[str, tuple[float, list]]:
    """Success rate and failures per scenario of ``plan`` (name: episodes, threshold),
    all played in one run of ``fetchbench run``'s runner (as many workers as cores, up
    to 2; the outcomes do not depend on it)."""
    specs = [EpisodeSpec(sim.load_scenario(name), first_seed + i, ORACLE)
             for name, (n, _) in sorted(plan.items()) for i in range(n)]
    records = run_episodes(specs, out_dir, workers=min(2, os.cpu_count() or 1),
                           progress=False)
    out = {}
    for name, (n, _) in plan.items():
        rs = [r for r in records if r["scenario"] == name]
        assert len(rs) == n
        out[name] = (sum(r["success"] for r in rs) / n,
                     [(r["seed"], r["failure"], r["detail"]) for r in rs if not r["success"]])
    return out


@pytest.fixture(scope="module")
def fast_rates(tmp_path_factory):
    return _rates(FAST, TEST_SEED, tmp_path_factory.mktemp("oracle"))


@pytest.mark.parametrize("name", sorted(FAST))
def test_oracle_pick_success(name, fast_rates):
    rate, failures = fast_rates[name]
    assert rate >= FAST[name][1], failures


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_oracle_pick_success_slow(name, tmp_path):
    n, threshold = SLOW[name]
    rate, failures = _rates({name: SLOW[name]}, SLOW_TEST_SEED, tmp_path)[name]
    assert rate >= threshold, failures
