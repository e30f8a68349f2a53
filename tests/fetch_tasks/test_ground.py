"""The planner's ground models: the perceived map against the truth, its collision check,
and the point of it all: a learned episode on the perceived ground never reads the
world's terrain or rocks while it perceives, plans and moves."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from fetch_tasks.arm import Arm
from fetch_tasks.closed_loop import NAVCAMS
from fetch_tasks.env import TubeFetchEnv
from fetch_tasks.episode import EstimatorConfig, _run
from fetch_tasks.ground import ExactGround, PerceivedGround, geom_surface_points, perceived_ground
from fetch_tasks.resources import EpisodeResources

DEV_SEED = 100_003  # a development seed (docs/seeds.md)


class _Forbidden:
    """Stands in for the world's terrain or rock list: any use raises."""

    def __init__(self, what: str) -> None:
        self._what = what

    def _refuse(self, *_a, **_k):
        raise AssertionError(f"the planner read the world's {self._what}")

    __getattr__ = __iter__ = __len__ = __getitem__ = __bool__ = _refuse


@pytest.fixture(scope="module")
def resources():
    with EpisodeResources() as r:
        yield r


def observe(world, cameras):
    with EpisodeResources() as r:
        return r.observe(world, cameras)


def _perceived(world) -> PerceivedGround:
    obs = observe(world, NAVCAMS)
    return perceived_ground(world.model, world.data, world.geometry,
                            obs.frames["navcam_left"], obs.frames["navcam_right"])


@pytest.mark.renderer
def test_the_perceived_ground_is_within_millimetres_of_the_terrain(world_factory):
    world = world_factory("nominal", DEV_SEED)
    g = _perceived(world)
    m = g.map
    X, Y = m.cell_centres()
    base = world.data.body("shoulder").xpos[:2]
    reach = (np.hypot(X - base[0], Y - base[1]) >= 1.0) & (np.hypot(X - base[0], Y - base[1])
                                                           <= 1.7)
    seen = reach & m.observed & ~m.obstacle
    assert seen.sum() > 5000
    err = np.abs(m.ground - world.terrain.height_at(X, Y))[seen]
    assert np.median(err) < 0.003 and np.percentile(err, 90) < 0.010
    # The rover's own body is not ground: nothing in front of it stands up like a deck,
    # and under its arm lies the ground its wheels stand on.
    assert np.percentile(m.surface[reach], 99) < 0.15
    assert abs(float(m.surface_at(*base))) < 0.02


@pytest.mark.renderer
def test_the_perceived_check_finds_the_ground_and_the_rover_but_not_the_tubes(world_factory):
    world = world_factory("nominal", DEV_SEED)
    g = _perceived(world)
    arm = Arm(world, g)
    assert arm.collisions(arm.home) == []
    own = g.self_model.body_rootid[g.self_model.geom_bodyid] == g.self_model.body("rover").id
    assert not g.self_model.geom_contype[~own].any()  # only the rover collides
    assert not g.self_model.geom_conaffinity[~own].any()
    assert world.model.geom_contype[~own].any()  # (the scene's model is untouched)
    # The tcp pushed 4 cm under the ground in front of the rover.
    T = arm.tcp_pose(arm.home)
    T[:3, 3] = [1.3, 0.0, float(world.terrain.height_at(1.3, 0.0)) - 0.04]
    res = arm.ik(T)
    assert res.ok
    hits = arm.collisions(res.q)
    assert hits and "perceived ground" in hits[0]
    assert ExactGround(world).arm_collisions(arm, arm._at(res.q))  # the truth agrees


@pytest.mark.parametrize("geom_type", ["BOX", "CAPSULE", "CYLINDER", "SPHERE"])
def test_surface_samples_lie_on_the_geom(geom_type):
    import mujoco

    t = getattr(mujoco.mjtGeom, f"mjGEOM_{geom_type}")
    size = np.array([0.03, 0.05, 0.02])
    p = geom_surface_points(t, size)
    if geom_type == "BOX":
        d = np.max(np.abs(p) / size, axis=1)
        assert np.allclose(d, 1.0)
    elif geom_type == "SPHERE":
        assert np.allclose(np.linalg.norm(p, axis=1), 0.03)
    else:
        r, hz = size[0], size[1]
        radial = np.linalg.norm(p[:, :2], axis=1)
        if geom_type == "CAPSULE":
            z = np.clip(p[:, 2], -hz, hz)
            assert np.allclose(np.hypot(radial, p[:, 2] - z), r)
        else:
            assert np.all((np.isclose(radial, r)) | np.isclose(np.abs(p[:, 2]), hz))
    assert len(p) > 20


