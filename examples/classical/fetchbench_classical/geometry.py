"""Multi-view geometry of a tube's image line: stereo triangulation of its centre and axis,
back-projection onto a plane, and first-order covariances by finite differences.

Conventions are those of :class:`sim.camera.CameraModel` (OpenCV camera frame: x right,
y down, z forward; ``T_world_cam`` maps camera to world). The silhouette of a cylinder is
symmetric about the image of its axis, so a mask's centroid and principal line are images
of points on the axis itself (not of the visible surface): triangulated, they give the
axis directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from fetchbench_classical.segment import Blob


@dataclass(frozen=True)
class LineObs:
    """One view's measurement of a tube's image line (all pixels).

    Attributes:
        centroid_px: (2,) the mask centroid.
        angle_rad: image-line angle (u toward v).
        ends_px: (2, 2) the two end points, in the order matched across views.
    """

    centroid_px: np.ndarray
    angle_rad: float
    ends_px: np.ndarray

    @classmethod
    def from_blob(cls, blob: Blob, flip: bool = False) -> LineObs:
        ends = blob.ends_px[::-1] if flip else blob.ends_px
        d = ends[1] - ends[0]
        return cls(blob.centroid_px.copy(), float(np.arctan2(d[1], d[0])), ends.copy())

    def to_vector(self) -> np.ndarray:
        return np.concatenate([self.centroid_px, [self.angle_rad], self.ends_px.ravel()])

    @classmethod
    def from_vector(cls, x: np.ndarray) -> LineObs:
        return cls(x[:2].copy(), float(x[2]), x[3:7].reshape(2, 2).copy())


def projection_matrix(camera) -> np.ndarray:
    """(3, 4) ``P = K [R | t]`` of ``T_cam_world``."""
    return camera.K @ camera.T_cam_world[:3, :]


def fundamental_matrix(cam_a, cam_b) -> np.ndarray:
    """(3, 3) F with ``x_b^T F x_a = 0`` for corresponding pixels (homogeneous)."""
    T_b_a = cam_b.T_cam_world @ cam_a.T_world_cam
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(cam_b.K).T @ tx @ R @ np.linalg.inv(cam_a.K)


def epipolar_distance_px(F: np.ndarray, uv_a: np.ndarray, uv_b: np.ndarray) -> float:
    """Distance (px) of ``uv_b`` from the epipolar line of ``uv_a``."""
    line = F @ np.array([uv_a[0], uv_a[1], 1.0])
    return float(abs(line @ np.array([uv_b[0], uv_b[1], 1.0])) / np.hypot(line[0], line[1]))


def triangulate(cam_a, cam_b, uv_a: np.ndarray, uv_b: np.ndarray) -> np.ndarray:
    """(3,) world point from one pixel in each view (linear triangulation)."""
    X = cv2.triangulatePoints(projection_matrix(cam_a), projection_matrix(cam_b),
                              np.asarray(uv_a, float).reshape(2, 1),
                              np.asarray(uv_b, float).reshape(2, 1))
    return X[:3, 0] / X[3, 0]


def ray_world(camera, uv_px: np.ndarray) -> np.ndarray:
    """(3,) unit world direction of the ray through pixel ``uv_px``."""
    d_cam = np.linalg.solve(camera.K, np.array([uv_px[0], uv_px[1], 1.0]))
    d = camera.T_world_cam[:3, :3] @ d_cam
    return d / np.linalg.norm(d)


def line_plane_normal(camera, obs: LineObs) -> np.ndarray:
    """(3,) world unit normal of the plane through the camera centre and the image line."""
    d = np.array([np.cos(obs.angle_rad), np.sin(obs.angle_rad)])
    r0 = ray_world(camera, obs.centroid_px)
    r1 = ray_world(camera, obs.centroid_px + 20.0 * d)
    n = np.cross(r0, r1)
    return n / np.linalg.norm(n)


def closest_on_line(p_world: np.ndarray, a_world: np.ndarray, camera, uv_px: np.ndarray
                    ) -> float:
    """Parameter ``t`` of the point ``p + t a`` of a 3D line nearest the ray through a pixel."""
    C, r = camera.centre_world, ray_world(camera, uv_px)
    w = p_world - C
    b, d, e = a_world @ r, a_world @ w, r @ w
    den = 1.0 - b * b
    return 0.0 if den < 1e-9 else float((b * e - d) / den)


def stereo_solve(cam_a, cam_b, obs_a: LineObs, obs_b: LineObs, *, use_planes: bool
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, unit axis and the two end points of a tube seen in a stereo pair.

    With ``use_planes`` the axis line is the intersection of the two planes through each
    camera centre and its image line, and the ends are the extremes of what either view
    sees of it (a tube partly hidden in one view is whole in the union); the centre is
    their midpoint. Without (the line lies along the epipolar lines and the planes
    coincide), the ends are triangulated pairwise and the centre is the triangulated
    centroid. The axis's sign follows the end points' order.

    Returns:
        centre_world (3,), axis_world (3,), ends_world (2, 3).
    """
    centroid = triangulate(cam_a, cam_b, obs_a.centroid_px, obs_b.centroid_px)
    ends = np.stack([triangulate(cam_a, cam_b, obs_a.ends_px[k], obs_b.ends_px[k])
                     for k in range(2)])
    chord = ends[1] - ends[0]
    if not use_planes:
        return centroid, chord / np.linalg.norm(chord), ends
    N = np.stack([line_plane_normal(cam_a, obs_a), line_plane_normal(cam_b, obs_b)])
    axis = np.cross(N[0], N[1])
    axis /= np.linalg.norm(axis)
    axis = axis if axis @ chord >= 0 else -axis
    b = np.array([N[0] @ cam_a.centre_world, N[1] @ cam_b.centre_world])
    p = centroid - N.T @ np.linalg.solve(N @ N.T, N @ centroid - b)
    t = [closest_on_line(p, axis, cam, uv) for cam, o in ((cam_a, obs_a), (cam_b, obs_b))
         for uv in o.ends_px]
    lo, hi = min(t), max(t)
    return p + axis * (lo + hi) / 2, axis, np.stack([p + axis * lo, p + axis * hi])


