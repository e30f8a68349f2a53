"""The ground as the rover perceives it: an elevation map from the NavCam stereo pair.

Everything here comes from two images and their camera models, never from the
simulator's terrain or rocks:

1. :func:`disparity`: OpenCV's semi-global matcher (``StereoSGBM``, three-way mode)
   on the rectified pair, sub-pixel, invalid pixels NaN.
2. :func:`stereo_points`: each valid left pixel triangulated (``Z = f b / d``) and
   moved to the world frame with the left camera's pose.
3. :func:`elevation_map`: the points binned into square cells over the workspace
   (robust mean per cell, with its spread), points near the estimated tubes left out
   (a tube is not ground and not an obstacle), specks and spikes of stray matches
   dropped, and in the NavCam map small patches cut off from all other seen cells (a
   rock's top beside the rover, whose sides its deck hides; stray matches in the air)
   left unseen, then:

   - ``ground``: the seen cells that are no rock (more than :data:`OBSTACLE_M` above a
     median over :data:`GROUND_WINDOW_M`), filled smoothly under rocks, tubes and
     shadows;
   - ``surface``: the visible top of everything (ground and rocks); a cell no ray
     reached behind a rock is as high as the rays that passed over it allow (a
     free-space test against the measured depth); cells out of the NavCams' view take
     the ground around them (rocks there are not in the map);
   - ``obstacle``: cells where the surface stands more than :data:`OBSTACLE_M` above
     the ground (rocks);
   - ``sigma``: the one-sigma height uncertainty of each cell (the spread of its
     points over their square-rooted count, plus the disparity noise model; filled
     cells get :data:`FILLED_SIGMA_M` more).

The planner samples ``ground`` for the fingertip height and ``surface`` for
collisions (``fetch_tasks.ground``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np
from scipy import ndimage

from sim.camera import CameraModel
from sim.render import Frame
from sim.transforms import transform_points

CELL_M = 0.01
"""Edge of one elevation cell."""
MIN_POINTS = 3
"""Fewer stereo points than this leave a cell unknown."""
MIN_CROWD = 8
"""A seen cell needs this many seen cells in its 5 x 5 neighbourhood (itself included)."""
SPIKE_M = 0.05
"""A seen cell this far above the median of its seen 5 x 5 neighbourhood is a spike
(stray matches) unless :data:`SPIKE_SUPPORT` cells there stand as high (a rock that tall
is many cells wide: its height is at most 0.8 of its length)."""
SPIKE_SUPPORT = 4
"""Seen cells of the 5 x 5 neighbourhood (itself included) within 30 mm of a tall
cell's height that make it part of a rock."""
GROUND_WINDOW_M = 0.15
"""Window of the median that takes the rocks out of the surface."""
OBSTACLE_M = 0.012
"""Surface this far above the ground is an obstacle (a rock)."""
TUBE_MARGIN_M = 0.012
"""Points over an estimated tube's footprint grown by this much are left out."""
DISPARITY_SIGMA_PX = 0.25
"""One-sigma disparity noise of the matcher (sets the height floor of ``sigma``)."""
FILLED_SIGMA_M = 0.004
"""Extra height uncertainty of a cell filled from its neighbours."""
MAX_RANGE_M = 4.0
"""Stereo points farther than this from the left camera are dropped."""
ISLAND_CELLS = 400
"""In the NavCam map, a patch of seen cells that touches no other seen cell and has
fewer cells than this (4 dm2) is no ground (:func:`perceive_ground`)."""


class NotRectifiedError(ValueError):
    """The two cameras are not a rectified pair (same orientation, offset along x)."""


OBSTACLE_TOP_Z_M = 0.25
"""The disparity search reaches down to points this high (world z) at the bottom of the
image; nothing nearer is looked for."""


@dataclass(frozen=True)
class StereoSettings:
    """``StereoSGBM`` settings; disparities in pixels (``num_disparities`` 0: the range
    that spans :data:`MAX_RANGE_M` to the nearest ground in view, see
    :func:`disparity_range`)."""

    min_disparity: int = -1
    num_disparities: int = 0
    block_size: int = 5
    uniqueness_ratio: int = 5
    speckle_window: int = 100
    speckle_range: int = 2