@pytest.mark.renderer
@pytest.mark.parametrize("scenario", ["nominal", "occluded"])
def test_a_learned_episode_on_the_perceived_ground_never_reads_the_terrain_or_rocks(
        scenario, monkeypatch, resources):
    world = sim.build_scene(sim.load_scenario(scenario), DEV_SEED)
    truth = world.terrain, world.rocks
    attempts = []

    def guarded(real):
        # The environment's reset (frames, ground map) and steps (planning and moving) with
        # the guards in place; the agent sees no world; judging the outcome (and scoring
        # it) is the world's business, after.
        def call(self, *args, **kwargs):
            world.terrain, world.rocks = _Forbidden("terrain"), _Forbidden("rocks")
            try:
                out = real(self, *args, **kwargs)
            finally:
                world.terrain, world.rocks = truth
            attempts.append(out)
            return out
        return call

    monkeypatch.setattr(TubeFetchEnv, "reset", guarded(TubeFetchEnv.reset))
    monkeypatch.setattr(TubeFetchEnv, "step", guarded(TubeFetchEnv.step))
    with pytest.raises(AssertionError, match="the planner read the world's terrain"):
        _run(world, EstimatorConfig("learned", ground="exact"), None, resources)  # it bites
    world.reset("stow")
    out = _run(world, EstimatorConfig("learned", ground="perceived"), None, resources)
    assert out.ground == "perceived" and attempts
    assert out.failure not in ("error", "not_detected")
    assert out.grasp_ground_error_mm is not None


@pytest.mark.renderer
def test_the_ground_choice_is_checked_labelled_and_recorded(tmp_path):
    import json

    from fetch_tasks.cli import main

    # An estimator under test plans on what the rover perceives; the oracle on the truth.
    assert EstimatorConfig("learned").ground == "perceived"
    assert EstimatorConfig("oracle").ground == "exact"
    assert EstimatorConfig("learned").label() == "learned"
    assert EstimatorConfig("learned", ground="exact").label() == "learned[exact ground]"
    assert EstimatorConfig("oracle", ground="perceived").label() == "oracle[perceived ground]"
    with pytest.raises(ValueError, match="allowed: exact, perceived"):
        EstimatorConfig("learned", ground="lidar")
    out = tmp_path / "run"
    assert main(["run", "--estimator", "oracle", "--ground", "perceived", "--scenario",
                 "nominal", "--episodes", "1", "--seed", str(DEV_SEED), "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["estimator_config"]["ground"] == "perceived"
    record = json.loads((out / "results.jsonl").read_text().splitlines()[0])
    assert record["ground"] == "perceived" and record["grasp_ground_error_mm"] is not None
    assert abs(record["grasp_ground_error_mm"]) < 10
    # No wrist look (the oracle): the ground look still maps the ground, then the grasp.
    assert record["success"], record["detail"]


@pytest.mark.renderer
def test_the_wrist_pair_maps_the_ground_under_it(world_factory):
    from tests.conftest import wrist_pair_over_tube

    world = world_factory("occluded", DEV_SEED)
    g = _perceived(world)
    first, second = wrist_pair_over_tube(world, Arm(world, g),
                                         lambda w: observe(w, ("wrist",)).frames["wrist"])
    before = g.map
    assert g.refine(first, second) > 1000
    X, Y = g.map.cell_centres()
    new = g.map.observed & ~before.observed & ~g.map.obstacle
    assert new.sum() > 100  # it saw ground the NavCams could not
    err = np.abs(g.map.ground - world.terrain.height_at(X, Y))[new]
    assert np.median(err) < 0.003
    with pytest.raises(ValueError, match="not to the right"):
        g.refine(second, first)


@pytest.mark.renderer
def test_a_recording_shows_the_perceived_ground_and_changes_nothing(tmp_path):
    from fetch_tasks.episode import run_episode
    from tests.fetch_tasks.test_recording import read_recordings

    scenario = sim.load_scenario("nominal")
    cfg = EstimatorConfig("oracle", ground="perceived")
    plain = run_episode(scenario, DEV_SEED, cfg).to_json()
    path = tmp_path / "episode.rrd"
    recorded = run_episode(scenario, DEV_SEED, cfg, record_to=path).to_json()
    plain.pop("timings")
    recorded.pop("timings")
    assert recorded == plain
    rows = read_recordings(path)[f"nominal-{DEV_SEED}"]
    assert rows["/world/perceived_ground"] >= 1
    assert rows["/metrics/perceived_ground_error_mm/median"] >= 1
