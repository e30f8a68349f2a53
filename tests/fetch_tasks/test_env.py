"""The gymnasium environment: registered, passes check_env, vectorises, is deterministic."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fetch_tasks  # noqa: F401  (registers fetchbench/TubeFetch-v0)
from fetch_tasks.env import TubeFetchEnv
from tests.fetch_tasks.small_scenes import SMALL, TINY, write_scenario

pytestmark = pytest.mark.renderer  # the env's observations are images


@pytest.fixture(scope="module")
def small_scenario(tmp_path_factory) -> str:
    return write_scenario(tmp_path_factory.mktemp("scen"), SMALL)


@pytest.fixture(scope="module")
def tiny_scenario(tmp_path_factory) -> str:
    """A cheap scene, for what checks the interface rather than the scene."""
    return write_scenario(tmp_path_factory.mktemp("scen"), TINY)


def _truth_action(env) -> np.ndarray:
    world = env.unwrapped._world
    T = world.tube_pose(0)
    return np.r_[T[:3, 3], T[:3, 2]].astype(np.float32)


def test_make_and_docstring_spec():
    doc = TubeFetchEnv.__doc__
    for section in ("Task:", "Randomisations", "Success:", "Observations", "Action",
                    "Arguments", "Version history"):
        assert section in doc
    assert "fetchbench/TubeFetch-v0" in gym.registry
    assert gym.spec("fetchbench/TubeFetch-v1").kwargs == {"ground": "perceived"}
    assert gym.spec("fetchbench/TubeFetch-v2").kwargs == {"ground": "perceived",
                                                          "wrist_pair": True}


# The action is a pose in metres in the world frame on purpose, not a normalised box.
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_check_env(tiny_scenario):
    env = gym.make("fetchbench/TubeFetch-v0", scenario=tiny_scenario)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_step_picks_the_tube_with_the_true_pose(small_scenario):
    env = gym.make("fetchbench/TubeFetch-v0", scenario=small_scenario, render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    assert info["world_seed"] == 3
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(_truth_action(env))
    assert reward == 1.0 and terminated and not truncated
    assert info["success"] and info["failure"] is None
    assert info["position_error_mm"] < 0.01
    assert env.render().ndim == 3
    env.close()


def test_same_seed_same_observation_and_info(tiny_scenario):
    env = gym.make("fetchbench/TubeFetch-v0", scenario=tiny_scenario)
    o1, i1 = env.reset(seed=11)
    o2, i2 = env.reset(seed=11)
    for k in o1:
        np.testing.assert_array_equal(o1[k], o2[k])
    assert i1 == i2
    env.close()


def test_sync_vector_env_with_two_workers(tiny_scenario):
    fns = [lambda: gym.make("fetchbench/TubeFetch-v0", scenario=tiny_scenario)] * 2
    envs = gym.vector.SyncVectorEnv(fns)
    obs, info = envs.reset(seed=[3, 4])
    assert obs["navcam_left"].shape == (2, 120, 160, 3)
    assert list(info["world_seed"]) == [3, 4]
    # A command 40 cm away from any tube: both pickups run and miss.
    action = np.tile(np.array([1.3, 0.8, 0.01, 1.0, 0.0, 0.0], np.float32), (2, 1))
    obs, reward, terminated, truncated, info = envs.step(action)
    assert terminated.all() and (reward == 0).all()
    envs.close()


ASYNC_SCRIPT = """
import sys, numpy as np, gymnasium as gym, fetch_tasks
envs = gym.vector.AsyncVectorEnv(  # default start method (fork on Linux)
    [lambda: gym.make("fetchbench/TubeFetch-v0", scenario=sys.argv[1])] * 2)
