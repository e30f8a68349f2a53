"""Arm kinematics and control: IK for the ``tcp`` site, trajectories, execution.

- :meth:`Arm.ik` solves damped least squares on MuJoCo's site Jacobian with
  joint limits enforced at every step, from several starts.
- :class:`Trajectory` is a minimum-jerk time law along a joint-space path
  (two points for a joint move, a dense IK path for a straight Cartesian line).
- :class:`Executor` feeds a trajectory to the position actuators one physics
  step at a time and watches every contact: any touch between the arm and the
  ground, rocks or rover body (beyond a light brush of the fingertips) stops
  the motion as a collision, and any MuJoCo warning (instability, a full
  contact buffer) raises :class:`~sim.errors.PhysicsError` at once.

Frames: ``T_world_tcp`` (4x4), with the tcp's +Z the approach direction and
+Y the direction the jaws open.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from fetch_tasks.ground import ExactGround, Ground
from sim import rover
from sim.camera import T_world_cam_from_mujoco
from sim.physics import check_physics, physics_faulted
from sim.scene import World
from sim.transforms import invert_T, make_T

# Joint speed limits (rad/s) used to time moves: shoulder/elbow slower than the wrist.
JOINT_SPEED = np.array([0.8, 0.8, 0.8, 1.5, 1.5, 1.5])
FINGER_OPEN = rover.FINGER_OPEN_M
CONTROL_HZ = 100.0
"""Rate of the joint-position controller (and of the contact checks)."""
PAD_BRUSH_FORCE_N = 8.0
"""Fingertip contact with the ground or a rock above this normal force is a collision."""


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    ok: bool
    pos_err_m: float
    rot_err_rad: float


class Arm:
    """Kinematic model of the arm in one world (its own scratch ``MjData``).

    Args:
        world: the scene (its model gives the arm's own kinematics and state).
        ground: what the collision checks know of the ground and the obstacles
            (:mod:`fetch_tasks.ground`); default: the simulator's exact world.
    """

    def __init__(self, world: World, ground: Ground | None = None) -> None:
        m = world.model
        self.world = world
        self.ground: Ground = ground if ground is not None else ExactGround(world)
        self.model = m
        self.qadr = np.array([m.joint(j).qposadr[0] for j in rover.ARM_JOINTS])
        self.dofadr = np.array([m.joint(j).dofadr[0] for j in rover.ARM_JOINTS])
        self.finger_qadr = np.array([m.joint(j).qposadr[0] for j in rover.FINGER_JOINTS])
        self.act_arm = np.array([m.actuator(j).id for j in rover.ARM_JOINTS])
        self.act_fingers = np.array([m.actuator(j).id for j in rover.FINGER_JOINTS])
        self.lo = m.jnt_range[[m.joint(j).id for j in rover.ARM_JOINTS], 0].copy()
        self.hi = m.jnt_range[[m.joint(j).id for j in rover.ARM_JOINTS], 1].copy()
        self.site = m.site(rover.TCP_SITE).id
        self.scratch = mujoco.MjData(m)
        arm_body_names = ("shoulder", "upper_arm", "forearm", "wrist_roll_link",
                          "wrist_pitch_link", "gripper", "finger_left", "finger_right")
        self.arm_bodies = np.array([m.body(b).id for b in arm_body_names])
        self.pad_geoms = np.array([m.geom("pad_left").id, m.geom("pad_right").id])
        is_arm = np.isin(m.geom_bodyid, self.arm_bodies)
        self.is_arm_geom = is_arm
        tube_bodies = [t.body_id for t in world.tubes]
        self.is_tube_geom = np.isin(m.geom_bodyid, tube_bodies)
        # Everything the arm must not hit: ground, rocks and the rover's own body (the
        # executor's physical contact check; the planner's checks go through the ground).
        self.is_obstacle_geom = ~is_arm & ~self.is_tube_geom & (m.geom_contype > 0)
        self.arm_collision_geoms = np.nonzero(is_arm & (m.geom_contype > 0))[0]
        self.home = rover.arm_qpos("home")[:6]
        self.base_xy = world.data.body("shoulder").xpos[:2].copy()

    # -- state -------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        return self.world.data.qpos[self.qadr].copy()

    def fingers(self) -> np.ndarray:
        return self.world.data.qpos[self.finger_qadr].copy()

    def tcp_pose(self, q: np.ndarray | None = None) -> np.ndarray:
        """``T_world_tcp`` at joint positions ``q`` (default: the current state)."""
        d = self._at(q)
        return make_T(d.site_xmat[self.site].reshape(3, 3).copy(), d.site_xpos[self.site].copy())

    def camera_offset(self, camera: str = "wrist") -> np.ndarray:
        """``T_tcp_cam`` of a camera on the gripper (OpenCV camera axes)."""
        d = self._at(self.home)
        mujoco.mj_camlight(self.model, d)
        cid = self.model.camera(camera).id
        T_world_cam = T_world_cam_from_mujoco(d.cam_xpos[cid], d.cam_xmat[cid])
        T_world_tcp = make_T(d.site_xmat[self.site].reshape(3, 3), d.site_xpos[self.site])
        return invert_T(T_world_tcp) @ T_world_cam

    def _at(self, q: np.ndarray | None, fingers: np.ndarray | None = None) -> mujoco.MjData:
        d = self.scratch
        d.qpos[:] = self.world.data.qpos
        if q is not None:
            d.qpos[self.qadr] = q
        if fingers is not None:
            d.qpos[self.finger_qadr] = fingers
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        return d

    # -- inverse kinematics ------------------------------------------------------------
    def ik(self, T_goal: np.ndarray, q_init: np.ndarray | None = None, *,
           pos_tol: float = 5e-4, rot_tol: float = np.radians(0.5),
           iters: int = 150) -> IKResult:
        """Joint positions putting the tcp at ``T_goal`` (damped least squares, limits kept).

        Starts from ``q_init`` (default: current), then from ``home`` with the base
        yaw turned toward the goal; returns the first converged solution, else the best.
        """
        starts = [self.q() if q_init is None else np.asarray(q_init, dtype=float)]
        yaw = np.arctan2(T_goal[1, 3] - self.base_xy[1], T_goal[0, 3] - self.base_xy[0])
        h = self.home.copy()
        h[0] = yaw
        h[5] = h[5] - self.home[0] + yaw
        starts += [h, self.home.copy()]
        best = None
        for q0 in starts:
            res = self._dls(T_goal, q0, pos_tol, rot_tol, iters)
            if res.ok:
                return res
            if best is None or res.pos_err_m + 0.1 * res.rot_err_rad < \
                    best.pos_err_m + 0.1 * best.rot_err_rad:
                best = res
        return best

    def _dls(self, T_goal: np.ndarray, q0: np.ndarray, pos_tol: float, rot_tol: float,
             iters: int) -> IKResult:
        m = self.model
        d = self.scratch
        q = np.clip(q0, self.lo, self.hi)
        jp = np.zeros((3, m.nv))
        jr = np.zeros((3, m.nv))
        R_goal = T_goal[:3, :3]
        p_goal = T_goal[:3, 3]
        pos_err = rot_err = np.inf
        for _ in range(iters):
            d.qpos[:] = self.world.data.qpos
            d.qpos[self.qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            R = d.site_xmat[self.site].reshape(3, 3)
            e_pos = p_goal - d.site_xpos[self.site]
            e_rot = 0.5 * (np.cross(R[:, 0], R_goal[:, 0]) + np.cross(R[:, 1], R_goal[:, 1])
                           + np.cross(R[:, 2], R_goal[:, 2]))
            pos_err = float(np.linalg.norm(e_pos))
            rot_err = float(np.arccos(np.clip((np.trace(R.T @ R_goal) - 1) / 2, -1, 1)))
            if pos_err < pos_tol and rot_err < rot_tol:
                return IKResult(q.copy(), True, pos_err, rot_err)
            mujoco.mj_jacSite(m, d, jp, jr, self.site)
            J = np.vstack([jp[:, self.dofadr], jr[:, self.dofadr]])
            err = np.r_[e_pos, e_rot]
            lam = 1e-4 + 1e-2 * min(1.0, float(np.linalg.norm(err)))
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), err)
            step = np.abs(dq).max()
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, self.lo, self.hi)
        return IKResult(q.copy(), False, pos_err, rot_err)

    # -- collision checks --------------------------------------------------------------
    def collisions(self, q: np.ndarray, fingers: np.ndarray | None = None) -> list[str]:
        """Arm-vs-obstacle contacts at a configuration (kinematic, no physics), against
        the arm's ground model."""
        return self.ground.arm_collisions(self, self._at(q, fingers))

    def path_collisions(self, path: np.ndarray, fingers: np.ndarray | None = None,
                        samples: int = 12) -> list[str]:
        """Contacts along a joint path (checked at evenly spaced points)."""
        idx = np.linspace(0, len(path) - 1, min(samples, len(path))).round().astype(int)
        for i in idx:
            hits = self.collisions(path[i], fingers)
            if hits:
                return hits
        return []


# -- trajectories -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Trajectory:
    """A joint path ``(N, 6)`` followed with a minimum-jerk time law over ``duration``."""

    path: np.ndarray
    duration: float

    def at(self, t: float) -> np.ndarray:
        s = np.clip(t / self.duration, 0.0, 1.0) if self.duration > 0 else 1.0
        s = 10 * s**3 - 15 * s**4 + 6 * s**5
        x = s * (len(self.path) - 1)
        i = min(int(x), len(self.path) - 2) if len(self.path) > 1 else 0
        if len(self.path) == 1:
            return self.path[0]
        f = x - i
        return (1 - f) * self.path[i] + f * self.path[i + 1]

    @property
    def end(self) -> np.ndarray:
        return self.path[-1]


def joint_move(q_from: np.ndarray, q_to: np.ndarray, *, speed_scale: float = 1.0,
               min_duration: float = 0.4) -> Trajectory:
    """Straight line in joint space, timed by the joint speed limits."""
    dq = np.abs(np.asarray(q_to) - np.asarray(q_from))
    # Minimum jerk peaks at 1.875x the mean speed.
    duration = max(min_duration, 1.875 * float(np.max(dq / (JOINT_SPEED * speed_scale))))
    n = max(2, int(np.ceil(float(dq.max()) / 0.05)) + 1)
    path = np.linspace(q_from, q_to, n)
    return Trajectory(path, duration)


def cartesian_line(arm: Arm, q_from: np.ndarray, T_to: np.ndarray, *, speed_mps: float = 0.08,
                   step_m: float = 0.005) -> tuple[Trajectory | None, str]:
    """Straight tcp line (fixed orientation) from the pose at ``q_from`` to ``T_to``.

    Returns the trajectory, or None and why (an IK step failed).
    """
    T_from = arm.tcp_pose(q_from)
    dist = float(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]))
    n = max(2, int(np.ceil(dist / step_m)) + 1)
    q = np.asarray(q_from, dtype=float)
    path = [q]
    for s in np.linspace(0, 1, n)[1:]:
        T = T_to.copy()
        T[:3, 3] = (1 - s) * T_from[:3, 3] + s * T_to[:3, 3]
        res = arm._dls(T, q, 5e-4, np.radians(0.5), 60)  # warm start from the last point
        if not res.ok:
            return None, f"IK failed {s * dist * 1000:.0f} mm along the line"
        if np.abs(res.q - q).max() > 0.3:
            return None, "the line passes near a singularity (joint jump)"
        q = res.q
        path.append(q)
    return Trajectory(np.array(path), max(0.4, 1.875 * dist / speed_mps)), ""


