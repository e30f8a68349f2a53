"""The pickup: execute a grasp plan on the physics and judge the result.

Success: at the end of a 1 s hold, the target tube is at least 0.10 m above
its resting height and touches both finger pads. The tube can only rise
because the pads squeeze it: there is no weld, equality constraint or
kinematic attachment anywhere in the model.

Every failure gets exactly one reason from :data:`FAILURES`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from fetch_tasks.arm import FINGER_OPEN, Arm, Executor, cartesian_line, joint_move
from fetch_tasks.grasp import GraspPlan, plan_grasp, route
from fetch_tasks.ground import WRIST_BASELINE_M, ExactGround, Ground, rover_boxes
from perception.estimate import TubeEstimate
from perception.ground import NotRectifiedError
from sim import rover
from sim.render import Frame, Renderer
from sim.scene import World

FAILURES: tuple[str, ...] = (
    "not_detected",  # the estimator reported no tube
    "unreachable",  # the target lies outside the arm's workspace
    "ik_failed",  # reachable in principle, but no joint solution for a pose of the plan
    "collision",  # the arm hit (or would hit) the ground, a rock or the rover
    "missed",  # the jaws closed without holding the tube, which stayed put
    "slipped",  # held when the jaws closed, but not at the end of the hold
    "knocked_away",  # the jaws pushed the tube away instead of holding it
    "timeout",  # the motion did not finish within the time budget
)
SUCCESS_LIFT_M = 0.10
HOLD_S = 1.0
KNOCKED_M = 0.02  # tube displaced this far (not held) counts as knocked away
GROUND_RELOOK_M = 0.06
"""On a perceived ground, a look pose this far (horizontally) from every look pose the
wrist pair mapped the ground at maps it again: a NavCam estimate 15-20 cm off put the
tube at the edge of the first look's map, beside the gripper's fingers."""


@dataclass
class PickupResult:
    """What one attempt did.

    Attributes:
        success: the success condition held at the end of the hold.
        failure: one of :data:`FAILURES`, or None on success.
        detail: a sentence for people (what was hit, which pose failed...).
        target: index of the true tube the attempt aimed at.
        lift_m: target tube height above its rest height at the end.
        held_at_close: both pads touched the tube right after closing.
        pad_contacts: pads touching the target at the end (0, 1 or 2).
        sim_time_s: simulated time of the motion.
        plan: the grasp plan that was executed (or refused).
    """

    success: bool
    failure: str | None
    detail: str = ""
    target: int = -1
    lift_m: float = 0.0
    held_at_close: bool = False
    pad_contacts: int = 0
    sim_time_s: float = 0.0
    plan: GraspPlan | None = None
    events: list[str] = field(default_factory=list)


LookHook = Callable[[TubeEstimate, Callable[[TubeEstimate], bool]], "TubeEstimate | None"]
"""``look(estimate, move_to_look) -> estimate to grasp or None`` (see :meth:`Pickup.attempt`)."""


def nearest_tube(world: World, centre_world: np.ndarray) -> int:
    """Index of the true tube closest to a point (the one an estimate aims at)."""
    d = [np.linalg.norm(world.tube_pose(t.index)[:3, 3] - centre_world) for t in world.tubes]
    return int(np.argmin(d))


def pad_contacts(world: World, arm: Arm, tube_index: int) -> int:
    """How many finger pads touch the tube."""
    m, d = world.model, world.data
    body = world.tubes[tube_index].body_id
    touching = set()
    for c in d.contact[:d.ncon]:
        for pad, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
            if pad in arm.pad_geoms and m.geom_bodyid[other] == body:
                touching.add(int(pad))
    return len(touching)


class Pickup:
    """Runs grasp attempts in one world: plan, move, close, lift, hold, judge."""

    def __init__(self, world: World, *, finger_open_m: float = FINGER_OPEN,
                 max_sim_time_s: float = 40.0, ground: Ground | None = None,
                 renderer: Renderer | None = None) -> None:
        self.world = world
        self.renderer = renderer  # the caller's; the ground look on a perceived ground uses it
        self.ground: Ground = ground if ground is not None else ExactGround(world)
        self.arm = Arm(world, self.ground)
        self.finger_open_m = finger_open_m
        self.max_sim_time_s = max_sim_time_s
        self.executor: Executor | None = None  # of the attempt under way
        self._on_plan: Callable[[GraspPlan], None] | None = None
        self._target, self._rest, self._plan = -1, np.eye(4), None
        self._mapped_at: list[np.ndarray] = []  # the look poses' xy the wrist pair mapped
        self._looking_at = np.zeros(2)  # the xy of the look pose the arm is at
        self.look_pair: tuple[Frame, Frame] | None = None
        """The last ground look's two wrist frames (at the look pose, and
        ``WRIST_BASELINE_M`` to the camera's right), or None (no ground look yet, or its
        sideways move was refused)."""

    def attempt(self, estimate: TubeEstimate, *, step_hook=None,
                look: LookHook | None = None,
                on_plan: Callable[[GraspPlan], None] | None = None) -> PickupResult:
        """Plans and executes a pickup of the tube ``estimate`` describes.

        The world must be in its start state (arm stowed); it is left wherever
        the attempt ended. The same attempt can be driven phase by phase with
        :meth:`begin`, :meth:`look_from` and :meth:`finish` (the gymnasium
        environment's looks do).

        Args:
            look: called at the look pose with the estimate the arm looks at and
                a ``move_to_look(estimate) -> bool`` that moves the arm (physically)
                to another estimate's look pose; returns the estimate to grasp (e.g. the
                wrist camera's), or None to keep ``estimate``. The grasp is re-planned
                from where the arm is for the estimate it returns.
            step_hook: ``step_hook(world)`` after every control tick (recording).
            on_plan: called with every grasp plan made (the first, and a re-plan after
                the look), feasible or not.
        """
        ended = self.begin(estimate, step_hook=step_hook, on_plan=on_plan,
                           look_first=look is not None)
        if ended is not None:
            return ended
        final = look(estimate, self.look_from) if look is not None else None
        return self.finish(final)

    def begin(self, estimate: TubeEstimate, *, step_hook=None,
              on_plan: Callable[[GraspPlan], None] | None = None,
              look_first: bool = True) -> PickupResult | None:
        """Plans the grasp of ``estimate`` and moves the arm to its look pose.

        On a perceived ground the descent is not planned yet: at the look pose the
        wrist camera maps the ground around the tube (:meth:`_ground_look`), and
        :meth:`finish` plans the descent on that map (so a descent it refuses is refused
        after the arm has moved). ``look_first`` says a wrist look will follow.

        Returns the result when the attempt already ended (the plan is infeasible,
        ``sim_time_s`` 0; a collision or timeout on the way), else None: the arm is at
        the look pose and :meth:`finish` (after any :meth:`look_from`) completes it.
        """
        world, arm = self.world, self.arm
        self.executor = None
        target = nearest_tube(world, estimate.centre_world)
        rest = world.tubes[target].T_world_tube_rest
        q0 = arm.q()
        # On a perceived ground the look pose maps the ground around the tube first.
        plan = self._make_plan(estimate, arm.home, descent=self.ground.kind != "perceived")
        self._on_plan = on_plan
        if on_plan is not None:
            on_plan(plan)
        if not plan.feasible:
            return PickupResult(False, plan.failure, plan.detail, target, plan=plan)
        open_f = self._open()
        # Out of the stow on a fixed route (checked in tests), then open the jaws at home.
        unstow = [] if np.abs(q0 - rover.arm_qpos("stow")[:6]).max() > 1e-3 else [
            joint_move(q0, rover.arm_qpos("unstow")[:6]),
            joint_move(rover.arm_qpos("unstow")[:6], arm.home)]
        legs = route(arm, unstow[-1].end if unstow else q0, plan.q_look, open_f)
        if legs is None:
            return PickupResult(False, "collision", "no collision-free route to the look pose",
                                target, plan=plan)
        ex = Executor(arm, max_sim_time_s=self.max_sim_time_s)
        ex.step_hook = step_hook
        self.executor = ex
        self._target, self._rest, self._plan = target, rest, plan
        for leg in unstow:
            ex.run(leg)
        ex.gripper(self.finger_open_m, 0.3)
        for leg in legs:
            ex.run(leg)
        self._mapped_at = []
        self._looking_at = np.asarray(estimate.centre_world[:2], float)
        if self.stopped_result() is None and self.ground.kind == "perceived":
            self._ground_look(estimate)
        return self.stopped_result()

    def _ground_look(self, estimate: TubeEstimate) -> None:
        """At the look pose over ``estimate``, on a perceived ground: a wrist frame,
        another from ``WRIST_BASELINE_M`` to the camera's right and back (the arm moves,
        physically), and the pair's view of the ground around the tube into the ground
        model.

        The frames come from the renderer given to the pickup; without one, from one made
        for the look and closed after it."""
        self._mapped_at.append(np.asarray(estimate.centre_world[:2], float))
        self.look_pair = None
        if self.renderer is not None:
            self._ground_look_with(self.renderer)
            return
        with Renderer.for_scenario(self.world.scenario) as renderer:
            self._ground_look_with(renderer)

    def _ground_look_with(self, renderer: Renderer) -> None:
        arm, ex, world = self.arm, self.executor, self.world
        renderer.bind(world)
        first = renderer.frame("wrist")
        q_look = arm.q()
        T = arm.tcp_pose(q_look)
        T[:3, 3] += WRIST_BASELINE_M * first.camera.T_world_cam[:3, 0]
        there, _ = cartesian_line(arm, q_look, T, speed_mps=0.05)
        if there is None or arm.path_collisions(there.path, self._open()):
            ex.log.events.append("ground look: no sideways move (the NavCam map stays)")
            return
        ex.run(there)
        if self.stopped_result() is not None:
            return
        renderer.bind(world)
        second = renderer.frame("wrist")
        self.look_pair = (first, second)
        back, _ = cartesian_line(arm, arm.q(), arm.tcp_pose(q_look), speed_mps=0.05)
        if back is not None:
            ex.run(back)
        try:
            n = self.ground.refine(first, second, rover_boxes(world.model, world.data))
        except NotRectifiedError:  # the pair was not side by side (the arm stopped short)
            ex.log.events.append("ground look: the wrist pair was not side by side")
            return
        ex.log.events.append(f"ground look: the wrist pair saw {n} cells")

    def look_from(self, estimate: TubeEstimate) -> bool:
        """Moves the arm (physically) to the look pose over another estimate, and on a
        perceived ground maps the ground there (:meth:`_ground_look`: the look's wrist
        pair); False when there is no feasible plan or route (the arm stays) or the
        motion stopped."""
        arm, ex = self.arm, self.executor
        if ex is None or ex.stopped:
            return False
        p = self._make_plan(estimate, arm.q(), descent=self.ground.kind != "perceived")
        legs = route(arm, arm.q(), p.q_look, self._open()) if p.feasible else None
        for leg in legs or []:
            ex.run(leg)
        if legs:
            self.look_pair = None  # taken where the arm was
        if legs is None or self.stopped_result() is not None:
            return False
        self._looking_at = np.asarray(estimate.centre_world[:2], float)
        if self.ground.kind == "perceived" and legs:
            self._ground_look(estimate)
            if self.stopped_result() is not None:
                return False
        return True

    def _map_around(self, estimate: TubeEstimate) -> None:
        """On a perceived ground, before the descent to ``estimate``: when no look pose
        the wrist pair mapped lies within :data:`GROUND_RELOOK_M` of it, the arm moves
        (physically) to its look pose, if it is not there, and maps the ground there."""
        xy = np.asarray(estimate.centre_world[:2], float)

        def mapped() -> bool:
            return any(np.linalg.norm(xy - at) <= GROUND_RELOOK_M for at in self._mapped_at)

        if self.ground.kind != "perceived" or mapped():
            return
        if np.linalg.norm(xy - self._looking_at) > GROUND_RELOOK_M and (
                not self.look_from(estimate) or mapped()):  # the move maps there too
            return
        self._ground_look(estimate)

    def finish(self, final: TubeEstimate | None = None) -> PickupResult:
        """Grasps from where :meth:`begin` (and any :meth:`look_from`) left the arm:
        re-planned for ``final`` when given (on a perceived ground, on a map made near it:
        :meth:`_map_around`), else the plan of the estimate begun with; then down, close,
        lift, hold and judge."""
        world, arm, ex = self.world, self.arm, self.executor
        if ex is None:
            raise RuntimeError("finish() before a begin() that reached the look pose")
        target, rest, plan = self._target, self._rest, self._plan
        if (r := self.stopped_result()) is not None:
            return r
        if final is None and plan.descend is None:
            final = plan.estimate  # the look's plan had no descent yet
        if final is not None:
            self._map_around(final)
            if (r := self.stopped_result()) is not None:
                return r
            replan = self._make_plan(final, arm.q())
            if self._on_plan is not None:
                self._on_plan(replan)
            if not replan.feasible:
                return self._result(False, replan.failure, f"after the wrist look: "
                                    f"{replan.detail}", target, rest, replan)
            plan = replan
            if plan.shift_m:
                ex.log.events.append(f"grasp {plan.shift_m * 1000:+.0f} mm along the tube's "
                                     "axis (the moves down at its centre would hit)")
        else:
            arm.ground = self.ground.for_target(plan.estimate)
        for leg in route(arm, arm.q(), plan.q_pregrasp, self._open()) or []:
            ex.run(leg)
        if (r := self.stopped_result(plan)) is not None:
            return r
        ex.run(plan.descend, settle_tol=0.005)
        if (r := self.stopped_result(plan)) is not None:
            return r
        # Close against the fingers' force limit; the tube is squeezed, not attached.
        ex.gripper(0.0, 0.4, wait_s=0.4)
        held_at_close = pad_contacts(world, arm, target) == 2
        # The pads may press the ground a little while lifting off: that is not a crash.
        ex.check_collisions = False
        ex.hold(0.05)
        ex.check_collisions = True
        ex.run(plan.lift)
        if (r := self.stopped_result(plan)) is not None:
            r.held_at_close = held_at_close
            return r
        ex.hold(HOLD_S)
        result = self._judge(target, rest, plan, held_at_close)
        result.events = ex.log.events
        return result

    def _make_plan(self, estimate: TubeEstimate, q_start: np.ndarray, *,
                   descent: bool = True) -> GraspPlan:
        """A grasp plan for ``estimate``; from here on the arm's checks use the ground
        model for that target (whose own tube is no obstacle)."""
        self.arm.ground = self.ground.for_target(estimate)
        return plan_grasp(self.arm, estimate, finger_open_m=self.finger_open_m,
                          q_start=q_start, descent=descent)

    def _open(self) -> np.ndarray:
        return np.array([self.finger_open_m] * 2)

    def stopped_result(self, plan: GraspPlan | None = None) -> PickupResult | None:
        """The result of the attempt when its motion hit something or ran out of time,
        else None."""
        ex = self.executor
        plan = plan or self._plan
        if ex.log.collision:
            return self._result(False, "collision", ex.log.collision, self._target, self._rest,
                                plan)
        if ex.log.timeout:
            return self._result(False, "timeout", ex.log.events[-1], self._target, self._rest,
                                plan)
        return None

    def _result(self, success: bool, failure: str | None, detail: str, target: int,
                rest: np.ndarray, plan: GraspPlan) -> PickupResult:
        T = self.world.tube_pose(target)
        ex = self.executor
        return PickupResult(success, failure, detail, target, float(T[2, 3] - rest[2, 3]),
                            pad_contacts=pad_contacts(self.world, self.arm, target),
                            sim_time_s=ex.log.sim_time_s if ex else 0.0, plan=plan,
                            events=list(ex.log.events) if ex else [])

    def _judge(self, target: int, rest: np.ndarray, plan: GraspPlan,
               held_at_close: bool) -> PickupResult:
        T = self.world.tube_pose(target)
        lift = float(T[2, 3] - rest[2, 3])
        pads = pad_contacts(self.world, self.arm, target)
        moved = float(np.linalg.norm(T[:2, 3] - rest[:2, 3]))
        if lift >= SUCCESS_LIFT_M and pads == 2:
            failure, detail = None, f"lifted {lift * 100:.1f} cm"
        elif held_at_close:
            failure, detail = "slipped", f"held at closing, {lift * 100:.1f} cm up at the end"
        elif moved > KNOCKED_M and lift < SUCCESS_LIFT_M:
            failure, detail = "knocked_away", f"tube pushed {moved * 100:.1f} cm"
        else:
            failure, detail = "missed", f"jaws closed with {pads} pad(s) on the tube"
        r = self._result(failure is None, failure, detail, target, rest, plan)
        r.held_at_close = held_at_close
        r.lift_m = lift
        r.pad_contacts = pads
        return r


def tube_at_rest_drift(world: World, seconds: float) -> float:
    """Largest displacement (m) of any untouched tube over ``seconds`` of simulation."""
    start = [world.tube_pose(t.index)[:3, 3].copy() for t in world.tubes]
    worst = 0.0
    for _ in range(int(round(seconds / world.model.opt.timestep))):
        mujoco.mj_step(world.model, world.data)
    for t, p0 in zip(world.tubes, start, strict=True):
        worst = max(worst, float(np.linalg.norm(world.tube_pose(t.index)[:3, 3] - p0)))
    return worst
