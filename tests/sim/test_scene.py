"""Scene assembly: every scenario compiles and steps cleanly; seeds are deterministic."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sim
from sim import rover

# seed 0 of every scenario in the default run, two more with -m slow (each build and
# second of physics costs ~3 s; the regression tests build hundreds of other scenes)
SEEDS = (0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow))


def _warnings(data: mujoco.MjData) -> dict[str, int]:
    return {mujoco.mjtWarning(i).name: int(data.warning[i].number)
            for i in range(len(data.warning)) if data.warning[i].number}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("scenario", sorted(sim.available_scenarios()))
def test_scene_compiles_and_steps_one_second_without_warnings(world_factory, scenario, seed):
    w = world_factory(scenario, seed)
    poses0 = [w.tube_pose(i) for i in range(len(w.tubes))]
    for _ in range(int(round(1.0 / w.model.opt.timestep))):
        mujoco.mj_step(w.model, w.data)
    assert _warnings(w.data) == {}
    assert np.isfinite(w.data.qpos).all()
    # Untouched tubes lie still (rest poses are settled by physics, not placed).
    for i, T0 in enumerate(poses0):
        assert np.linalg.norm(w.tube_pose(i)[:3, 3] - T0[:3, 3]) < 1e-3


@pytest.mark.parametrize("scenario", sorted(sim.available_scenarios()))
def test_tubes_rest_on_the_ground_in_the_workspace(world_factory, scenario):
    w = world_factory(scenario, 0)
    cfg = w.scenario.tubes
    assert cfg.count[0] <= len(w.tubes) <= cfg.count[1]
    for i, tube in enumerate(w.tubes):
        T = w.tube_pose(i)
        x, y, z = T[:3, 3]
        assert cfg.region_x_m[0] - 0.1 < x < cfg.region_x_m[1] + 0.1
        assert cfg.region_y_m[0] - 0.1 < y < cfg.region_y_m[1] + 0.1
        ground = float(w.terrain.height_at(x, y))
        assert 0.0 < z - ground < 0.03  # lying, centre about one radius up
        assert abs(T[2, 2]) < 0.3  # axis close to horizontal
        np.testing.assert_allclose(T, tube.T_world_tube_rest, atol=1e-9)


def test_same_seed_same_world_and_different_seeds_differ():
    scenario = sim.load_scenario("multi_tube")
    a = sim.build_scene(scenario, 7)
    b = sim.build_scene(scenario, 7)
    c = sim.build_scene(scenario, 8)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a.terrain.heights_m, b.terrain.heights_m)
    np.testing.assert_array_equal(a.terrain.textures[1].image, b.terrain.textures[1].image)
    assert len(a.rocks) == len(b.rocks)
    assert a.data.qpos.shape != c.data.qpos.shape or not np.array_equal(a.data.qpos, c.data.qpos)
    assert not np.array_equal(a.terrain.heights_m, c.terrain.heights_m)


def test_keyframes_and_arm_poses(world_factory):
    w = world_factory("nominal", 0)
    for pose in ("stow", "home"):
        w.reset(pose)
        q = np.array([w.data.joint(j).qpos[0] for j in (*rover.ARM_JOINTS, *rover.FINGER_JOINTS)])
        np.testing.assert_allclose(q, rover.arm_qpos(pose))
    w.reset("home")
    tcp = w.data.site(rover.TCP_SITE)
    np.testing.assert_allclose(tcp.xpos, [1.35, 0.0, 0.50], atol=1e-3)
    approach = tcp.xmat.reshape(3, 3)[:, 2]
    assert approach[2] < -0.999  # jaws point straight down
    w.set_arm_pose("stow")
    np.testing.assert_allclose(w.tube_pose(0), w.tubes[0].T_world_tube_rest, atol=1e-12)


def test_stowed_arm_touches_nothing(world_factory):
    w = world_factory("nominal", 1)
    arm_bodies = {w.model.body(n).id for n in ("shoulder", "upper_arm", "forearm",
                                               "wrist_roll_link", "wrist_pitch_link",
                                               "gripper", "finger_left", "finger_right")}
    for pose in ("stow", "home"):
        w.reset(pose)
        for c in w.data.contact[:w.data.ncon]:
            bodies = {int(w.model.geom_bodyid[c.geom1]), int(w.model.geom_bodyid[c.geom2])}
            assert not (bodies & arm_bodies), pose


def test_segmentation_labels_cover_every_geom(world_factory):
    w = world_factory("multi_tube", 0)
    assert w.geom_labels.shape == (w.model.ngeom,)
    for tube in w.tubes:
        assert (w.geom_labels[w.tube_geom_ids(tube.index)] == tube.label).all()
    assert w.label_names[sim.LABEL_TERRAIN] == "terrain"
    assert set(np.unique(w.geom_labels)) <= {sim.LABEL_TERRAIN, sim.LABEL_ROCK,
                                             sim.LABEL_ROVER, *(t.label for t in w.tubes)}


def test_occluders_and_drifts_exist_where_asked(world_factory):
    occluded = world_factory("occluded", 0)
    assert any(r.occluder for r in occluded.rocks)
    dusty = world_factory("dusty", 0)
    assert dusty.tubes[0].burial >= 0.2
    names = {dusty.model.geom(g).name for g in range(dusty.model.ngeom)}
    assert "drift_0" in names
    # Drifts and terrain are visuals only; the tube still rests on the heightfield.
    drift = dusty.model.geom("drift_0")
    assert drift.contype == 0 and drift.conaffinity == 0


def test_no_weld_or_equality_constraints(world_factory):
    w = world_factory("nominal", 0)
    assert w.model.neq == 0  # the tube can only ever be held by contact


def test_gravity_follows_the_scenario(world_factory, gravity):
    world = world_factory("nominal", 0, gravity)
    np.testing.assert_allclose(world.model.opt.gravity, [0.0, 0.0, -gravity])


def test_scenarios_draw_their_own_scenes_unless_they_share_a_seed_group():
    from sim.scenario import override
    from sim.scene import sample_params

    nominal, low_sun = sim.load_scenario("nominal"), sim.load_scenario("low_sun")
    a, b = sample_params(nominal, 7), sample_params(low_sun, 7)
    assert (a.tubes[0].x, a.tubes[0].y, a.tubes[0].yaw) != (b.tubes[0].x, b.tubes[0].y,
                                                              b.tubes[0].yaw)
    assert a.sun_azimuth_deg != b.sun_azimuth_deg
    paired = sample_params(override(low_sun, {"seed_group": "nominal"}), 7)
    assert (paired.tubes[0].x, paired.tubes[0].yaw) == (a.tubes[0].x, a.tubes[0].yaw)
    assert paired.sun_azimuth_deg == a.sun_azimuth_deg  # same draw ...
    assert paired.sun_elevation_deg != a.sun_elevation_deg  # ... of the scenario's own range
