"""Faults inside an episode become that episode's failure ``error``; the run goes on.

Each kind is injected into the first of two episodes (an exception, unstable
physics, a full contact buffer, a NaN estimate); the second must still run and
succeed. A renderer that cannot start stops the run at once, with a sentence
that says how to fix it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

import fetch_tasks.episode as episode_mod
import sim
from fetch_tasks.arm import Executor
from fetch_tasks.cli import main
from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.oracle import OracleEstimator
from fetch_tasks.pickup import Pickup
from fetch_tasks.records import Outcome
from fetch_tasks.runner import EpisodeSpec, run_episodes
from perception.estimate import TubeEstimate
from sim.seeds import REPORT_SEED

FAULTY, HEALTHY = 1000, 1001


@pytest.fixture
def cached_builds(monkeypatch, world_factory, tmp_path):
    """Episodes take cached worlds instead of building them (a build costs ~2 s)."""
    monkeypatch.setattr(episode_mod, "build_scene", lambda sc, seed: world_factory(sc.name, seed))
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT where it runs


def _run_two(tmp_path) -> list[Outcome]:
    scenario = sim.load_scenario("nominal")
    specs = [EpisodeSpec(scenario, seed, EstimatorConfig()) for seed in (FAULTY, HEALTHY)]
    records = run_episodes(specs, tmp_path / "run", progress=False)
    on_disk = [json.loads(line) for line in (tmp_path / "run" / "results.jsonl").open()]
    assert on_disk == [r.to_json() for r in records]
    faulty, healthy = records
    assert (faulty.seed, faulty.success, faulty.failure) == (FAULTY, False, "error")
    assert (healthy.seed, healthy.success, healthy.failure) == (HEALTHY, True, None)
    return records


def _inject_tick(monkeypatch, at_tick: int, fault) -> None:
    """Calls ``fault(world)`` before the ``at_tick``-th control tick of the faulty episode."""
    original = Executor._tick
    ticks = {"n": 0}

    def tick(self: Executor) -> None:
        if self.world.seed == FAULTY:
            ticks["n"] += 1
            if ticks["n"] == at_tick:
                fault(self.world)
        original(self)

    monkeypatch.setattr(Executor, "_tick", tick)


def test_an_exception_is_recorded_with_its_traceback(cached_builds, monkeypatch, tmp_path):
    original = Pickup.begin  # where every attempt starts (the env's steps begin it)

    def begin(self, estimate, **kw):
        if self.world.seed == FAULTY:
            raise RuntimeError("injected bug")
        return original(self, estimate, **kw)

    monkeypatch.setattr(Pickup, "begin", begin)
    faulty, _ = _run_two(tmp_path)
    assert faulty.detail == "RuntimeError: injected bug"
    assert "RuntimeError: injected bug" in faulty.traceback  # a bug keeps its trace


def test_unstable_physics_is_an_error_not_a_silent_reset(cached_builds, monkeypatch, tmp_path):
    def explode(world):  # a force no tube survives: MuJoCo sees a huge acceleration
        dof = world.model.body_dofadr[world.tubes[0].body_id]
        world.data.qfrc_applied[dof] = 1e30

    _inject_tick(monkeypatch, 40, explode)
    faulty, _ = _run_two(tmp_path)
    assert faulty.detail.startswith("PhysicsError: motion at t=0.40 s: MuJoCo reported "
                                       "mjWARN_BADQACC x1: Nan, Inf or huge value in QACC")
    assert faulty.traceback is None  # an expected fault explains itself


def test_a_full_contact_buffer_is_an_error(cached_builds, monkeypatch, tmp_path):
    def overflow(world):  # what MuJoCo records when the arena cannot hold the contacts
        stat = world.data.warning[int(mujoco.mjtWarning.mjWARN_CONTACTFULL)]
        stat.number += 1
        stat.lastinfo = 5000

    _inject_tick(monkeypatch, 10, overflow)
    faulty, _ = _run_two(tmp_path)
    assert "mjWARN_CONTACTFULL x1: Too many contacts" in faulty.detail
    assert "(ncon = 5000)" in faulty.detail


def test_a_nan_estimate_is_an_error(cached_builds, monkeypatch, tmp_path):
    original = OracleEstimator.estimate

    def estimate(self, observation=None):  # an estimator whose arithmetic went wrong
        if self.world.seed == FAULTY:
            return [TubeEstimate(np.full(3, np.nan), np.array([1.0, 0.0, 0.0]))]
        return original(self, observation)

    monkeypatch.setattr(OracleEstimator, "estimate", estimate)
    faulty, _ = _run_two(tmp_path)
    assert faulty.detail.startswith("ValueError: invalid tube estimate: centre [nan nan nan]")


def test_a_renderer_that_cannot_start_stops_the_run_at_once(monkeypatch, tmp_path, capsys):
    import fetch_tasks.runner as runner_mod

    calls = []

    def run_episode(scenario, seed, config, **kwargs):  # kwargs: resources, recording
        calls.append(seed)
        raise sim.RenderError("the off-screen renderer (MUJOCO_GL=egl) could not start: "
                              "no display. To fix it, install Mesa's EGL")

    monkeypatch.setattr(runner_mod, "run_episode", run_episode)
    out = tmp_path / "run"
    code = main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "3",
                 "--workers", "1",
                 "--out", str(out)])
    assert code == 2
    assert calls == [REPORT_SEED]  # the first episode; not once per episode
    err = capsys.readouterr().err
    assert "could not start" in err and f"--resume {out}" in err
    assert "Traceback" not in err


def _render(env: dict[str, str], tmp_path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fetch_tasks.cli", "render", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
        env={**os.environ, **env})


@pytest.mark.parametrize(("env", "message"), [
    ({"MUJOCO_GL": "bogus"}, "MUJOCO_GL='bogus' is not a backend fetchbench can use. To fix "
                             "it, unset MUJOCO_GL"),
    ({"MUJOCO_GL": "egl", "MUJOCO_EGL_DEVICE_ID": "99"},
     "the off-screen renderer (MUJOCO_GL=egl) could not start"),
])
def test_no_renderer_is_one_paragraph_with_the_fix(tmp_path, env, message):
    result = _render(env, tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("fetchbench render: error: ")
    assert message in result.stderr
    assert "apt-get install libegl1 libgl1-mesa-dri" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "r").exists()  # stopped before building or writing anything


def test_a_bad_backend_does_not_break_what_needs_no_renderer(tmp_path):
    result = subprocess.run([sys.executable, "-m", "fetch_tasks.cli", "scenarios"],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path,
                            env={**os.environ, "MUJOCO_GL": "bogus"})
    assert result.returncode == 0, result.stderr
    assert "nominal" in result.stdout