def segment_overlap(cam_a, cam_b, obs_a: LineObs, obs_b: LineObs) -> float | None:
    """How much of the shorter of two image segments the other covers, measured along
    the epipolar lines (in [0, 1]); None when the lines lie along the epipolar lines."""
    F = fundamental_matrix(cam_a, cam_b)
    d = np.array([np.cos(obs_a.angle_rad), np.sin(obs_a.angle_rad)])
    c = obs_a.centroid_px
    t_a = sorted(float((e - c) @ d) for e in obs_a.ends_px)
    t_b = []
    for e in obs_b.ends_px:
        line = F.T @ np.array([e[0], e[1], 1.0])  # in image a
        den = line[:2] @ d
        if abs(den) < 0.2 * np.hypot(line[0], line[1]):
            return None
        t_b.append(-float(line @ np.array([c[0], c[1], 1.0])) / den)
    t_b.sort()
    inter = min(t_a[1], t_b[1]) - max(t_a[0], t_b[0])
    return max(0.0, inter) / max(min(t_a[1] - t_a[0], t_b[1] - t_b[0]), 1.0)


def plane_solve(camera, obs: LineObs, height_m: float) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
    """Centre, unit axis and end points of a tube's image line back-projected onto the
    horizontal plane ``z = height_m`` (world frame)."""
    C = camera.centre_world

    def on_plane(uv):
        r = ray_world(camera, uv)
        if r[2] > -1e-6:
            raise ValueError("ray does not reach the plane")
        return C + r * (height_m - C[2]) / r[2]

    centre = on_plane(obs.centroid_px)
    ends = np.stack([on_plane(obs.ends_px[0]), on_plane(obs.ends_px[1])])
    d = np.array([np.cos(obs.angle_rad), np.sin(obs.angle_rad)])
    axis = on_plane(obs.centroid_px + 20.0 * d) - centre
    return centre, axis / np.linalg.norm(axis), ends


def propagate(fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], x: np.ndarray,
              sigma_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First-order covariances of ``fn``'s (centre, unit axis) outputs for independent
    inputs ``x`` with standard deviations ``sigma_x`` (central differences of one sigma).

    Returns:
        cov_centre (3, 3), cov_axis (3, 3); the axis's is projected across the axis.
    """
    c0, a0 = fn(x)
    Jc, Ja = np.zeros((3, len(x))), np.zeros((3, len(x)))
    for i, s in enumerate(sigma_x):
        dx = np.zeros_like(x)
        dx[i] = s
        (cp, ap), (cm, am) = fn(x + dx), fn(x - dx)
        ap, am = (ap if ap @ a0 >= 0 else -ap), (am if am @ a0 >= 0 else -am)
        Jc[:, i], Ja[:, i] = (cp - cm) / 2, (ap - am) / 2
    P = np.eye(3) - np.outer(a0, a0)
    return Jc @ Jc.T, P @ (Ja @ Ja.T) @ P
