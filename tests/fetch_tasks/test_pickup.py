"""The physical pickup: real contact, failure reasons, reasons for failing physically."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from fetch_tasks.episode import EstimatorConfig, run_episode
from fetch_tasks.oracle import OracleNoise, perturb
from fetch_tasks.pickup import FAILURES, Pickup, tube_at_rest_drift
from perception.estimate import TubeEstimate


def _truth_estimate(world, index=0):
    T = world.tube_pose(index)
    return TubeEstimate(T[:3, 3], T[:3, 2], 1.0, "truth")


def test_good_grasp_lifts_by_friction_alone(world_factory, gravity):
    world = world_factory("nominal", 1, gravity)
    assert world.model.neq == 0 and world.model.nmocap == 0  # no weld, no teleport
    result = Pickup(world).attempt(_truth_estimate(world))
    assert result.success, result.detail
    assert result.failure is None
    assert result.pad_contacts == 2
    assert result.lift_m >= 0.10
    # The tube hangs in the jaws: its only support is contact with the two pads.
    body = world.tubes[0].body_id
    others = [c for c in world.data.contact[:world.data.ncon]
              if body in (world.model.geom_bodyid[c.geom1], world.model.geom_bodyid[c.geom2])]
    names = {world.model.geom(g).name for c in others for g in (c.geom1, c.geom2)}
    assert {"pad_left", "pad_right"} <= names
    assert not any(n.startswith(("ground", "rock")) for n in names)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_deliberately_wrong_pose_fails_with_the_right_reason(world_factory, seed, gravity):
    world = world_factory("nominal", seed, gravity)
    T = world.tube_pose(0)
    c, a = perturb(T[:3, 3], T[:3, 2], OracleNoise(40.0, 0.0, "across"),
                   np.random.default_rng(seed))
    result = Pickup(world).attempt(TubeEstimate(c, a))
    assert not result.success
    assert result.failure in ("missed", "knocked_away")
    assert not result.held_at_close


def test_near_zero_friction_makes_the_same_plan_slip(world_factory, gravity):
    world = world_factory("nominal", 2, gravity)
    tube_body = world.tubes[0].body_id
    saved = world.model.geom_friction.copy()
    try:
        for g in range(world.model.ngeom):
            if world.model.geom(g).name in ("pad_left", "pad_right") or \
                    world.model.geom_bodyid[g] == tube_body:
                # 2 pads x 15 N x 0.002 = 0.06 N of friction, under the 50 g tube's weight
                # on Mars (0.19 N) and on Earth (0.49 N); at 0.01 (0.3 N) it holds on Mars
                world.model.geom_friction[g, 0] = 0.002
        result = Pickup(world).attempt(_truth_estimate(world))
    finally:
        world.model.geom_friction[:] = saved
    assert result.failure == "slipped", result.detail
    assert result.held_at_close


@pytest.mark.parametrize(("scenario", "seed"), [("nominal", 0), ("dusty", 1), ("multi_tube", 2),
                                                ("occluded", 3)])
def test_untouched_tube_stays_within_1mm_over_5s(world_factory, scenario, seed, gravity):
    world = world_factory(scenario, seed, gravity)
    assert tube_at_rest_drift(world, 5.0) < 1e-3


def test_unreachable_target_is_reported_not_attempted(world_factory):
    world = world_factory("nominal", 0)
    q0 = world.data.qpos.copy()
    result = Pickup(world).attempt(TubeEstimate([3.2, 0.0, 0.0], [1.0, 0.0, 0.0]))
    assert result.failure == "unreachable"
    assert result.sim_time_s == 0.0
    np.testing.assert_array_equal(world.data.qpos, q0)  # nothing moved


def test_every_failure_reason_is_from_the_fixed_list(world_factory):
    assert {"not_detected", "unreachable", "ik_failed", "collision", "missed", "slipped",
            "knocked_away", "timeout"} <= set(FAILURES)


def test_reset_world_behaves_like_a_fresh_one():
    scenario = sim.load_scenario("nominal")
    fresh = run_episode(scenario, 4)
    world = sim.build_scene(scenario, 4)
    run_episode(scenario, 4, world=world)  # dirty it
    again = run_episode(scenario, 4, world=world)
    a, b = fresh.to_json(), again.to_json()
    a.pop("timings")
    b.pop("timings")
    assert a == b


def test_outcome_records_poses_and_errors():
    noisy = EstimatorConfig("oracle", 6.0, 3.0, "across")
    o = run_episode(sim.load_scenario("nominal"), 5, noisy)
    assert o.position_error_mm == pytest.approx(6.0, abs=0.01)
    assert o.axis_error_deg == pytest.approx(3.0, abs=0.01)
    assert len(o.true_centre) == 3 and len(o.estimated_axis) == 3
    assert {"build_s", "estimate_s", "pickup_s", "total_s"} <= set(o.timings)


def test_a_grasp_far_from_every_mapped_look_pose_maps_the_ground_there_first():
    # On a perceived ground the wrist pair maps the ground at a look pose. A NavCam
    # estimate 17 cm off put the tube at the edge of that map, where the gripper's
    # fingers hide the ground: the grasp's descent was refused (dev occluded 100052).
    from types import SimpleNamespace

    from fetch_tasks.pickup import GROUND_RELOOK_M

    p = Pickup.__new__(Pickup)
    p.ground = SimpleNamespace(kind="perceived")
    calls = []

    def ground_look(est):
        calls.append(("map", tuple(est.centre_world[:2])))
        p._mapped_at.append(est.centre_world[:2])

    def look_from(est):
        calls.append(("move", tuple(est.centre_world[:2])))
        p._looking_at = est.centre_world[:2]
        return True

    p._ground_look, p.look_from = ground_look, look_from
    p._mapped_at, p._looking_at = [np.array([1.73, -0.06])], np.array([1.73, -0.06])
    near = TubeEstimate(np.array([1.73 - GROUND_RELOOK_M / 2, -0.06, 0.0]), np.array([1.0, 0, 0]),
                        1.0, "wrist")
    p._map_around(near)
    assert calls == []  # mapped near enough already
    far = TubeEstimate(np.array([1.585, -0.053, 0.0]), np.array([1.0, 0, 0]), 1.0, "wrist")
    p._map_around(far)
    assert calls == [("move", (1.585, -0.053)), ("map", (1.585, -0.053))]
    p._map_around(far)
    assert len(calls) == 2  # mapped now
    # At the look pose already (a second look over that estimate): it maps, no move.
    calls.clear()
    p._mapped_at, p._looking_at = [np.array([1.73, -0.06])], np.array([1.585, -0.053])
    p._map_around(far)
    assert calls == [("map", (1.585, -0.053))]
    # The exact ground (the oracle) has nothing to map.
    calls.clear()
    p.ground = SimpleNamespace(kind="exact")
    p._mapped_at = []
    p._map_around(far)
    assert calls == []
