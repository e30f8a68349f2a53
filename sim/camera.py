"""Camera models in the OpenCV convention, and the one MuJoCo -> OpenCV conversion.

OpenCV camera frame: x right, y down, z forward (the optical axis). MuJoCo
cameras look along their -z with y up; :func:`T_world_cam_from_mujoco` is the
only place that converts between the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.transforms import invert_T, make_T

R_MJCAM_CVCAM = np.diag([1.0, -1.0, -1.0])
"""Rotation taking OpenCV camera axes to MuJoCo camera axes (its own inverse)."""


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: everything perception needs to know about a camera.

    Attributes:
        name: 'navcam_left', 'navcam_right' or 'wrist' (any name for real cameras).
        K: (3, 3) intrinsics in pixels.
        T_world_cam: (4, 4) pose of the OpenCV camera frame in the world.
        width, height: image size in pixels.
    """

    name: str
    K: np.ndarray
    T_world_cam: np.ndarray
    width: int
    height: int

    @property
    def T_cam_world(self) -> np.ndarray:
        return invert_T(self.T_world_cam)

    @property
    def centre_world(self) -> np.ndarray:
        """(3,) optical centre in the world frame."""
        return self.T_world_cam[:3, 3].copy()

    def project(self, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projects (N, 3) world points.

        Returns:
            uv_px: (N, 2) pixel coordinates (x right, y down; pixel centres at integers).
            depth_m: (N,) depth along the optical axis (negative = behind the camera).
        """
        p_cam = np.asarray(p_world, dtype=float) @ self.T_cam_world[:3, :3].T \
            + self.T_cam_world[:3, 3]
        return project_cam(self.K, p_cam), p_cam[:, 2]

    def to_json(self) -> dict:
        return {"K": self.K.tolist(), "T_world_cam": self.T_world_cam.tolist(),
                "width": self.width, "height": self.height}

    @classmethod
    def from_json(cls, name: str, d: dict) -> CameraModel:
        """The inverse of :meth:`to_json` (exact: the floats round-trip)."""
        return cls(name, np.array(d["K"], float), np.array(d["T_world_cam"], float),
                   int(d["width"]), int(d["height"]))


def project_cam(K: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels; points at z <= 0 give nan."""
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_cam[:, :2] / z[:, None]) * np.diag(K)[:2] + K[:2, 2]
    uv[z <= 1e-9] = np.nan
    return uv


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """K of a MuJoCo camera: ``fovy`` is vertical; square pixels; centre at (W-1)/2, (H-1)/2."""
    fy = (height / 2) / np.tan(np.radians(fovy_deg) / 2)
    return np.array([[fy, 0.0, (width - 1) / 2], [0.0, fy, (height - 1) / 2], [0.0, 0.0, 1.0]])


def T_world_cam_from_mujoco(cam_xpos: np.ndarray, cam_xmat: np.ndarray) -> np.ndarray:
    """OpenCV camera pose from MuJoCo's ``data.cam_xpos[i]`` and ``data.cam_xmat[i]``."""
    R_world_mjcam = np.asarray(cam_xmat, dtype=float).reshape(3, 3)
    return make_T(R_world_mjcam @ R_MJCAM_CVCAM, np.asarray(cam_xpos, dtype=float))
