"""Exact ground truth of every tube in every camera frame.

For a tube and a camera: its pose, the canonical (roll-fixed) pose that the
keypoints are defined in, the 2D keypoints of both schemes with per-keypoint
visibility, its visible mask and the box around it, and the visible fraction
(visible pixels over the pixels of its unoccluded silhouette, times the share
of the silhouette inside the image; so occlusion by rocks or the rover, burial
under drifts and the image border all count; occlusion by another tube does
not, because the silhouette is drawn with all tubes).

:func:`truth_json` writes the documented ``truth.json`` format
(see ``docs/truth_format.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim.camera import CameraModel
from sim.render import Renderer
from sim.scene import World
from sim.tube import SCHEMES, TubeGeometry, canonical_T_world_tube

FORMAT_VERSION = 1
KEYPOINT_MASK_RADIUS_PX = 1.5
"""A keypoint is visible when a pixel of the tube's visible mask lies this close. An outline
corner lies on the silhouette, and at a sharp corner the nearest pixel centre the mask
covers can be a pixel's diagonal away (1.01 px seen on an unoccluded tube)."""


@dataclass(frozen=True)
class TubeView:
    """One tube as one camera sees it.

    Attributes:
        T_world_tube: (4, 4) physical pose.
        T_world_tube_canonical: (4, 4) same centre and axis, roll fixed for this
            camera (+Y away from it): the frame of the keypoints.
        keypoints_uv: scheme -> (N, 2) projected pixels (nan behind the camera).
        keypoints_visible: scheme -> (N,) bool.
        mask: (H, W) bool visible pixels of the tube.
        bbox_xyxy: (x0, y0, x1, y1) pixel box of the visible mask (inclusive
            pixel edges: x1 = last column + 1), or None when nothing is visible.
        visible_fraction: visible pixels / unoccluded silhouette pixels, in [0, 1]
            (0 when the tube is entirely out of view).
        silhouette_px: pixel count of the unoccluded silhouette inside the image.
    """

    T_world_tube: np.ndarray
    T_world_tube_canonical: np.ndarray
    keypoints_uv: dict[str, np.ndarray]
    keypoints_visible: dict[str, np.ndarray]
    mask: np.ndarray
    bbox_xyxy: tuple[int, int, int, int] | None
    visible_fraction: float
    silhouette_px: int


def project_keypoints(geometry: TubeGeometry, T_world_tube: np.ndarray, camera: CameraModel,
                      scheme: str) -> tuple[np.ndarray, np.ndarray]:
    """Canonical pose and (N, 2) pixels of a scheme's keypoints in ``camera``."""
    T_can = canonical_T_world_tube(T_world_tube, camera.centre_world)
    kp = geometry.keypoints(scheme).p_tube
    p_world = kp @ T_can[:3, :3].T + T_can[:3, 3]
    uv, _ = camera.project(p_world)
    return T_can, uv


def mask_distance(mask: np.ndarray, uv: np.ndarray, radius: int = 3) -> np.ndarray:
    """Distance (px) from each point to the nearest mask pixel centre (inf beyond ``radius``)."""
    H, W = mask.shape
    out = np.full(len(uv), np.inf)
    offs = np.arange(-radius, radius + 1)
    for k, (u, v) in enumerate(uv):
        if not np.isfinite(u) or not np.isfinite(v):
            continue
        cu, cv = int(round(u)), int(round(v))
        cols = cu + offs
        rows = cv + offs
        cols = cols[(cols >= 0) & (cols < W)]
        rows = rows[(rows >= 0) & (rows < H)]
        if len(cols) == 0 or len(rows) == 0:
            continue
        sub = mask[np.ix_(rows, cols)]
        if not sub.any():
            continue
        rr, cc = np.nonzero(sub)
        out[k] = float(np.min(np.hypot(cols[cc] - u, rows[rr] - v)))
    return out


def in_view_fraction(geometry: TubeGeometry, T_world_tube: np.ndarray,
                     camera: CameraModel, max_canvas_px: int = 2048) -> float:
    """Share of a tube's projected silhouette that falls inside the image (0..1).

    The tube's meshes are rasterised analytically on a canvas that also covers
    what lies beyond the image border; parts behind the camera count as out of view.
    """
    tris = []
    n_total = 0
    for mesh in (geometry.body_mesh(24), geometry.cap_mesh(24)):
        p_cam = (mesh.vertices @ T_world_tube[:3, :3].T + T_world_tube[:3, 3]) @ \
            camera.T_cam_world[:3, :3].T + camera.T_cam_world[:3, 3]
        faces = mesh.faces
        n_total += len(faces)
        front = (p_cam[faces, 2] > 1e-3).all(axis=1)
        uv = p_cam[:, :2] / np.maximum(p_cam[:, 2:3], 1e-3) * np.diag(camera.K)[:2] \
            + camera.K[:2, 2]
        tris.append(uv[faces[front]])
    tri = np.concatenate(tris)
    if len(tri) == 0:
        return 0.0
    lo = np.minimum(tri.reshape(-1, 2).min(axis=0), [0, 0])
    hi = np.maximum(tri.reshape(-1, 2).max(axis=0), [camera.width, camera.height])
    scale = min(1.0, max_canvas_px / float(max(hi - lo)))
    size = np.ceil((hi - lo) * scale).astype(int) + 2
    canvas = np.zeros((size[1], size[0]), np.uint8)
    pts = np.round((tri - lo) * scale * 16).astype(np.int32)
    cv2.fillPoly(canvas, list(pts), 1, cv2.LINE_8, 4)
    total = int(canvas.sum())
    if total == 0:
        return 0.0
    x0, y0 = np.round(-lo * scale).astype(int)
    x1, y1 = np.round((np.array([camera.width, camera.height]) - lo) * scale).astype(int)
    inside = int(canvas[y0:y1, x0:x1].sum())
    behind = 1.0 - sum(len(t) for t in tris) / n_total  # faces behind the camera
    return float(np.clip(inside / total * (1.0 - behind), 0.0, 1.0))