def _match(left_gray: np.ndarray, right_gray: np.ndarray, d_lo: int, num: int,
           settings: StereoSettings) -> np.ndarray:
    """``StereoSGBM`` (three-way mode) disparity of the left image, in pixels (sub-pixel;
    no match is ``d_lo - 1``)."""
    bs = settings.block_size
    sgbm = cv2.StereoSGBM_create(
        minDisparity=d_lo, numDisparities=num, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
        disp12MaxDiff=1, uniquenessRatio=settings.uniqueness_ratio,
        speckleWindowSize=settings.speckle_window, speckleRange=settings.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    return sgbm.compute(left_gray, right_gray).astype(np.float32) / 16.0


def disparity_range(left: CameraModel, baseline: float) -> tuple[int, int]:
    """(min_disparity, num_disparities) for the pair: from the farthest point kept
    (:data:`MAX_RANGE_M`) to where the bottom row of the image meets the plane
    ``z = OBSTACLE_TOP_Z_M``; ``num_disparities`` a multiple of 16 that fits the image."""
    K, T = left.K, left.T_world_cam
    f = float(K[0, 0])
    us = np.array([0.0, left.width / 2, left.width - 1.0])
    rays_cam = np.stack([(us - K[0, 2]) / K[0, 0], np.full(3, (left.height - 1 - K[1, 2])
                                                           / K[1, 1]), np.ones(3)], axis=1)
    rays_world = rays_cam @ T[:3, :3].T
    dz = rays_world[:, 2]
    with np.errstate(divide="ignore"):
        t = (OBSTACLE_TOP_Z_M - T[2, 3]) / dz  # depth along the optical axis (ray z = 1)
    t = t[(dz < 0) & (t > 0)]
    z_near = float(t.min()) if t.size else 0.5
    d_lo = int(np.floor(f * baseline / MAX_RANGE_M))
    d_hi = f * baseline / max(z_near, 0.05)
    num = int(np.ceil(max(d_hi - d_lo, 16) / 16)) * 16
    num = min(num, max(16, (left.width - d_lo - 8) // 16 * 16))
    return d_lo, num


def baseline_m(left: CameraModel, right: CameraModel) -> float:
    """The pair's baseline; raises :class:`NotRectifiedError` unless ``right`` sits
    straight along the left camera's +x with the same orientation and intrinsics."""
    T_left_right = np.linalg.inv(left.T_world_cam) @ right.T_world_cam
    t = T_left_right[:3, 3]
    b = float(t[0])
    if (b <= 0 or np.abs(T_left_right[:3, :3] - np.eye(3)).max() > 1e-6
            or np.abs(t[1:]).max() > 1e-6 * max(b, 1.0)
            or not np.allclose(left.K, right.K) or (left.width, left.height)
            != (right.width, right.height)):
        raise NotRectifiedError(
            f"{left.name} and {right.name} are not a rectified pair (right camera at "
            f"{np.round(t, 4).tolist()} m in the left frame; it must be at (+b, 0, 0) with the "
            "same orientation, intrinsics and size)")
    return b


def disparity(left: Frame, right: Frame, settings: StereoSettings = StereoSettings()
              ) -> np.ndarray:
    """(H, W) float32 disparity of the left image in pixels, NaN where there is no match."""
    b = baseline_m(left.camera, right.camera)
    if left.rgb is None or right.rgb is None:
        raise ValueError("disparity needs the RGB images of both cameras")
    d_lo, num = disparity_range(left.camera, b)
    if settings.num_disparities:
        d_lo, num = settings.min_disparity, settings.num_disparities
    gl = cv2.cvtColor(left.rgb, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right.rgb, cv2.COLOR_RGB2GRAY)
    d = _match(gl, gr, d_lo, num, settings)
    d[d < d_lo] = np.nan
    return d


@dataclass(frozen=True)
class StereoPoints:
    """Triangulated stereo points.

    Attributes:
        p_world: (N, 3) points in the world frame (m).
        range_m: (N,) distance from the left camera.
        sigma_z_m: (N,) one-sigma height error of each point from the disparity noise.
    """

    p_world: np.ndarray
    range_m: np.ndarray
    sigma_z_m: np.ndarray


def stereo_points(left: Frame, right: Frame, disp: np.ndarray | None = None, *,
                  max_range_m: float = MAX_RANGE_M, exclude: np.ndarray | None = None
                  ) -> StereoPoints:
    """Every valid left pixel of the pair triangulated into the world frame (but the
    pixels of the (H, W) bool mask ``exclude``)."""
    cam = left.camera
    b = baseline_m(cam, right.camera)
    if disp is None:
        disp = disparity(left, right)
    valid = np.isfinite(disp)
    if exclude is not None:
        valid &= ~exclude
    v, u = np.nonzero(valid)
    d = disp[v, u].astype(float)
    p_cam = _back_project(cam, u, v, cam.K[0, 0] * b / d)
    rng = np.linalg.norm(p_cam, axis=1)
    keep = rng <= max_range_m
    p_cam, rng, d = p_cam[keep], rng[keep], d[keep]
    R, t = cam.T_world_cam[:3, :3], cam.T_world_cam[:3, 3]
    p_world = p_cam @ R.T + t
    # dZ = Z / d * sigma_d along the optical axis; the point moves along its ray.
    sigma_ray = rng / d * DISPARITY_SIGMA_PX
    ray_z = np.abs(p_world[:, 2] - t[2]) / np.maximum(rng, 1e-9)
    return StereoPoints(p_world, rng, sigma_ray * ray_z)


def _back_project(camera: CameraModel, u: np.ndarray, v: np.ndarray, z: np.ndarray
                  ) -> np.ndarray:
    """(N, 3) camera-frame points of pixels (u, v) at depths ``z`` along the optical axis."""
    K = camera.K
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)


WRIST_RANGE_M = (0.22, 0.9)
"""Depths the wrist pair keeps (nearer is the gripper's own fingers)."""


@dataclass(frozen=True)
class MovedPair:
    """One camera's two frames from nearby poses, rectified (:func:`rectify_moved_pair`).

    Attributes:
        frames: the two frames as given.
        R1: (3, 3) turns the first camera's frame into the rectified one.
        P1: (3, 4) the rectified first camera's projection (``P1[0, 0]`` is its focal).
        Q: (4, 4) disparity-to-depth matrix of ``cv2.reprojectImageTo3D``.
        maps: the two ``(map_x, map_y)`` remaps.
        baseline_m: the distance between the two camera centres.
    """

    frames: tuple[Frame, Frame]
    R1: np.ndarray
    P1: np.ndarray
    Q: np.ndarray
    maps: tuple
    baseline_m: float

    @property
    def focal_px(self) -> float:
        return float(self.P1[0, 0])

    @cached_property
    def gray(self) -> tuple[np.ndarray, np.ndarray]:
        """The two images in grey, remapped into the rectified frames (same rows); made
        on first use."""
        return tuple(cv2.remap(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), mx, my,
                               cv2.INTER_LINEAR)
                     for f, (mx, my) in zip(self.frames, self.maps, strict=True))

    @cached_property
    def rgb(self) -> tuple[np.ndarray, np.ndarray]:
        """The two colour images remapped into the rectified frames; made on first use."""
        return tuple(cv2.remap(f.rgb, mx, my, cv2.INTER_LINEAR)
                     for f, (mx, my) in zip(self.frames, self.maps, strict=True))

    def to_rectified(self, camera: CameraModel, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of the first frame in the rectified first image."""
        pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, np.ascontiguousarray(camera.K, float), np.zeros(5),
                                   R=self.R1, P=self.P1).reshape(-1, 2)

    def to_first_camera(self, p_rect: np.ndarray) -> np.ndarray:
        """(N, 3) rectified-frame points in the first camera's frame."""
        return np.asarray(p_rect, float) @ self.R1  # R1 turns camera 1 into the rectified frame


def rectify_moved_pair(first: Frame, second: Frame) -> MovedPair:
    """One camera's two frames from nearby poses (the wrist camera moved sideways by the
    arm), rectified by OpenCV (``stereoRectify``, from the two camera models).

    ``second`` must lie roughly along ``first``'s +x (it is the right view); raises
    :class:`NotRectifiedError` otherwise.
    """
    c1, c2 = first.camera, second.camera
    if first.rgb is None or second.rgb is None:
        raise ValueError("a moved pair needs the RGB images of both frames")
    T_2_1 = np.linalg.inv(c2.T_world_cam) @ c1.T_world_cam  # p2 = R p1 + t
    t = T_2_1[:3, 3]
    if t[0] >= 0 or abs(t[0]) < 2 * max(abs(t[1]), abs(t[2])):
        raise NotRectifiedError(f"the second frame of {c1.name} is not to the right of the "
                                f"first (offset {np.round(-t, 4).tolist()} m)")
    size = (c1.width, c1.height)
    zero = np.zeros(5)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        np.ascontiguousarray(c1.K, float), zero, np.ascontiguousarray(c2.K, float), zero, size,
        np.ascontiguousarray(T_2_1[:3, :3]), t.reshape(3, 1).copy(),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    maps = tuple(cv2.initUndistortRectifyMap(K, zero, R, P, size, cv2.CV_32FC1)
                 for K, R, P in ((c1.K, R1, P1), (c2.K, R2, P2)))
    return MovedPair((first, second), R1, P1, Q, maps, float(np.linalg.norm(t)))


def moved_pair_points(first: Frame, second: Frame, *,
                      settings: StereoSettings = StereoSettings(),
                      depth_range_m: tuple[float, float] = WRIST_RANGE_M) -> StereoPoints:
    """Stereo points of one camera's two frames from nearby poses (the wrist camera moved
    sideways by the arm): rectified (:func:`rectify_moved_pair`), matched by
    ``StereoSGBM``, back-projected and moved to the world frame.

    ``second`` must lie roughly along ``first``'s +x (it is the right view).
    """
    c1 = first.camera
    pair = rectify_moved_pair(first, second)
    size = (c1.width, c1.height)
    g = pair.gray
    f_px, b = pair.focal_px, pair.baseline_m
    d_lo = int(np.floor(f_px * b / depth_range_m[1]))
    num = int(np.ceil((f_px * b / depth_range_m[0] - d_lo) / 16)) * 16
    num = max(16, min(num, (c1.width - d_lo - 8) // 16 * 16))
    disp = _match(g[0], g[1], d_lo, num, settings)
    valid = disp >= d_lo  # the matcher marks no match as d_lo - 1
    # Rectification leaves a border with no image: nothing is matched there.
    valid &= cv2.remap(np.ones(size[::-1], np.uint8), *pair.maps[0], cv2.INTER_NEAREST) > 0
    p_rect = cv2.reprojectImageTo3D(disp, pair.Q)[valid].astype(float)
    p_cam1 = pair.to_first_camera(p_rect)
    p_world = p_cam1 @ c1.T_world_cam[:3, :3].T + c1.T_world_cam[:3, 3]
    rng = np.linalg.norm(p_cam1, axis=1)
    d = disp[valid].astype(float)
    ray_z = np.abs(p_world[:, 2] - c1.T_world_cam[2, 3]) / np.maximum(rng, 1e-9)
    keep = (rng >= depth_range_m[0]) & (rng <= depth_range_m[1])
    return StereoPoints(p_world[keep], rng[keep],
                        (rng / d * DISPARITY_SIGMA_PX * ray_z)[keep])


@dataclass(frozen=True)
class TubeFootprint:
    """Where an estimated tube lies (its points are neither ground nor obstacle)."""

    centre_world: np.ndarray
    axis_world: np.ndarray
    half_length_m: float
    radius_m: float


@dataclass(frozen=True)
class SelfBox:
    """An oriented box around a part of the rover's own body (its points are no ground).

    Attributes:
        centre_world: (3,) box centre; R_world_box: (3, 3); half_m: (3,) half sizes.
    """

    centre_world: np.ndarray
    R_world_box: np.ndarray
    half_m: np.ndarray


@dataclass(frozen=True)
class ElevationMap:
    """A grid over the workspace, row ``i`` at ``y0 + (i + 0.5) cell``, column ``j`` at
    ``x0 + (j + 0.5) cell`` (world frame, metres).

    Attributes:
        surface: (rows, cols) top of what the cameras saw (ground and rocks), filled.
        ground: (rows, cols) the ground with the obstacles taken out, filled.
        sigma: (rows, cols) one-sigma height uncertainty of ``surface``.
        observed: (rows, cols) bool, cells with enough stereo points of their own.
        obstacle: (rows, cols) bool, rock cells.
        excluded: (rows, cols) bool, cells left out as tube.
    """

    x0: float
    y0: float
    cell_m: float
    surface: np.ndarray
    ground: np.ndarray
    sigma: np.ndarray
    observed: np.ndarray
    obstacle: np.ndarray
    excluded: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.surface.shape

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) world x and y of every cell centre."""
        return _cell_centres(self.x0, self.y0, self.cell_m, *self.shape)

    def _sample(self, grid: np.ndarray, x, y) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        rows, cols = grid.shape
        fx = np.clip((x - self.x0) / self.cell_m - 0.5, 0, cols - 1 - 1e-9)
        fy = np.clip((y - self.y0) / self.cell_m - 0.5, 0, rows - 1 - 1e-9)
        j, i = np.floor(fx).astype(int), np.floor(fy).astype(int)
        tx, ty = fx - j, fy - i
        return ((1 - tx) * (1 - ty) * grid[i, j] + tx * (1 - ty) * grid[i, j + 1]
                + (1 - tx) * ty * grid[i + 1, j] + tx * ty * grid[i + 1, j + 1])

    def ground_at(self, x, y) -> np.ndarray:
        """Ground height (bilinear) at world (x, y); clamped at the map's edge."""
        return self._sample(self.ground, x, y)

    def surface_at(self, x, y) -> np.ndarray:
        """Height of the top of the ground and rocks (bilinear) at world (x, y)."""
        return self._sample(self.surface, x, y)

    def sigma_at(self, x, y) -> np.ndarray:
        return self._sample(self.sigma, x, y)

    def refined(self, local: ElevationMap, view: RangeView | None = None) -> ElevationMap:
        """This map with the cells ``local`` (same grid step, e.g. from the wrist pair over
        the tube) observed taken from it: a nearer, overhead view wins.

        ``view``: what the camera of ``local`` measured. Where neither map saw a cell but
        its rays passed over it, the surface is no higher than they allow (the lower of
        the two bounds: a speck the wrist pair did not match, in the shadow the NavCams
        saw behind a rock, is no longer a rock as tall as that shadow)."""
        rows, cols = self.shape
        j0 = int(round((local.x0 - self.x0) / self.cell_m))
        i0 = int(round((local.y0 - self.y0) / self.cell_m))
        lr, lc = local.shape
        # The overlap of the two grids, in each one's indices.
        a0, a1 = max(i0, 0), min(i0 + lr, rows)
        b0, b1 = max(j0, 0), min(j0 + lc, cols)
        if a0 >= a1 or b0 >= b1:
            return self
        here = (slice(a0, a1), slice(b0, b1))
        there = (slice(a0 - i0, a1 - i0), slice(b0 - j0, b1 - j0))
        seen = local.observed[there]
        out = {k: getattr(self, k).copy() for k in ("surface", "ground", "sigma", "observed",
                                                    "obstacle")}
        for k in out:
            out[k][here][seen] = getattr(local, k)[there][seen]
        if view is not None:
            unseen = ~seen & ~self.observed[here] & ~self.excluded[here]
            X, Y = local.cell_centres()
            x, y, z0 = X[there][unseen], Y[there][unseen], local.ground[there][unseen]
            bound, passed = _ray_bound_passed(view, x, y, z0, step_m=NEAR_STEP_M,
                                              margin_m=NEAR_MARGIN_M)
            surface, ground = out["surface"][here], out["ground"][here]
            cells = np.zeros_like(unseen)
            cells[unseen] = passed
            surface[cells] = np.minimum(surface[cells], bound[passed])
            # A bound a few stray matches made (a cell or two standing an obstacle's
            # height over the seen ground around it, which a rock that tall would not,
            # being wider) is no rock: the ground there.
            heights = np.where(out["observed"][here] | cells, surface, np.nan)
            stray = _spikes(heights, OBSTACLE_M, half_support=True) & cells
            surface[stray] = ground[stray]
            ground[cells] = np.minimum(ground[cells], surface[cells])
            out["obstacle"][here][cells] = (surface[cells] - ground[cells]) > OBSTACLE_M
        return replace(self, **out)

    def on_ground(self, cells: np.ndarray,
                  plane: tuple[float, float, float] | None = None) -> ElevationMap:
        """The map with ``cells`` (bool, e.g. under the rover's own body, which stands on
        the ground there) taken as bare ground: no obstacle, no shadow; at the height of
        ``plane`` (``z = a x + b y + c``: where the wheels touch) when given, else filled
        from the ground around."""
        if not cells.any():
            return self
        # What was seen there is the rover itself (whatever the self mask missed).
        if plane is not None:
            X, Y = self.cell_centres()
            ground = np.where(cells, plane[0] * X + plane[1] * Y + plane[2], self.ground)
        else:
            ground = _fill_smooth(np.where(cells, np.nan, self.ground))
        surface = np.where(cells, ground, self.surface)
        return replace(self, surface=surface, ground=ground, observed=self.observed & ~cells,
                       obstacle=self.obstacle & ~cells)

    def without(self, tubes: list[TubeFootprint], *, rest_on: bool = False) -> ElevationMap:
        """The map with the cells under ``tubes`` re-filled from the ground around them.

        ``rest_on``: the tubes lie on the ground, so around each (within its length) no
        unseen cell's ground is higher than the tube's underside.
        """
        X, Y = self.cell_centres()
        cut = _over_tubes(X, Y, tubes)
        if not cut.any():
            return self
        surface = _fill_smooth(np.where(cut, np.nan, self.surface))
        ground = _fill_smooth(np.where(cut, np.nan, self.ground))
        if rest_on:
            for t in tubes:
                along, across = _footprint_coords(X, Y, t)
                near = (~self.observed & (np.abs(along) <= t.half_length_m + TUBE_MARGIN_M)
                        & (across <= 0.06))
                under = float(t.centre_world[2]) - t.radius_m
                ground[near] = np.minimum(ground[near], under)
                surface[near & cut] = np.minimum(surface[near & cut], under)
        return replace(self, surface=surface, ground=ground, observed=self.observed & ~cut,
                       obstacle=self.obstacle & ~cut, excluded=self.excluded | cut)


@dataclass(frozen=True)
class MapBounds:
    """The world rectangle the map covers (the arm's workspace in front of the rover)."""

    x_min: float = 0.30
    x_max: float = 2.30
    y_min: float = -1.20
    y_max: float = 1.20


def elevation_map(points: StereoPoints, *, bounds: MapBounds = MapBounds(),
                  tubes: list[TubeFootprint] = (), view: RangeView | None = None,
                  cell_m: float = CELL_M, island_cells: int = 0) -> ElevationMap:
    """Bins stereo points into an :class:`ElevationMap` (see the module docstring);
    points near ``tubes`` are left out; ``view`` (the left camera's depth) bounds the
    cells it could not see (without it they take the ground's height).

    ``island_cells``: seen cells in a patch (8-connected) of fewer cells than this are
    left unseen: a rock's top whose sides the rover's deck hides from the mast, or stray
    matches in the air, are no ground to fill the hidden cells around them from (with
    ``view``, the free-space test still bounds their surface)."""
    cols = int(round((bounds.x_max - bounds.x_min) / cell_m))
    rows = int(round((bounds.y_max - bounds.y_min) / cell_m))
    p = points.p_world
    j = np.floor((p[:, 0] - bounds.x_min) / cell_m).astype(int)
    i = np.floor((p[:, 1] - bounds.y_min) / cell_m).astype(int)
    inside = (j >= 0) & (j < cols) & (i >= 0) & (i < rows)
    keep = inside & ~_over_tubes(p[:, 0], p[:, 1], tubes)
    idx = i[keep] * cols + j[keep]
    z = p[keep, 2]
    n_cells = rows * cols
    # Robust mean: a first mean and spread, then the points within 2.5 sigma of it.
    n = np.bincount(idx, minlength=n_cells).astype(float)
    s1 = np.bincount(idx, z, n_cells)
    s2 = np.bincount(idx, z * z, n_cells)
    mean = s1 / np.maximum(n, 1)
    sd = np.sqrt(np.maximum(s2 / np.maximum(n, 1) - mean**2, 0.0))
    good = np.abs(z - mean[idx]) <= 2.5 * sd[idx] + 1e-4
    idx, z = idx[good], z[good]
    sig_pt = points.sigma_z_m[keep][good]
    n = np.bincount(idx, minlength=n_cells).astype(float)
    s1 = np.bincount(idx, z, n_cells)
    s2 = np.bincount(idx, z * z, n_cells)
    sp = np.bincount(idx, sig_pt**2, n_cells)
    mean = s1 / np.maximum(n, 1)
    var = np.maximum(s2 / np.maximum(n, 1) - mean**2, 0.0)
    observed = (n >= MIN_POINTS).reshape(rows, cols)
    # Specks: a few cells of stray matches, far from any other seen cell, are no ground.
    crowd = cv2.boxFilter(observed.astype(np.float32), -1, (5, 5), normalize=False,
                          borderType=cv2.BORDER_CONSTANT)
    observed &= crowd >= MIN_CROWD
    height = np.where(observed, mean.reshape(rows, cols), np.nan)
    spikes = _spikes(height)
    observed &= ~spikes
    if island_cells > 0:
        observed &= ~_islands(observed, island_cells)
    height[~observed] = np.nan
    # The standard error of the cell's mean, and the matcher's noise, which its points
    # share (a disparity bias moves them together), so it does not average out.
    sigma = np.sqrt((var + sp) / np.maximum(n, 1)).reshape(rows, cols)

    X, Y = _cell_centres(bounds.x_min, bounds.y_min, cell_m, rows, cols)
    excluded = _over_tubes(X, Y, tubes) & ~observed
    # The ground: the seen cells that are no rock, filled smoothly (under the rocks, the
    # tubes and the shadows).
    coarse = _coarse_median(_fill_smooth(height), GROUND_WINDOW_M / cell_m)
    rock = observed & ((height - coarse) > OBSTACLE_M)
    ground = _fill_smooth(np.where(observed & ~rock, height, np.nan))
    # The surface: what was seen; a tube's cells, the ground; cells no ray reached (rock
    # shadows), as high as the rays that passed over them allow.
    surface = np.where(observed, height, ground)
    unseen = ~observed & ~excluded
    if view is not None and unseen.any():
        surface[unseen] = np.maximum(
            ground[unseen], _ray_bound(view, X[unseen], Y[unseen], ground[unseen]))
    obstacle = (surface - ground) > OBSTACLE_M
    sigma = np.where(observed, sigma, np.nan)
    sigma = _fill_smooth(sigma) + np.where(observed, 0.0, FILLED_SIGMA_M)
    return ElevationMap(bounds.x_min, bounds.y_min, cell_m, surface, ground, sigma,
                        observed, obstacle, excluded)


def _islands(cells: np.ndarray, min_cells: int) -> np.ndarray:
    """The cells of ``cells`` (bool) in 8-connected patches of fewer than ``min_cells``,
    but the largest patch (the rest of the seen ground, however small)."""
    labels, n = ndimage.label(cells, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.zeros_like(cells)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    small = sizes < min_cells
    small[0] = False  # the unseen cells
    small[1 + int(np.argmax(sizes[1:]))] = False
    return small[labels]


def _nanmedian_first_axis(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=0)``, bit for bit, by one sort (NaN sorts last): about 4x
    faster on a map's 25 stacked windows. NaN where a column holds no number."""
    s = np.sort(a, axis=0)
    n = (~np.isnan(a)).sum(axis=0)
    lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[None], axis=0)[0]
    hi = np.take_along_axis(s, (n // 2)[None], axis=0)[0]
    out = np.mean(np.stack([lo, hi]), axis=0)  # np.median's mean of the middle two
    out[n == 0] = np.nan
    return out


def _spikes(height: np.ndarray, rise_m: float = SPIKE_M, half_support: bool = False
            ) -> np.ndarray:
    """Seen cells (finite ``height``) that stand ``rise_m`` over the median of their
    seen 5 x 5 neighbourhood with fewer than :data:`SPIKE_SUPPORT` cells there as high
    (within 30 mm of its height; ``half_support``: at least halfway up from the median)."""
    rows, cols = height.shape
    padded = np.pad(height, 2, constant_values=np.nan)
    window = np.stack([padded[a:a + rows, b:b + cols] for a in range(5) for b in range(5)])
    median = _nanmedian_first_axis(window)
    tall = np.isfinite(height) & (height - median > rise_m)
    if not tall.any():
        return tall
    below = (height[tall] - median[tall]) / 2 if half_support else 0.03
    support = (window[:, tall] >= height[tall] - below).sum(axis=0)
    out = np.zeros_like(tall)
    out[tall] = support < SPIKE_SUPPORT
    return out


@dataclass(frozen=True)
class RangeView:
    """What one camera measured: its model and the (H, W) depth along its optical axis
    (m, NaN where nothing was matched), for free-space tests."""

    camera: CameraModel
    depth_m: np.ndarray

    @classmethod
    def of_points(cls, camera: CameraModel, p_world: np.ndarray,
                  exclude: np.ndarray | None = None) -> RangeView:
        """The view of ``camera`` onto measured world points (each pixel the nearest
        point that projects into it; NaN where none does, and on the (H, W) bool mask
        ``exclude``): the depth image of a pair matched in another (rectified) frame."""
        uv, z = camera.project(p_world)
        front = z > 1e-6
        u, v = np.round(uv[front]).astype(np.int64).T
        z = z[front]
        depth = np.full((camera.height, camera.width), np.inf, np.float32)
        inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        np.minimum.at(depth, (v[inside], u[inside]), z[inside].astype(np.float32))
        depth[~np.isfinite(depth)] = np.nan
        if exclude is not None:
            depth[exclude] = np.nan
        return cls(camera, depth)


SHADOW_TOP_M = 0.30
"""Free-space tests look this far above the ground for the top of a shadowed cell."""
FREE_MARGIN_M = 0.01
"""A point is seen through when the measured depth lies this much beyond it."""
NEAR_STEP_M = 0.002
NEAR_MARGIN_M = 0.005
"""The free-space test's height step and margin for a view from under half a metre (the
wrist pair over the tube: depth noise about 1.5 mm at 0.35 m); with the NavCams' 1 cm
step and margin, a cell beside the ground it saw would be bounded 2 cm over it, an
obstacle."""


def _ray_bound(view: RangeView, x: np.ndarray, y: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """The highest the surface can be at unseen cells (x, y) (:func:`_ray_bound_passed`)."""
    return _ray_bound_passed(view, x, y, z0)[0]


def _ray_bound_passed(view: RangeView, x: np.ndarray, y: np.ndarray, z0: np.ndarray, *,
                      step_m: float = 0.01, margin_m: float = FREE_MARGIN_M
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The highest the surface can be at unseen cells (x, y), and where a ray passed
    over the cell (the bound is a measurement there, an assumption elsewhere).

    The bound is the lowest height above
    which every point lies in front of what the camera measured through it (the rays
    passed over it). A cell seen through nowhere because something in the scene stands
    in front of it gets ``z0 +`` :data:`SHADOW_TOP_M`; one out of the image, or behind a
    stretch the matcher could not match, gets ``z0`` (the ground around: the map cannot
    tell, and the arm works inside the NavCams' view); so does one behind the rover's
    own body (whose pixels :func:`perceive_ground` leaves unmeasured) down to where
    something else hides it."""
    levels = np.arange(0.0, SHADOW_TOP_M + 1e-9, step_m)
    cam = view.camera
    T = cam.T_cam_world
    H, W = view.depth_m.shape
    P = np.stack([np.repeat(x[:, None], len(levels), 1), np.repeat(y[:, None], len(levels), 1),
                  z0[:, None] + levels[None, :]], axis=-1)  # (cells, levels, 3)
    pc = P @ T[:3, :3].T + T[:3, 3]
    zc = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(pc[..., 0] / zc * cam.K[0, 0] + cam.K[0, 2]).astype(np.int64)
        v = np.round(pc[..., 1] / zc * cam.K[1, 1] + cam.K[1, 2]).astype(np.int64)
    inside = (zc > 0.05) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    measured = np.full(zc.shape, np.nan)
    measured[inside] = view.depth_m[v[inside], u[inside]]
    free = measured > zc + margin_m  # NaN compares False: not known to be free
    # A level is blocked when the ray through it ended at or before it; it is unknown
    # when nothing was measured there (unmatched, out of the image, or the rover's own
    # body). Unknown levels neither free nor block: a speck the matcher left empty, or
    # the rover's deck in front of the ground beside it, made false obstacles up to
    # 30 cm high on the arm's way out of its stow.
    blocked = np.isfinite(measured) & ~free
    # From the top down to the first blocked level; it bounds the cell where a ray
    # passed over it (a known-free level on the way).
    open_above = np.flip(np.cumprod(np.flip(~blocked, axis=1), axis=1), axis=1).astype(bool)
    passed = (open_above & free).any(axis=1)
    # Seen through nowhere: hidden by something in the scene (a tall rock) counts as
    # high; out of the image, or behind the rover's own body (the ground it stands
    # on), as the ground around.
    hidden = (measured[:, 0] < zc[:, 0] - margin_m)
    lowest = np.where(passed, np.argmax(open_above, axis=1),
                      np.where(hidden, len(levels) - 1, 0))
    return z0 + levels[lowest], passed


def _cell_centres(x0: float, y0: float, cell_m: float, rows: int, cols: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(x0 + (np.arange(cols) + 0.5) * cell_m,
                       y0 + (np.arange(rows) + 0.5) * cell_m)


def _over_tubes(x: np.ndarray, y: np.ndarray, tubes) -> np.ndarray:
    """Where (x, y) lies over an estimated tube's footprint grown by the margin (seen
    from above: the estimate's height may be off, its place on the ground much less)."""
    out = np.zeros(np.shape(x), bool)
    for t in tubes:
        along, across = _footprint_coords(x, y, t)
        out |= (np.abs(along) <= t.half_length_m + TUBE_MARGIN_M) & \
               (across <= t.radius_m + TUBE_MARGIN_M)
    return out


def _footprint_coords(x: np.ndarray, y: np.ndarray, t: TubeFootprint
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Distances along and across a tube's horizontal axis from its centre."""
    a = np.asarray(t.axis_world, float)[:2]
    if np.linalg.norm(a) < 1e-6:  # standing upright
        a = np.array([1.0, 0.0])
    a = a / np.linalg.norm(a)
    rx, ry = x - t.centre_world[0], y - t.centre_world[1]
    return rx * a[0] + ry * a[1], np.abs(-rx * a[1] + ry * a[0])


def self_mask(camera: CameraModel, boxes: list[SelfBox], grow_px: int = 6) -> np.ndarray:
    """(H, W) bool: the pixels where ``camera`` sees the rover's own boxes (each box's
    projected corners filled, grown by ``grow_px`` for the matcher's edge blur)."""
    mask = np.zeros((camera.height, camera.width), np.uint8)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    T = camera.T_cam_world
    eye = camera.T_world_cam[:3, 3]
    for b in boxes:
        if (np.abs((eye - b.centre_world) @ np.asarray(b.R_world_box))
                <= np.asarray(b.half_m)).all():
            continue  # the camera's own housing: it frames the image, hides no ground
        corners = np.asarray(b.centre_world) + (signs * np.asarray(b.half_m)) @ np.asarray(
            b.R_world_box).T
        p_cam = _clip_near(corners @ T[:3, :3].T + T[:3, 3])
        if len(p_cam) < 3:
            continue
        uv = (p_cam[:, :2] / p_cam[:, 2:3]) * [camera.K[0, 0], camera.K[1, 1]] + \
            [camera.K[0, 2], camera.K[1, 2]]
        uv = np.clip(uv, -4 * camera.width, 5 * camera.width)  # near-plane points can be far out
        hull = cv2.convexHull(np.round(uv).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    if grow_px:
        mask = cv2.dilate(mask, np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8))
    return mask.astype(bool)


_NEAR_M = 0.02
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def _clip_near(p_cam: np.ndarray) -> np.ndarray:
    """A box's 8 corners (camera frame, in the corner order of :func:`self_mask`) clipped
    by the plane ``z = _NEAR_M``: the corners in front and where the edges cross it (the
    clipped box is convex, so the hull of their projections is its silhouette)."""
    front = p_cam[:, 2] >= _NEAR_M
    pts = list(p_cam[front])
    for a, b in _BOX_EDGES:
        if front[a] != front[b]:
            t = (_NEAR_M - p_cam[a, 2]) / (p_cam[b, 2] - p_cam[a, 2])
            pts.append(p_cam[a] + t * (p_cam[b] - p_cam[a]))
    return np.array(pts).reshape(-1, 3)


def _fill_smooth(grid: np.ndarray, max_iter: int = 64) -> np.ndarray:
    """NaN cells filled by normalised convolution, growing outward from known cells."""
    out = grid.astype(float).copy()
    known = np.isfinite(out)
    if known.all():
        return out
    if not known.any():
        return np.zeros_like(out)
    for _ in range(max_iter):
        vals = np.where(known, out, 0.0).astype(np.float32)
        num = cv2.boxFilter(vals, -1, (5, 5), normalize=False, borderType=cv2.BORDER_REPLICATE)
        den = cv2.boxFilter(known.astype(np.float32), -1, (5, 5), normalize=False,
                            borderType=cv2.BORDER_REPLICATE)
        new = ~known & (den > 0)
        out[new] = num[new] / den[new]
        known = known | new
        if known.all():
            return out
    # What no known cell reached (far from any view): the median of what was seen.
    out[~known] = float(np.median(out[known]))
    return out


def _coarse_median(grid: np.ndarray, window_cells: float) -> np.ndarray:
    """A median over about ``window_cells`` cells, taken on a grid coarsened 3x (the
    rocks it takes out are many cells across) and brought back bilinearly."""
    f = 3
    rows, cols = grid.shape
    pr, pc = (-rows) % f, (-cols) % f
    padded = np.pad(grid, ((0, pr), (0, pc)), mode="edge")
    small = padded.reshape(padded.shape[0] // f, f, padded.shape[1] // f, f).mean(axis=(1, 3))
    size = 2 * int(round(window_cells / f / 2)) + 1
    med = ndimage.median_filter(small, size=size, mode="nearest")
    up = cv2.resize(med.astype(np.float32), (padded.shape[1], padded.shape[0]),
                    interpolation=cv2.INTER_LINEAR)
    return up[:rows, :cols].astype(float)


def perceive_ground(left: Frame, right: Frame, tubes: list[TubeFootprint] = (), *,
                    rover: list[SelfBox] = (), rover_plane: tuple[float, float, float]
                    | None = None, bounds: MapBounds = MapBounds()) -> ElevationMap:
    """The elevation map of a rectified NavCam pair, leaving the given tubes and the
    rover's own body out; the ground under the rover on ``rover_plane`` (its wheels')."""
    exclude = self_mask(left.camera, list(rover)) if rover else None
    disp = disparity(left, right)
    if rover:
        # A left pixel matched onto the rover in the right image is the rover too (the
        # matcher fattens near objects into the background beside them).
        right_self = self_mask(right.camera, list(rover))
        v, u = np.nonzero(np.isfinite(disp))
        ur = np.round(u - disp[v, u]).astype(int)
        on_rover = right_self[v, np.clip(ur, 0, right.camera.width - 1)]
        exclude[v[on_rover], u[on_rover]] = True
    b = baseline_m(left.camera, right.camera)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (left.camera.K[0, 0] * b / disp).astype(np.float32)
    if rover:
        # A pixel measured on the rover's body (grown for the matcher's fattening) is the
        # rover: it hides what lies behind it as the boxes' own pixels do.
        exclude |= _on_boxes(left.camera, depth, list(rover), ON_SELF_M)
    if exclude is not None:
        # Rays that end on the rover's own body tell nothing of what lies beyond it.
        depth[exclude] = np.nan
    emap = elevation_map(stereo_points(left, right, disp, exclude=exclude), bounds=bounds,
                         tubes=list(tubes), view=RangeView(left.camera, depth),
                         island_cells=ISLAND_CELLS)
    return emap.on_ground(_under_boxes(emap, list(rover)), rover_plane)


ON_SELF_M = 0.03
"""A pixel whose measured point lies this close to one of the rover's own boxes (in
each box's frame, per axis) is on the rover."""


def _on_boxes(camera: CameraModel, depth: np.ndarray, boxes: list[SelfBox], grow_m: float
              ) -> np.ndarray:
    """(H, W) bool: pixels whose measured point (``depth`` along the optical axis, NaN
    where nothing was matched) lies inside one of ``boxes`` grown by ``grow_m``."""
    out = np.zeros(depth.shape, bool)
    if not boxes:
        return out
    # Most points lie far from the rover. Only those inside the boxes' world-aligned
    # bounds (a little wider than any grown box) are tested box by box, and only pixels
    # whose camera-frame point lies inside those bounds' camera-frame box (1 mm wider)
    # are back-projected into the world at all.
    centres = np.array([b.centre_world for b in boxes])
    reach = np.array([np.abs(np.asarray(b.R_world_box)) @ (np.asarray(b.half_m) + grow_m)
                      for b in boxes]) + 1e-6
    lo, hi = (centres - reach).min(axis=0), (centres + reach).max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    in_cam = transform_points(camera.T_cam_world, corners)
    c_lo, c_hi = in_cam.min(axis=0) - 1e-3, in_cam.max(axis=0) + 1e-3
    with np.errstate(invalid="ignore"):
        v, u = np.nonzero((depth >= c_lo[2]) & (depth <= c_hi[2]))
    p_cam = _back_project(camera, u, v, depth[v, u].astype(float))
    seen = np.flatnonzero(_all3((p_cam >= c_lo) & (p_cam <= c_hi)))
    v, u, p = v[seen], u[seen], transform_points(camera.T_world_cam, p_cam[seen])
    near = np.flatnonzero(_all3((p >= lo) & (p <= hi)))
    q = p[near]
    inside = np.zeros(len(q), bool)
    for b, c, r in zip(boxes, centres, reach, strict=True):
        cand = np.flatnonzero(_all3((q >= c - r) & (q <= c + r)))
        local = (q[cand] - b.centre_world) @ np.asarray(b.R_world_box)
        inside[cand[_all3(np.abs(local) <= np.asarray(b.half_m) + grow_m)]] = True
    out[v[near[inside]], u[near[inside]]] = True
    return out


def _all3(m: np.ndarray) -> np.ndarray:
    """(N,) rows of an (N, 3) bool array that are all true (``m.all(axis=1)`` is several
    times slower on rows this short)."""
    return m[:, 0] & m[:, 1] & m[:, 2]


ROVER_FOOT_M = 0.10
"""Cells this close to the rover's own body are the ground it stands on (its body hides
them from the NavCams)."""


def _under_boxes(emap: ElevationMap, boxes: list[SelfBox], margin_m: float = ROVER_FOOT_M
                 ) -> np.ndarray:
    """Cells whose centre lies under one of the boxes grown by ``margin_m`` (from above)."""
    X, Y = emap.cell_centres()
    out = np.zeros(emap.shape, bool)
    for b in boxes:
        R = np.asarray(b.R_world_box)
        # The box's half extent along world x and y.
        hx, hy = (np.abs(R[:2, :]) @ np.asarray(b.half_m)) + margin_m
        c = b.centre_world
        body = (np.abs(X - c[0]) <= hx - margin_m) & (np.abs(Y - c[1]) <= hy - margin_m)
        foot = (np.abs(X - c[0]) <= hx) & (np.abs(Y - c[1]) <= hy)
        # Under the body: whatever was seen is the rover; around it, what was not seen.
        out |= body | (foot & ~emap.observed)
    return out
