"""Grasp planning: from a tube estimate to tcp poses, joint solutions and checks.

A plan is a top-down grasp across the tube's axis:

1. ``look``: the wrist camera 0.35 m above the estimated centre, looking down;
2. ``pregrasp``: the tcp 0.10 m above the grasp pose, jaws open across the axis;
3. ``grasp``: straight down to grasp height (fingertips just above the ground
   under the fingers, pads around the tube's equator), at the tube's centre, or up to
   3 cm along its axis where the moves down at the centre would hit something;
4. close with the fingers' force limit, then ``lift`` 0.15 m straight up and hold.

Targets the arm cannot reach, or whose moves would sweep the arm through the
ground, rocks or rover, are reported in the plan and never attempted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fetch_tasks.arm import Arm, Trajectory, cartesian_line, joint_move
from fetch_tasks.ground import Ground
from perception.estimate import TubeEstimate
from sim.transforms import invert_T, make_T

LOOK_HEIGHT_M = 0.35
PREGRASP_HEIGHT_M = 0.10
LIFT_HEIGHT_M = 0.15
FINGERTIP_CLEARANCE_M = 0.0015
TCP_TO_TIP_M = 0.010  # the tcp sits this far above the fingertips
PAD_REACH_BELOW_CENTRE_M = 0.003  # fingertips at least this far below the tube's centre
MAX_REACH_M = 1.42  # shoulder to wrist, with margin (0.70 + 0.65 m links)
GRASP_SHIFTS_M = (0.015, -0.015, 0.03, -0.03)
"""Where the moves down to a grasp at the tube's centre would hit something (a pebble, a
speck of the map beside the tube), the grasp is tried this far along the tube's axis, in
this order; the first that clears is taken (the tube is 150 mm long, its cap 18 mm)."""


@dataclass(frozen=True)
class GraspPlan:
    """Poses (``T_world_tcp``) and joint solutions of one grasp; ``failure`` if infeasible."""

    estimate: TubeEstimate
    T_look: np.ndarray
    T_pregrasp: np.ndarray
    T_grasp: np.ndarray
    T_lift: np.ndarray
    q_look: np.ndarray | None = None
    q_pregrasp: np.ndarray | None = None
    descend: Trajectory | None = None
    lift: Trajectory | None = None
    ground_z: float = 0.0
    shift_m: float = 0.0  # the grasp's offset from the estimated centre along the axis
    failure: str | None = None  # 'unreachable' | 'ik_failed' | 'collision'
    detail: str = ""

    @property
    def feasible(self) -> bool:
        return self.failure is None


_HOME_TCP_X = np.array([-1.0, 0.0, 0.0])


def grasp_frame(axis_world: np.ndarray, centre_world: np.ndarray,
                prefer_x: np.ndarray = _HOME_TCP_X) -> np.ndarray:
    """``T_world_tcp`` at the centre: approach straight down, jaws across the horizontal axis.

    Of the two jaw directions (180 deg apart) the one whose tcp +X is closest to
    ``prefer_x`` is taken (the home pose's), so the wrist turns the least.
    """
    a = np.array([axis_world[0], axis_world[1], 0.0])
    if np.linalg.norm(a) < 1e-6:  # standing upright: any horizontal jaw direction
        a = np.array([1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    z = np.array([0.0, 0.0, -1.0])
    y = np.array([-a[1], a[0], 0.0])  # across the axis, horizontal
    x = np.cross(y, z)
    if np.dot(x, prefer_x) < 0:
        x, y = -x, -y
    return make_T(np.stack([x, y, z], axis=1), np.asarray(centre_world, dtype=float))


def finger_sweep_points(T_centre: np.ndarray, finger_open_m: float) -> np.ndarray:
    """(36, 3) points the fingertips pass over as the open jaws come down around the
    tube at ``T_centre`` and close (only their x, y matter)."""
    y = T_centre[:3, 1]
    c = T_centre[:3, 3]
    ax = T_centre[:3, 0]
    offsets = np.linspace(0.010, finger_open_m + 0.012, 6)
    return np.array([c + side * off * y + along * ax for side in (-1, 1) for off in offsets
                     for along in (-0.012, 0.0, 0.012)])


def grasp_height(ground: Ground, T_centre: np.ndarray, centre_z: float,
                 finger_open_m: float) -> tuple[float, float]:
    """tcp height for the grasp, and the highest ground the fingertips pass over.

    The pads come down ``finger_open_m`` either side of the axis and then close
    on the tube, so the ground is sampled over that whole sweep. The fingertips
    go as low as the ground allows (no deeper than 8 mm under the tube's
    centre), and at least 3 mm below the centre so the pad faces span the
    tube's equator. Where both cannot hold (a tube lying in a groove) the tips
    just touch the ground. Where the ground model is uncertain (a perceived one) the
    tips keep that much more clearance.
    """
    pts = finger_sweep_points(T_centre, finger_open_m)
    heights = ground.ground_at(pts[:, 0], pts[:, 1])
    extra = float(np.max(ground.clearance_at(pts[:, 0], pts[:, 1])))
    ground_z = float(np.max(heights))
    tip_lo = ground_z + FINGERTIP_CLEARANCE_M
    tip_hi = centre_z - PAD_REACH_BELOW_CENTRE_M
    if tip_lo <= tip_hi:
        tip = min(max(min(tip_lo + extra, tip_hi), centre_z - 0.008), tip_hi)
    else:
        tip = ground_z
    return tip + TCP_TO_TIP_M, ground_z


def plan_grasp(arm: Arm, estimate: TubeEstimate, *, finger_open_m: float,
               q_start: np.ndarray, descent: bool = True) -> GraspPlan:
    """Plans the look, pre-grasp, descent and lift for one estimate (no motion), on the
    arm's ground model (:attr:`Arm.ground`: heights and collision checks).

    ``descent=False`` plans the look and the pre-grasp pose only (``descend`` and
    ``lift`` None; the move from the look pose to the pre-grasp is not checked either):
    for a look that will re-plan the grasp, and check all of it, from what the wrist
    camera sees.

    A grasp at the centre whose moves would hit something is tried again at
    :data:`GRASP_SHIFTS_M` along the axis (the look pose stays over the centre); the
    centre's refusal is returned when none clears.
    """
    plan = _plan_at(arm, estimate, 0.0, finger_open_m, q_start, descent)
    if plan.failure != "collision" or not descent:
        return plan
    for shift in GRASP_SHIFTS_M:
        shifted = _plan_at(arm, estimate, shift, finger_open_m, q_start, descent)
        if shifted.feasible:
            return shifted
    return plan


def _plan_at(arm: Arm, estimate: TubeEstimate, shift_m: float, finger_open_m: float,
             q_start: np.ndarray, descent: bool) -> GraspPlan:
    """:func:`plan_grasp` with the grasp ``shift_m`` along the axis from the centre."""
    c = estimate.centre_world
    axis = np.asarray(estimate.axis_world, float)
    at = c + shift_m * axis / np.linalg.norm(axis)
    T_centre = grasp_frame(estimate.axis_world, c)
    T_at = grasp_frame(estimate.axis_world, at)
    z_grasp, ground = grasp_height(arm.ground, T_at, float(at[2]), finger_open_m)
    T_grasp = T_at.copy()
    T_grasp[2, 3] = z_grasp
    T_pre = T_grasp.copy()
    T_pre[2, 3] += PREGRASP_HEIGHT_M
    T_lift = T_grasp.copy()
    T_lift[2, 3] += LIFT_HEIGHT_M
    # Look: the wrist camera's centre 0.35 m over the tube, same orientation as the grasp.
    T_tcp_cam = arm.camera_offset("wrist")
    T_world_cam = T_centre @ T_tcp_cam
    T_world_cam[:3, 3] = [c[0], c[1], c[2] + LOOK_HEIGHT_M]
    T_look = T_world_cam @ invert_T(T_tcp_cam)
    plan = dict(estimate=estimate, T_look=T_look, T_pregrasp=T_pre, T_grasp=T_grasp,
                T_lift=T_lift, ground_z=ground, shift_m=shift_m)

    reach = float(np.linalg.norm(T_look[:3, 3] - arm.world.data.body("upper_arm").xpos))
    if reach > MAX_REACH_M + 0.2 or np.hypot(*(c[:2] - arm.base_xy)) > MAX_REACH_M:
        return GraspPlan(**plan, failure="unreachable",
                         detail=f"tube {np.hypot(*(c[:2] - arm.base_xy)):.2f} m from the arm base")
    ik_look = arm.ik(T_look, q_start)
    if not ik_look.ok:
        return GraspPlan(**plan, failure="unreachable" if ik_look.pos_err_m > 0.01 else "ik_failed",
                         detail=f"look pose: IK error {ik_look.pos_err_m * 1000:.1f} mm")
    ik_pre = arm.ik(T_pre, ik_look.q)
    if not ik_pre.ok:
        return GraspPlan(**plan, failure="unreachable" if ik_pre.pos_err_m > 0.01 else "ik_failed",
                         detail=f"pre-grasp: IK error {ik_pre.pos_err_m * 1000:.1f} mm")
    plan.update(q_look=ik_look.q, q_pregrasp=ik_pre.q)
    if not descent:
        return GraspPlan(**plan)
    descend, why = cartesian_line(arm, ik_pre.q, T_grasp, speed_mps=0.06)
    if descend is None:
        return GraspPlan(**plan, failure="ik_failed", detail=f"descent: {why}")
    lift, why = cartesian_line(arm, descend.end, T_lift, speed_mps=0.08)
    if lift is None:
        return GraspPlan(**plan, failure="ik_failed", detail=f"lift: {why}")
    open_f = np.array([finger_open_m, finger_open_m])
    # To the pre-grasp the arm takes a route (Pickup.finish): direct, else a raised way.
    hits = arm.path_collisions(joint_move(ik_look.q, ik_pre.q).path, open_f)
    if hits and route(arm, ik_look.q, ik_pre.q, open_f) is None:
        return GraspPlan(**plan, failure="collision",
                         detail=f"look -> pre-grasp would hit {hits[0]}")
    # The last descent points may touch the tube; only obstacles count.
    hits = arm.path_collisions(descend.path, open_f)
    if hits:
        return GraspPlan(**plan, failure="collision", detail=f"descent would hit {hits[0]}")
    return GraspPlan(**plan, descend=descend, lift=lift)


def route(arm: Arm, q_from: np.ndarray, q_to: np.ndarray,
          fingers: np.ndarray) -> list[Trajectory] | None:
    """Collision-free joint moves from ``q_from`` to ``q_to``: direct, else via a raised pose.

    Via-points tried in order: ``home``; a configuration whose tcp is 0.25 m above
    each end. Returns None when every route hits something.
    """
    direct = joint_move(q_from, q_to)
    if not arm.path_collisions(direct.path, fingers, samples=16):
        return [direct]
    vias = [arm.home]
    for q in (q_from, q_to):
        T = arm.tcp_pose(q)
        T[2, 3] += 0.25
        res = arm.ik(T, q)
        if res.ok:
            vias.append(res.q)
    for via in vias:
        legs = [joint_move(q_from, via), joint_move(via, q_to)]
        if not any(arm.path_collisions(leg.path, fingers, samples=16) for leg in legs):
            return legs
    return None
