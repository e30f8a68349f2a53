"""The parked rover, its NavCam mast and the sample-fetch arm.

The robot itself is ``assets/rover/rover.xml`` (robot only, menagerie style).
This module loads it into an :class:`mujoco.MjSpec` and applies a scenario's
camera settings: mast height, stereo baseline, tilt and field of view.

Rover frame = world frame at reset: origin on the ground under the chassis
centre, +X forward, +Z up. The two NavCams share one orientation and sit
``baseline`` apart along their x axis, so they form a rectified pair
(``navcam_left`` at +Y, i.e. at -x in its own camera frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from sim.transforms import mat_to_quat

ROVER_XML = Path(__file__).resolve().parent / "assets" / "rover" / "rover.xml"

ARM_JOINTS: tuple[str, ...] = (
    "shoulder_yaw", "shoulder_pitch", "elbow", "wrist_roll", "wrist_pitch", "tool_roll")
FINGER_JOINTS: tuple[str, ...] = ("finger_left", "finger_right")
CAMERAS: tuple[str, ...] = ("navcam_left", "navcam_right", "wrist")
NAVCAMS: tuple[str, ...] = ("navcam_left", "navcam_right")
TCP_SITE = "tcp"

ARM_POSES: dict[str, tuple[float, ...]] = {
    # TCP 0.50 m over the workspace centre (1.35, 0), jaws across X, wrist camera down.
    "home": (0.1839, 1.1687, -1.7075, 0.0, -1.032, 0.1839),
    # Folded across the rover's front, below the NavCams' view of the workspace.
    "stow": (1.5708, -0.3, -2.85, 0.0, 0.1, 0.0),
    # Via-point out of (and back into) the stow: shoulder raised, elbow still folded,
    # so the forearm never sweeps the ground in front of the wheels.
    "unstow": (1.5708, 0.9, -2.6, 0.0, -0.8, 0.0),
}
FINGER_OPEN_M = 0.035
PAD_SQUEEZE_N = 15.0
"""Force each jaw squeezes a tube with: the finger actuators' ``forcerange`` limit, reached
whenever the jaws close on something wider than 10 mm (``rover.xml``, class ``finger``)."""
FINGER_POSES: dict[str, float] = {"home": FINGER_OPEN_M, "stow": 0.0, "unstow": 0.0}

_MAST_BASE_Z = 0.49  # deck top, where the mast body sits
_HEAD_HALF_HEIGHT = 0.035
_CAM_FORWARD = 0.06


@dataclass(frozen=True)
class NavcamRig:
    """Concrete NavCam settings (after the preset was applied)."""

    height_m: float
    baseline_m: float
    tilt_deg: float
    fovy_deg: float
    width: int
    height: int


@dataclass(frozen=True)
class WristCam:
    fovy_deg: float
    width: int
    height: int


def load_rover_spec(navcam: NavcamRig, wrist: WristCam) -> mujoco.MjSpec:
    """The rover MJCF as a spec, with the mast and cameras set to ``navcam``/``wrist``."""
    spec = mujoco.MjSpec.from_file(str(ROVER_XML))
    head = spec.body("navcam_head")
    head_z = navcam.height_m - _MAST_BASE_Z
    pole_half = (head_z - _HEAD_HALF_HEIGHT) / 2
    for name in ("mast_pole", "mast_pole_visual"):
        g = spec.geom(name)
        g.size = [0.03, pole_half, 0]
        g.pos = [0, 0, pole_half]
    head.pos = [0, 0, head_z]
    half_width = navcam.baseline_m / 2 + 0.05
    for name in ("head_box", "head_box_visual"):
        spec.geom(name).size = [0.05, half_width, _HEAD_HALF_HEIGHT]
    quat = mat_to_quat(navcam_R_body_cam(navcam.tilt_deg))
    for name, side in (("navcam_left", +1), ("navcam_right", -1)):
        cam = spec.camera(name)
        cam.pos = [_CAM_FORWARD, side * navcam.baseline_m / 2, 0]
        cam.quat = quat
        cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT  # the XML uses xyaxes
        cam.fovy = navcam.fovy_deg
        cam.resolution = [navcam.width, navcam.height]
        spec.geom(f"lens_{name.split('_')[1]}").pos = [0.05, side * navcam.baseline_m / 2, 0]
    cam = spec.camera("wrist")
    cam.fovy = wrist.fovy_deg
    cam.resolution = [wrist.width, wrist.height]
    # The keyframes in the XML only cover the robot; the scene writes full ones.
    for key in list(spec.keys):
        spec.delete(key)
    return spec


def navcam_R_body_cam(tilt_deg: float) -> np.ndarray:
    """Orientation of a NavCam (MuJoCo camera axes) in the mast head: forward, tilted down."""
    t = np.radians(tilt_deg)
    x = np.array([0.0, -1.0, 0.0])  # image right = rover's right
    y = np.array([np.sin(t), 0.0, np.cos(t)])  # image up
    return np.stack([x, y, np.cross(x, y)], axis=1)


def arm_qpos(pose: str) -> np.ndarray:
    """Joint positions (arm then fingers) of a named pose: 'home' or 'stow'."""
    if pose not in ARM_POSES:
        raise ValueError(f"unknown arm pose {pose!r}; allowed: {', '.join(ARM_POSES)}")
    return np.array([*ARM_POSES[pose], FINGER_POSES[pose], FINGER_POSES[pose]])
