"""Regression: pick success with the learned two-stage estimator on the shipped weights.

The test seeds of the protocol (``sim.seeds``, ``docs/seeds.md``): 200,000+ for the fast
run, 250,000+ for the ``slow`` one; never used for training (0-99,999), tuning
(development seeds 100,000+) or the reported figures (1,000,000+). An episode is
deterministic for its seed, so the thresholds sit a little under what the pipeline
reached on exactly these seeds (measured 2026-12-18, planning on the perceived ground,
the learned estimator's default since then; the fast set again on 2026-12-23, after the
map's rover blind spot and the wider wrist search): any regression that loses more
episodes than the margin fails.

- fast (default run), 2026-12-23: nominal 12/12, low_sun 6/6, dusty 5/6 (one not
  detected; a tube knocked 2.5 cm away by a grasp 52 mm off is now picked), occluded
  6/6, multi_tube 6/6, high_mast 5/6 (a descent the perceived map refused after the
  look); one episode of margin (low_sun two).
- ``slow`` (100 nominal and 50 per other scenario; measured 2026-12-18, not again
  since: the changes of 2026-12-23 lost no development or fast-set episode, so these
  floors stand): nominal 97/100 (2 descents refused
  by the perceived map, pads 2 mm under its surface, and 1 missed), low_sun 48/50
  (2 missed), dusty 46/50 (3 not detected, 1 slipped), occluded 43/50 (most of the 7
  refused by the perceived map after the looks), multi_tube 50/50, high_mast 50/50; a
  margin of 3 episodes (nominal) or 2 (the others), so a 10-point drop (10 or 5
  episodes) is caught while a change of rendering by a driver's rounding that flips
  one borderline grasp is not.
"""

from __future__ import annotations

import pytest

from fetch_tasks.episode import EstimatorConfig
from sim.seeds import SLOW_TEST_SEED, TEST_SEED

pytestmark = pytest.mark.renderer

LEARNED = EstimatorConfig("learned")
# name: (episodes, minimum successes)
FAST = {"nominal": (12, 11), "low_sun": (6, 4), "dusty": (6, 4), "occluded": (6, 5),
        "multi_tube": (6, 5), "high_mast": (6, 4)}
# name: (episodes, minimum successes)
SLOW = {"nominal": (100, 94), "low_sun": (50, 46), "dusty": (50, 44), "occluded": (50, 41),
        "multi_tube": (50, 48), "high_mast": (50, 48)}


def _rates(play, plan: dict[str, tuple[int, int]], first_seed: int,
           out_dir) -> dict[str, tuple[float, list]]:
    """Success rate and failures per scenario of ``plan`` (name: episodes, least)."""
    out = {}
    for name, rs in play(LEARNED, plan, first_seed, out_dir).items():
        n = len(rs)
        failures = [(r.seed, r.failure, r.detail, r.navcam_position_error_mm,
                     r.wrist_position_error_mm) for r in rs if not r.success]
        rate = sum(r.success for r in rs) / n
        print(f"learned {name} seeds {first_seed}..{first_seed + n - 1}: "
              f"{round(rate * n)}/{n}; failures {failures}")
        out[name] = (rate, failures)
    return out


@pytest.fixture(scope="module")
def fast_rates(play_per_scenario, tmp_path_factory):
    return _rates(play_per_scenario, FAST, TEST_SEED, tmp_path_factory.mktemp("learned"))


@pytest.mark.parametrize("name", sorted(FAST))
def test_learned_pick_success(name, fast_rates):
    n, least = FAST[name]
    rate, failures = fast_rates[name]
    assert round(rate * n) >= least, failures


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_learned_pick_success_slow(name, play_per_scenario, tmp_path):
    n, least = SLOW[name]
    rate, failures = _rates(play_per_scenario, {name: SLOW[name]}, SLOW_TEST_SEED,
                            tmp_path)[name]
    assert round(rate * n) >= least, failures
