"""Regression: pick success with the learned two-stage estimator on the shipped weights.

The test seeds of the protocol (``sim.seeds``, ``docs/seeds.md``): 200,000+ for the fast
run, 250,000+ for the ``slow`` one; never used for training (0-99,999), tuning
(development seeds 100,000+) or the reported figures (1,000,000+). An episode is
deterministic for its seed, so the thresholds sit a little under what the pipeline
reached on exactly these seeds: any regression that loses more episodes than the margin
fails.

- fast (default run), measured 2026-12-24 (seventh session) on the keypoint weights
  shipped then (heatmap + axis trained to a budget, docs/keypoints.md): nominal 12/12,
  low_sun 6/6, dusty 5/6 (200004 not detected), occluded 6/6, multi_tube 6/6, high_mast
  6/6; one episode of margin each. The weights before had made 12, 6, 5, 6, 6 and 5
  on the same seeds (2026-12-23).
- ``slow`` (100 nominal and 50 per other scenario), measured the same day on the same
  weights: nominal 100/100, low_sun 49/50 (a descent refused), dusty 45/50 (3 not
  detected; 2 grasped at NavCam estimates 31 and 61 mm off that stood against the
  looks, one of which was 0.8 mm off), occluded 47/50 (a grasp at a NavCam estimate
  25 mm off that stood against a look 0.8 mm off, a move the perceived map refused, a
  pad on a rock), multi_tube 50/50, high_mast 50/50; a margin of 3 episodes (nominal)
  or 2 (the others), so a 10-point drop (10 or 5 episodes) is caught while a change of
  rendering by a driver's rounding that flips one borderline grasp is not. The weights
  before had made 97, 48, 46, 43, 50 and 50 (2026-12-18, the code of then).
- The looks-nearer rule (eighth session of 2026-12-24, ``LOOKS_NEARER_RATIO``): replaying
  ``settle()`` on the stored looks of both sets changed 2 of 388 episodes, dusty 250049
  (grasped 61.4 -> 14.5 mm) and occluded 250044 (24.9 -> 5.2 mm), both lost before and
  both lifted when run again; every other episode's decision, and so its outcome, is
  unchanged (``python scripts/looks_worse.py RUN_DIR... --changed``). Slow now: dusty
  46/50 and occluded 48/50, floors one higher (44, 46); fast unchanged.
- New detector weights (2026-12-25, docs/detector/candidate.md), fast measured again:
  nominal 12/12, low_sun 6/6, dusty 6/6 (200004, not detected before, now lifted),
  occluded 6/6, multi_tube 6/6, high_mast 6/6; the dusty floor one higher (5), one
  episode of margin each. The ``slow`` set, measured on these weights the next session:
  nominal 100/100, low_sun 50/50, dusty 47/50 (250022 and 250036 not detected; 250005
  grasped at a NavCam estimate 67 mm off and missed), occluded 48/50 (a move the
  perceived map refused after the look, a pad on a rock), multi_tube 50/50, high_mast
  50/50 (the detector before: 100, 49, 46, 48, 50, 50); floors with the same margins,
  low_sun and dusty one higher (48, 45).
- The NavCam step for a tube with one end hidden (``one_end_stereo``, the thirteenth
  session of 2026-12-25): the slow dusty and occluded sets played again gave the same
  outcomes (47/50 and 48/50, the same failures); the fast set passed in the full run.
- The NavCam step for an estimate standing steeper than a lying tube (``lying_stereo``,
  the fifteenth session of 2026-12-25), the slow set played again: nominal 100/100,
  low_sun 50/50, dusty 48/50 (250022 and 250036 not detected; 250005 now lifted),
  occluded 48/50 (250014, a move the perceived map refused after the look; 250048, a pad
  on a rock), multi_tube 50/50, high_mast 50/50. The floors are unchanged.
"""

from __future__ import annotations

import pytest

from fetch_tasks.episode import EstimatorConfig
from sim.seeds import SLOW_TEST_SEED, TEST_SEED

pytestmark = pytest.mark.renderer

LEARNED = EstimatorConfig("learned")
# name: (episodes, minimum successes)
FAST = {"nominal": (12, 11), "low_sun": (6, 5), "dusty": (6, 5), "occluded": (6, 5),
        "multi_tube": (6, 5), "high_mast": (6, 5)}
# name: (episodes, minimum successes)
SLOW = {"nominal": (100, 97), "low_sun": (50, 48), "dusty": (50, 45), "occluded": (50, 46),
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