# -- execution --------------------------------------------------------------------------------

@dataclass
class ExecutionLog:
    """What happened while executing: timing, contacts and the reason motion stopped."""

    sim_time_s: float = 0.0
    steps: int = 0
    physics_wall_s: float = 0.0  # wall time spent inside mj_step
    collision: str | None = None
    timeout: bool = False
    events: list[str] = field(default_factory=list)


class Executor:
    """Runs trajectories on the physics, watching contacts.

    The controller ticks at :data:`CONTROL_HZ`: each tick sets the actuator
    targets, advances the physics by ``substeps`` steps in one MuJoCo call and
    checks the contacts (the arm moves under 1 mm per tick, so no collision
    slips between checks).
    """

    def __init__(self, arm: Arm, *, max_sim_time_s: float = 40.0) -> None:
        self.arm = arm
        self.world = arm.world
        self.log = ExecutionLog()
        self.max_sim_time_s = max_sim_time_s
        self.finger_target = self.arm.fingers()
        self.arm_target = self.arm.q()
        self.check_collisions = True
        self.step_hook = None  # callable(world) after each control tick (recording)
        dt = self.world.model.opt.timestep
        self.substeps = max(1, int(round(1.0 / (CONTROL_HZ * dt))))
        self.tick_s = self.substeps * dt

    @property
    def stopped(self) -> bool:
        return self.log.collision is not None or self.log.timeout

    def _tick(self) -> None:
        m, d = self.world.model, self.world.data
        d.ctrl[self.arm.act_arm] = self.arm_target
        d.ctrl[self.arm.act_fingers] = self.finger_target
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, self.substeps)
        self.log.physics_wall_s += time.perf_counter() - t0
        self.log.steps += self.substeps
        self.log.sim_time_s += self.tick_s
        if physics_faulted(d):  # MuJoCo reset the state or dropped contacts: stop here
            check_physics(d, f"motion at t={self.log.sim_time_s:.2f} s")
        if self.step_hook is not None:
            self.step_hook(self.world)
        if self.check_collisions and d.ncon:
            hit = self._collision()
            if hit:
                self.log.collision = hit
                self.log.events.append(f"collision {hit} at t={d.time:.2f}s")
        if self.log.sim_time_s > self.max_sim_time_s:
            self.log.timeout = True
            self.log.events.append(f"timeout after {self.log.sim_time_s:.1f}s of motion")

    def _collision(self) -> str | None:
        m, d = self.world.model, self.world.data
        geoms = d.contact.geom[:d.ncon]
        g1, g2 = geoms[:, 0], geoms[:, 1]
        arm, obstacle = self.arm.is_arm_geom, self.arm.is_obstacle_geom
        hits = np.flatnonzero((arm[g1] & obstacle[g2]) | (arm[g2] & obstacle[g1]))
        force = np.zeros(6)
        for i in hits:
            a, b = (g1[i], g2[i]) if arm[g1[i]] else (g2[i], g1[i])
            if a in self.arm.pad_geoms:
                mujoco.mj_contactForce(m, d, int(i), force)
                if force[0] < PAD_BRUSH_FORCE_N:
                    continue  # fingertips brushing the ground
            return f"{m.geom(a).name or a} hit {m.geom(b).name or m.body(m.geom_bodyid[b]).name}"
        return None

    def run(self, traj: Trajectory, *, settle_tol: float = 0.01, settle_max_s: float = 1.0) -> bool:
        """Tracks ``traj`` then waits until the joints settle; False if motion was stopped."""
        t = 0.0
        while t < traj.duration + 1e-9 and not self.stopped:
            t += self.tick_s
            self.arm_target = traj.at(t)
            self._tick()
        return self.wait_settled(settle_tol, settle_max_s)

    def wait_settled(self, tol: float = 0.01, max_s: float = 1.0) -> bool:
        waited = 0.0
        while not self.stopped and waited < max_s:
            if np.abs(self.arm.q() - self.arm_target).max() < tol and \
                    np.abs(self.world.data.qvel[self.arm.dofadr]).max() < 0.05:
                return True
            self._tick()
            waited += self.tick_s
        return not self.stopped

    def gripper(self, target: float, duration: float, *, wait_s: float = 0.0) -> bool:
        """Moves both fingers to ``target`` (m from centre) over ``duration``, then waits."""
        start = self.finger_target.copy()
        t = 0.0
        while t < duration and not self.stopped:
            t += self.tick_s
            s = min(1.0, t / duration)
            self.finger_target = (1 - s) * start + s * target
            self._tick()
        return self.hold(wait_s)

    def hold(self, duration: float) -> bool:
        t = 0.0
        while t < duration - 1e-9 and not self.stopped:
            t += self.tick_s
            self._tick()
        return not self.stopped
