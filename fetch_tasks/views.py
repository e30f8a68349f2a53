"""Wrist-camera viewpoints for rendering training and evaluation data.

Perception's data generators may not plan arm motion (layers point down), so
they are handed this sampler: it returns arm joint positions whose wrist
camera looks down at a tube the way the episode's look pose does, varied in
height, offset, yaw and tilt so the keypoint model sees every view it will meet.
"""

from __future__ import annotations

import cv2
import numpy as np

from fetch_tasks.arm import Arm
from fetch_tasks.grasp import LOOK_HEIGHT_M, grasp_frame
from sim.scene import World
from sim.transforms import invert_T, make_T, rot_z

LOOK_HEIGHT_RANGE_M = (0.22, 0.50)
LOOK_OFFSET_M = 0.06
LOOK_TILT_DEG = 15.0


def wrist_look_qs(world: World, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Up to ``n`` collision-unchecked arm configurations looking down at the world's tubes.

    The first view of each tube is the episode's nominal look pose
    (:data:`fetch_tasks.grasp.LOOK_HEIGHT_M` over its centre); the others vary.
    """
    if not world.tubes or n <= 0:
        return []
    arm = Arm(world)
    T_tcp_cam = arm.camera_offset("wrist")
    q_prev = arm.home.copy()
    out: list[np.ndarray] = []
    for k in range(n):
        tube = world.tubes[k % len(world.tubes)]
        T_tube = world.tube_pose(tube.index)
        nominal = k < len(world.tubes)
        yaw = 0.0 if nominal else rng.uniform(-np.pi / 3, np.pi / 3)
        axis = rot_z(yaw) @ T_tube[:3, 2]
        c = T_tube[:3, 3].copy()
        T_world_cam = grasp_frame(axis, c) @ T_tcp_cam
        if nominal:
            height, offset = LOOK_HEIGHT_M, np.zeros(2)
        else:
            height = rng.uniform(*LOOK_HEIGHT_RANGE_M)
            offset = rng.uniform(-LOOK_OFFSET_M, LOOK_OFFSET_M, 2)
            tilt_axis = np.array([*rng.normal(size=2), 0.0])
            tilt = np.radians(rng.uniform(0, LOOK_TILT_DEG))
            R = cv2.Rodrigues(tilt_axis / np.linalg.norm(tilt_axis) * tilt)[0] @ T_world_cam[:3, :3]
            T_world_cam = make_T(R, T_world_cam[:3, 3])
        T_world_cam[:3, 3] = [c[0] + offset[0], c[1] + offset[1], c[2] + height]
        res = arm.ik(T_world_cam @ invert_T(T_tcp_cam), q_prev)
        if res.ok:
            out.append(res.q)
            q_prev = res.q
    return out