def tube_views(world: World, renderer: Renderer, camera: str,
               labels: np.ndarray | None = None) -> list[TubeView]:
    """Truth of every tube in ``camera`` for the world's current state.

    Args:
        labels: the camera's segmentation if already rendered (saves a render).
    """
    renderer.bind(world)
    cam = world.camera_model(camera)
    if labels is None:
        labels = renderer.segmentation(camera)
    silhouettes = renderer.segmentation(camera, tubes_only=True)
    views = []
    for tube in world.tubes:
        T = world.tube_pose(tube.index)
        mask = labels == tube.label
        n_vis = int(mask.sum())
        n_sil = int((silhouettes == tube.label).sum())
        uvs, visible = {}, {}
        T_can = T
        for scheme in SCHEMES:
            T_can, uv = project_keypoints(world.geometry, T, cam, scheme)
            uvs[scheme] = uv
            visible[scheme] = mask_distance(mask, uv) <= KEYPOINT_MASK_RADIUS_PX
        if n_vis:
            rows = np.flatnonzero(mask.any(axis=1))
            cols = np.flatnonzero(mask.any(axis=0))
            bbox = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        else:
            bbox = None
        in_view = in_view_fraction(world.geometry, T, cam)
        fraction = min(1.0, n_vis / n_sil) * in_view if n_sil else 0.0
        views.append(TubeView(T, T_can, uvs, visible, mask, bbox, fraction, n_sil))
    return views


def silhouettes_alone(world: World, renderer: Renderer, camera: str) -> list[np.ndarray]:
    """Each tube's whole silhouette in ``camera``, drawn without the other tubes: (H, W) bool
    per tube, as BOP's object masks are (no occluder counts, not even another tube).

    The other tubes are moved beyond the far clip plane for the render and put back, so
    the world's state is unchanged afterwards.
    """
    import mujoco

    renderer.bind(world)
    if len(world.tubes) <= 1:
        seg = renderer.segmentation(camera, tubes_only=True)
        return [seg == t.label for t in world.tubes]
    model, data = world.model, world.data
    qpos = data.qpos.copy()
    out = []
    try:
        for tube in world.tubes:
            for other in world.tubes:
                if other.index != tube.index:
                    adr = model.jnt_qposadr[model.body_jntadr[other.body_id]]
                    data.qpos[adr:adr + 3] = (0.0, 0.0, -1.0e4)
            mujoco.mj_forward(model, data)
            out.append(renderer.segmentation(camera, tubes_only=True) == tube.label)
            data.qpos[:] = qpos
    finally:
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
    return out


def truth_json(world: World, cameras: dict[str, CameraModel],
               views: dict[str, list[TubeView]], arm_pose: dict[str, str]) -> dict:
    """The documented ``truth.json`` object (see ``docs/truth_format.md``)."""
    g = world.geometry
    tubes = []
    for tube in world.tubes:
        per_cam = {}
        for name, tv in views.items():
            v = tv[tube.index]
            per_cam[name] = {
                "bbox_xyxy": list(v.bbox_xyxy) if v.bbox_xyxy is not None else None,
                "keypoints_uv": {s: _nan_to_none(v.keypoints_uv[s]) for s in SCHEMES},
                "keypoints_visible": {s: v.keypoints_visible[s].tolist() for s in SCHEMES},
                "visible_fraction": round(v.visible_fraction, 4),
                "T_world_tube_canonical": v.T_world_tube_canonical.tolist(),
            }
        tubes.append({
            "name": tube.name,
            "label": tube.label,
            "T_world_tube": world.tube_pose(tube.index).tolist(),
            "dust": round(tube.dust, 4),
            "burial": round(tube.burial, 4),
            "occlusion_target": round(tube.occlusion_target, 4),
            "cameras": per_cam,
        })
    return {
        "format_version": FORMAT_VERSION,
        "scenario": world.scenario.name,
        "seed": world.seed,
        "cameras": {name: {**cam.to_json(), "arm_pose": arm_pose[name]}
                    for name, cam in cameras.items()},
        "labels": {str(k): v for k, v in sorted(world.label_names.items())},
        "keypoint_names": {s: list(g.keypoints(s).names) for s in SCHEMES},
        "keypoints_tube": {s: g.keypoints(s).p_tube.tolist() for s in SCHEMES},
        "tube_geometry": {
            "length_m": g.length_m, "outer_diameter_m": g.outer_diameter_m,
            "cap_length_m": g.cap_length_m, "cap_diameter_m": g.cap_diameter_m,
            "dome_height_m": g.dome_height_m, "mass_kg": g.mass_kg,
        },
        "sun": {"elevation_deg": round(world.params.sun_elevation_deg, 3),
                "azimuth_deg": round(world.params.sun_azimuth_deg, 3)},
        "tubes": tubes,
    }


def _nan_to_none(uv: np.ndarray) -> list[list[float] | None]:
    return [None if not np.all(np.isfinite(p)) else [round(float(p[0]), 3),
                                                     round(float(p[1]), 3)] for p in uv]
