"""Arm mathematics: Jacobian vs finite differences, IK within limits, trajectories, grasp frames."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from fetch_tasks.arm import Arm, Trajectory, cartesian_line, joint_move
from fetch_tasks.grasp import GRASP_SHIFTS_M, grasp_frame, plan_grasp, route
from fetch_tasks.ground import ExactGround
from perception.estimate import TubeEstimate
from sim import rover


@pytest.fixture
def arm(world_factory):
    return Arm(world_factory("nominal", 0))


def test_site_jacobian_matches_finite_differences(arm):
    q = arm.home + np.array([0.1, -0.05, 0.1, 0.2, -0.1, 0.3])
    d = arm._at(q)
    jp = np.zeros((3, arm.model.nv))
    jr = np.zeros((3, arm.model.nv))
    mujoco.mj_jacSite(arm.model, d, jp, jr, arm.site)
    J = jp[:, arm.dofadr].copy()
    eps = 1e-6
    for k in range(6):
        dq = np.zeros(6)
        dq[k] = eps
        num = (arm.tcp_pose(q + dq)[:3, 3] - arm.tcp_pose(q - dq)[:3, 3]) / (2 * eps)
        np.testing.assert_allclose(J[:, k], num, atol=1e-6)


@pytest.mark.parametrize("target", [(1.05, 0.3, 0.03), (1.7, -0.35, 0.03), (1.35, 0.0, 0.3),
                                    (1.6, 0.3, 0.4)])
def test_ik_reaches_targets_within_joint_limits(arm, target):
    T = grasp_frame(np.array([0.3, 1.0, 0.0]), np.array(target))
    res = arm.ik(T, arm.home)
    assert res.ok
    assert (res.q >= arm.lo - 1e-12).all() and (res.q <= arm.hi + 1e-12).all()
    got = arm.tcp_pose(res.q)
    np.testing.assert_allclose(got[:3, 3], target, atol=1e-3)
    np.testing.assert_allclose(got[:3, :3], T[:3, :3], atol=1e-2)


def test_ik_reports_failure_out_of_reach(arm):
    T = grasp_frame(np.array([1.0, 0.0, 0.0]), np.array([3.5, 0.0, 0.0]))
    assert not arm.ik(T).ok


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (1, 1, 0.2), (-0.3, 1, -0.1)])
def test_grasp_frame_approaches_down_with_jaws_across_the_axis(axis):
    a = np.array(axis, dtype=float) / np.linalg.norm(axis)
    T = grasp_frame(a, np.array([1.3, 0.0, 0.01]))
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1])
    assert abs(np.dot(R[:, 1], a)) < 1e-9  # jaws open across the axis
    assert np.dot(R[:, 0], [-1, 0, 0]) >= 0  # the least wrist rotation from home


def test_minimum_jerk_trajectory_starts_and_ends_at_rest():
    traj = joint_move(np.zeros(6), np.ones(6))
    np.testing.assert_allclose(traj.at(0.0), 0)
    np.testing.assert_allclose(traj.at(traj.duration), 1)
    dt = 1e-4
    v0 = (traj.at(dt) - traj.at(0)) / dt
    v1 = (traj.at(traj.duration) - traj.at(traj.duration - dt)) / dt
    assert np.abs(v0).max() < 1e-3 and np.abs(v1).max() < 1e-3
    # Peak joint speed respects the limits.
    ts = np.linspace(0, traj.duration, 400)
    speed = np.abs(np.diff([traj.at(t) for t in ts], axis=0)).max(axis=0) / (ts[1] - ts[0])
    assert (speed <= np.array([0.8, 0.8, 0.8, 1.5, 1.5, 1.5]) * 1.01).all()
    assert Trajectory(np.zeros((1, 6)), 0.0).at(5.0).shape == (6,)


def test_cartesian_descent_is_a_straight_vertical_line(arm):
    T = grasp_frame(np.array([1.0, 0.2, 0.0]), np.array([1.3, 0.1, 0.12]))
    q = arm.ik(T, arm.home).q
    T_low = T.copy()
    T_low[2, 3] = 0.02
    traj, why = cartesian_line(arm, q, T_low)
    assert traj is not None, why
    for t in np.linspace(0, traj.duration, 25):
        p = arm.tcp_pose(traj.at(t))[:3, 3]
        np.testing.assert_allclose(p[:2], [1.3, 0.1], atol=2e-3)


def test_fixed_unstow_route_is_collision_free(world_factory):
    for seed in (0, 1, 2):
        arm = Arm(world_factory("nominal", seed))
        closed = np.zeros(2)
        stow, via = rover.arm_qpos("stow")[:6], rover.arm_qpos("unstow")[:6]
        assert not arm.path_collisions(joint_move(stow, via).path, closed, samples=60)
        assert not arm.path_collisions(joint_move(via, arm.home).path, closed, samples=60)
        # The direct line would sweep the forearm through the ground.
        assert arm.path_collisions(joint_move(stow, arm.home).path, closed, samples=60)


def test_route_avoids_the_ground(arm):
    # From home to a pose low over the ground on the far left, then back: never through it.
    T = grasp_frame(np.array([0.0, 1.0, 0.0]), np.array([1.6, 0.35, 0.15]))
    q = arm.ik(T, arm.home).q
    legs = route(arm, arm.home, q, np.array([0.035, 0.035]))
    assert legs is not None
    for leg in legs:
        assert not arm.path_collisions(leg.path, np.array([0.035, 0.035]), samples=40)


class _ExactAnd:
    """The exact ground, and one more thing the arm hits where :meth:`hit` says so."""

    kind = "exact"

    def __init__(self, world) -> None:
        self.exact = ExactGround(world)

    def ground_at(self, x, y):
        return self.exact.ground_at(x, y)

    def clearance_at(self, x, y):
        return self.exact.clearance_at(x, y)

    def for_target(self, estimate):
        return self

    def hit(self, arm, d) -> str | None:
        raise NotImplementedError

    def arm_collisions(self, arm, d):
        what = self.hit(arm, d)
        return [what] if what else self.exact.arm_collisions(arm, d)


class _PostInTheAir(_ExactAnd):
    """A post where the arm's joints come within ``radius`` of ``q_post`` (a stand-in for
    an obstacle the direct joint move sweeps through)."""

    def __init__(self, world, q_post: np.ndarray, radius: float) -> None:
        super().__init__(world)
        self.q_post, self.radius = q_post, radius

    def hit(self, arm, d):
        near = np.linalg.norm(d.qpos[arm.qadr] - self.q_post) < self.radius
        return "forearm_col~post" if near else None


def test_the_plan_refuses_the_move_to_the_pre_grasp_only_when_no_route_gets_there(
        world_factory):
    """Pickup.finish goes from the look pose to the pre-grasp by ``route`` (direct, else
    raised): the plan refuses that move only where ``route`` finds no way either."""
    world = world_factory("nominal", 1)
    T = world.tube_pose(0)
    estimate = TubeEstimate(T[:3, 3], T[:3, 2])
    free = plan_grasp(Arm(world), estimate, finger_open_m=0.035, q_start=Arm(world).home)
    assert free.feasible
    dq = free.q_pregrasp - free.q_look
    # A post in the middle of the direct move: a raised way goes round it.
    arm = Arm(world, _PostInTheAir(world, free.q_look + dq / 2, 0.2 * np.linalg.norm(dq)))
    assert arm.path_collisions(joint_move(free.q_look, free.q_pregrasp).path, np.full(2, 0.035))
    plan = plan_grasp(arm, estimate, finger_open_m=0.035, q_start=arm.home)
    assert plan.feasible, plan.detail
    assert route(arm, plan.q_look, plan.q_pregrasp, np.full(2, 0.035)) is not None
    # A post around the pre-grasp pose itself (and those along the axis): no way gets there.
    arm = Arm(world, _PostInTheAir(world, free.q_pregrasp, 0.5 * np.linalg.norm(dq)))
    plan = plan_grasp(arm, estimate, finger_open_m=0.035, q_start=arm.home)
    assert plan.failure == "collision"
    assert plan.detail.startswith("look -> pre-grasp would hit forearm_col~post")


class _SpeckBesideTheCentre(_ExactAnd):
    """Something the tcp hits within ``radius`` (in xy) of a point when it is lower than
    5 cm over it (a speck where the jaws come down)."""

    def __init__(self, world, point: np.ndarray, radius: float) -> None:
        super().__init__(world)
        self.point, self.radius = point, radius

    def hit(self, arm, d):
        p = d.site_xpos[arm.site]
        near = np.hypot(*(p[:2] - self.point[:2])) < self.radius
        return "pad_left~speck" if near and p[2] < self.point[2] + 0.05 else None


def test_a_grasp_the_centre_refuses_moves_along_the_axis_and_keeps_the_look(world_factory):
    world = world_factory("nominal", 1)
    T = world.tube_pose(0)
    estimate = TubeEstimate(T[:3, 3], T[:3, 2])
    centre = plan_grasp(Arm(world), estimate, finger_open_m=0.035, q_start=Arm(world).home)
    assert centre.feasible and centre.shift_m == 0.0
    arm = Arm(world, _SpeckBesideTheCentre(world, T[:3, 3], 0.008))
    plan = plan_grasp(arm, estimate, finger_open_m=0.035, q_start=arm.home)
    assert plan.feasible, plan.detail
    assert plan.shift_m == GRASP_SHIFTS_M[0]
    along = plan.T_grasp[:3, 3] - centre.T_grasp[:3, 3]
    assert np.linalg.norm(along) == pytest.approx(abs(plan.shift_m), abs=1e-3)
    assert abs(np.dot(along, T[:3, 2])) == pytest.approx(abs(plan.shift_m), abs=1e-3)
    np.testing.assert_allclose(plan.T_look, centre.T_look)  # the look stays over the centre
    # Nothing within reach of the shifts clears: the centre's refusal.
    arm = Arm(world, _SpeckBesideTheCentre(world, T[:3, 3], max(GRASP_SHIFTS_M) + 0.01))
    plan = plan_grasp(arm, estimate, finger_open_m=0.035, q_start=arm.home)
    assert plan.failure == "collision" and plan.shift_m == 0.0
    assert "would hit pad_left~speck" in plan.detail
