"""What the regression tests share: a plan of episodes per scenario played in one run of
``fetchbench run``'s runner."""

from __future__ import annotations

import os

import pytest

import sim
from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.records import Outcome
from fetch_tasks.runner import EpisodeSpec, run_episodes


@pytest.fixture(scope="session")
def play_per_scenario():
    """``play(config, plan, first_seed, out_dir)``: the records per scenario of ``plan``
    (name: (episodes, anything)), seeds ``first_seed ..`` of each, all in one run of the
    runner (as many workers as cores, up to 2; the outcomes do not depend on it)."""

    def play(config: EstimatorConfig, plan: dict[str, tuple], first_seed: int,
             out_dir) -> dict[str, list[Outcome]]:
        specs = [EpisodeSpec(sim.load_scenario(name), first_seed + i, config)
                 for name, (n, *_) in sorted(plan.items()) for i in range(n)]
        records = run_episodes(specs, out_dir, workers=min(2, os.cpu_count() or 1),
                               progress=False)
        by = {name: [r for r in records if r.scenario == name] for name in plan}
        assert {name: len(rs) for name, rs in by.items()} == \
            {name: n for name, (n, *_) in plan.items()}
        return by

    return play