obs, info = envs.reset(seed=[3, 4])
assert obs["navcam_left"].shape == (2, 120, 160, 3), obs["navcam_left"].shape
assert list(info["world_seed"]) == [3, 4]
action = np.tile(np.array([1.3, 0.8, 0.01, 1.0, 0.0, 0.0], np.float32), (2, 1))
obs, reward, terminated, truncated, info = envs.step(action)
assert terminated.all() and (reward == 0).all()
envs.close()
print("ok")
"""


def test_async_vector_env_with_two_workers(tiny_scenario):
    # A fresh interpreter, like a user's script: forking a process that already holds
    # an OpenGL context (as this test process does) is unsafe with any GL driver.
    result = subprocess.run([sys.executable, "-c", ASYNC_SCRIPT, tiny_scenario],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("ok")


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_check_env_with_looks(tiny_scenario):
    env = gym.make("fetchbench/TubeFetch-v0", scenario=tiny_scenario, wrist_looks=2)
    assert env.action_space.shape == (7,)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_looks_move_the_wrist_camera_and_a_refused_pose_does_not_end_the_episode(
        small_scenario):
    env = gym.make("fetchbench/TubeFetch-v0", scenario=small_scenario, wrist_looks=1)
    obs0, info0 = env.reset(seed=3)
    assert set(info0["cameras"]) == {"navcam_left", "navcam_right", "wrist"}
    truth = _truth_action(env).astype(np.float64)
    # Out of the arm's reach: refused before the arm moves; the episode goes on.
    obs, reward, terminated, truncated, info = env.step(np.r_[2.5, 1.0, 0.0, 1, 0, 0, 1.0])
    assert not terminated and not truncated and reward == 0
    assert info["looked"] is False and info["failure"] == "unreachable"
    # A real look: the arm moved, so the wrist camera's pose and frame changed.
    obs, reward, terminated, truncated, info = env.step(np.r_[truth, 1.0])
    assert info["looked"] and not terminated
    moved = np.array(info["cameras"]["wrist"]["T_world_cam"])
    assert np.linalg.norm(moved[:3, 3] - np.array(info0["cameras"]["wrist"]["T_world_cam"])[:3, 3]
                          ) > 0.05
    assert not np.array_equal(obs["wrist"], obs0["wrist"])
    obs, reward, terminated, truncated, info = env.step(np.r_[truth, 0.0])  # grasp
    assert terminated and reward == 1.0 and info["success"]
    env.close()


def test_v2_a_look_on_the_perceived_ground_holds_the_wrist_pair(small_scenario):
    v1 = gym.make("fetchbench/TubeFetch-v1", scenario=small_scenario, wrist_looks=2)
    assert "wrist_side" not in v1.observation_space.spaces
    v1.close()
    env = gym.make("fetchbench/TubeFetch-v2", scenario=small_scenario, wrist_looks=2)
    obs0, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs0) and not obs0["wrist_side"].any()
    truth = _truth_action(env).astype(np.float64)
    for shift in (0.0, 0.03):  # the first look, then a second one 3 cm along x
        look = truth.copy()
        look[0] += shift
        obs, _, terminated, _, info = env.step(np.r_[look, 1.0])
        assert info["looked"] and not terminated
        assert env.observation_space.contains(obs) and obs["wrist_side"].any()
        # The wrist camera 5 cm to its own right, its orientation kept.
        T_w, T_s = (np.array(info["cameras"][c]["T_world_cam"]) for c in ("wrist",
                                                                          "wrist_side"))
        rel = np.linalg.inv(T_w) @ T_s
        assert rel[:3, 3] == pytest.approx([0.05, 0.0, 0.0], abs=0.005)
        assert np.abs(rel[:3, :3] - np.eye(3)).max() < 0.02
        assert not np.array_equal(obs["wrist_side"], obs["wrist"])
    obs, _, terminated, _, info = env.step(np.r_[truth, 0.0])  # grasp
    assert terminated and not obs["wrist_side"].any()
    env.close()


# Learned episodes of `fetchbench run` (test and held-out seeds), each stored by
# test_one_loop_records (which plays them again through the runner) and covering, on
# 2026-12-24's code: one look (nominal 210000), a collision on the way before any look
# (occluded 1000), two looks fused (1001), two looks and a miss at the NavCam estimate
# (1003), and two looks with a mask pose (1005, 6008). The default run plays one look and
# two looks; -m slow the others.
AGENT_EPISODES = [("nominal", 210000), ("occluded", 1001),
                  *(pytest.param(*e, marks=pytest.mark.slow) for e in [
                      ("occluded", 1000), ("occluded", 1003), ("occluded", 1005),
                      ("occluded", 6008)])]


@pytest.mark.parametrize(("scenario", "seed"), AGENT_EPISODES)
def test_learned_agent_in_the_env_matches_fetchbench_run(scenario, seed):
    import torch

    from fetch_tasks.closed_loop import LearnedAgent
    from tests.fetch_tasks.test_one_loop_records import mismatches, stored_record

    ref = stored_record({"kind": "learned"}, scenario, seed)  # fetchbench run's record
    # As another test may leave it (perception.shards does): the agent pins its own.
    torch.set_num_threads(1)
    env = gym.make("fetchbench/TubeFetch-v2", scenario=scenario, wrist_looks=2)
    info = LearnedAgent().run(env, seed)
    env.close()
    played = {"success": info["success"], "failure": info["failure"]}
    if info.get("position_error_mm") is not None:
        # the same estimate was grasped: to the micrometre on the platform of the records
        played["position_error_mm"] = round(info["position_error_mm"], 3)
    assert mismatches(played, ref) == {}


FAR = [2.5, 1.0, 0.0, 1.0, 0.0, 0.0]  # out of the arm's reach: refused before the arm moves


def test_a_non_finite_action_is_refused_and_a_step_after_the_end_needs_a_reset(
        tiny_scenario, monkeypatch):
    from gymnasium.error import ResetNeeded

    from fetch_tasks.env import InvalidActionError

    env = gym.make("fetchbench/TubeFetch-v0", scenario=tiny_scenario, wrist_looks=1)
    env.reset(seed=3)
    truth = _truth_action(env).astype(np.float64)
    for i in range(7):
        for bad in (np.nan, np.inf, -np.inf):
            action = np.r_[truth, 0.0]
            action[i] = bad
            with pytest.raises(InvalidActionError, match=f"component {i}") as err:
                env.step(action)
            assert isinstance(err.value, ValueError) and err.value.index == i
    assert env.unwrapped._steps == 0  # refusals are no steps
    # The episode ends by truncation (steps stubbed: eight refused poses cost minutes).
    monkeypatch.setattr(env.unwrapped, "_step", lambda a: ({}, 0.0, False, True, {}))
    env.step(np.r_[FAR, 1.0])
    with pytest.raises(ResetNeeded):
        env.step(np.r_[truth, 1.0])  # a look after the end
    env.close()

    env = gym.make("fetchbench/TubeFetch-v0", scenario=tiny_scenario)
    env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(np.array(FAR))
    assert terminated and reward == 0.0
    with pytest.raises(ResetNeeded):  # the pickup is not run (nor paid) again
        env.step(_truth_action(env))
    env.close()


def test_an_env_over_a_built_world_renders_what_it_is_asked_with_the_callers_renderer(
        tiny_scenario):
    import sim
    from sim.render import Renderer

    scenario = sim.load_scenario(tiny_scenario)
    world = sim.build_scene(scenario, 3)
    renderer = Renderer.for_scenario(scenario)
    ticks, plans = [], []
    env = TubeFetchEnv(scenario, wrist_looks=1, frames={"reset": ("navcam_left",), "look": (),
                                                        "grasp": ()},
                       renderer=renderer, step_hook=lambda w: ticks.append(w.data.time),
                       on_plan=plans.append)
    obs, info = env.reset(seed=3, options={"world": world})
    assert info["world_seed"] == 3 and env._world is world
    assert env.observation_space.contains(obs)
    assert obs["navcam_left"].any() and not obs["navcam_right"].any() and not obs["wrist"].any()
    plain = TubeFetchEnv(tiny_scenario)
    np.testing.assert_array_equal(plain.reset(seed=3)[0]["navcam_left"], obs["navcam_left"])
    plain.close()
    obs, _, terminated, _, info = env.step(np.r_[FAR, 1.0])  # refused before moving
    assert not terminated and env.last_attempt.failure == "unreachable" and not ticks
    T = world.tube_pose(0)
    obs, reward, terminated, _, info = env.step(np.r_[T[:3, 3], T[:3, 2], 0.0])
    assert terminated and reward == 1.0 and env.last_attempt.success
    assert ticks and len(plans) >= 2  # the refused plan, then the grasp's
    assert not obs["wrist"].any()  # nothing rendered after the grasp
    env.close()
    renderer.bind(world)
    assert renderer.rgb("wrist").any()  # the caller's renderer stays open
    renderer.close()
    with pytest.raises(ValueError, match="seed 4 for a world of seed 3"):
        env.reset(seed=4, options={"world": world})
