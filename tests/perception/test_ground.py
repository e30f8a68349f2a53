"""The perceived elevation map: geometry on synthetic points, the pair check, the self mask."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from perception.ground import (
    ElevationMap,
    MapBounds,
    NotRectifiedError,
    RangeView,
    SelfBox,
    StereoPoints,
    TubeFootprint,
    _islands,
    _nanmedian_first_axis,
    _on_boxes,
    _ray_bound,
    _ray_bound_passed,
    baseline_m,
    elevation_map,
    self_mask,
)
from sim.camera import CameraModel, intrinsics_from_fovy
from sim.transforms import make_T

BOUNDS = MapBounds(0.5, 1.5, -0.5, 0.5)


def _plane(x, y):
    return 0.01 + 0.02 * x - 0.01 * y


def _points(rock: bool = True, tube: bool = False, seed: int = 0) -> StereoPoints:
    """A sloped plane sampled densely with 1 mm noise, a 6 cm tall box rock at (1.2, 0.2),
    and optionally a tube-sized bump at (0.9, -0.1)."""
    rng = np.random.default_rng(seed)
    n = 400_000
    x = rng.uniform(BOUNDS.x_min, BOUNDS.x_max, n)
    y = rng.uniform(BOUNDS.y_min, BOUNDS.y_max, n)
    z = _plane(x, y) + rng.normal(0, 0.001, n)
    if rock:
        on = (np.abs(x - 1.2) < 0.05) & (np.abs(y - 0.2) < 0.05)
        z[on] += 0.06
    if tube:
        on = (np.abs(x - 0.9) < 0.075) & (np.abs(y + 0.1) < 0.008)
        z[on] += 0.016
    p = np.stack([x, y, z], axis=1)
    return StereoPoints(p, np.full(n, 1.5), np.full(n, 0.001))


def test_ground_follows_the_plane_and_takes_the_rock_out():
    m = elevation_map(_points(), bounds=BOUNDS)
    X, Y = m.cell_centres()
    err = m.ground - _plane(X, Y)
    assert np.percentile(np.abs(err), 99) < 0.002
    # The rock is an obstacle in the surface, not in the ground.
    assert m.obstacle[int((0.2 + 0.5) / m.cell_m), int((1.2 - 0.5) / m.cell_m)]
    assert m.surface_at(1.2, 0.2) == pytest.approx(_plane(1.2, 0.2) + 0.06, abs=0.003)
    assert m.ground_at(1.2, 0.2) == pytest.approx(_plane(1.2, 0.2), abs=0.003)
    assert m.obstacle.sum() == pytest.approx(100, rel=0.4)  # the 10 x 10 cm rock
    assert (m.sigma > 0).all() and np.median(m.sigma) < 0.002


def test_a_spike_of_stray_matches_is_dropped_but_a_small_rock_stays():
    pts = _points(rock=False)
    x, y, z = pts.p_world.T.copy()
    # Stray matches: two cells 40 cm up (what the planner's forearm once "hit").
    spike = (np.abs(x - 1.005) < 0.005) & (np.abs(y - 0.01) < 0.01)
    z[spike] += 0.40
    # A real pebble-sized rock, 3 x 3 cm and 4 cm tall (cells 1.03-1.06, 0.20-0.23).
    pebble = (np.abs(x - 1.045) < 0.015) & (np.abs(y - 0.215) < 0.015)
    z[pebble] += 0.04
    m = elevation_map(StereoPoints(np.stack([x, y, z], 1), pts.range_m, pts.sigma_z_m),
                      bounds=BOUNDS)
    assert m.surface_at(1.005, 0.01) == pytest.approx(_plane(1.005, 0.01), abs=0.003)
    assert not m.obstacle[int((0.01 + 0.5) / m.cell_m), int((1.005 - 0.5) / m.cell_m)]
    assert m.surface_at(1.045, 0.215) == pytest.approx(_plane(1.045, 0.215) + 0.04, abs=0.004)
    assert m.obstacle[int((0.215 + 0.5) / m.cell_m), int((1.045 - 0.5) / m.cell_m)]


def test_a_patch_cut_off_from_the_seen_ground_fills_no_ground_around_it():
    """Nominal 100096 (dev): nine cells of stray matches 0.8 m up, in a stretch the
    rover's deck hides from the mast, filled the ground there at 0.8 m, and the arm's
    home pose stood "under" it. A patch that touches no other seen cell is no ground."""
    pts = _points(rock=False)
    x, y, z = pts.p_world.T.copy()
    hidden = (np.abs(x - 0.8) < 0.15) & (np.abs(y + 0.2) < 0.15)  # 30 x 30 cm unseen
    keep = ~hidden | ((np.abs(x - 0.805) < 0.015) & (np.abs(y + 0.205) < 0.015))
    z[keep & hidden] = 0.8  # the 3 x 3 cells in the middle, floating
    p = np.stack([x, y, z], 1)[keep]
    pts = StereoPoints(p, pts.range_m[keep], pts.sigma_z_m[keep])
    patch = elevation_map(pts, bounds=BOUNDS)
    assert patch.ground_at(0.8, -0.2) > 0.5  # what the map did before
    m = elevation_map(pts, bounds=BOUNDS, island_cells=400)
    assert m.ground_at(0.8, -0.2) == pytest.approx(_plane(0.8, -0.2), abs=0.005)
    assert m.ground_at(0.7, -0.1) == pytest.approx(_plane(0.7, -0.1), abs=0.005)
    assert not m.observed[int((-0.205 + 0.5) / m.cell_m), int((0.805 - 0.5) / m.cell_m)]
    # The seen ground around the hole is untouched.
    assert (m.observed == patch.observed & ~(patch.surface > 0.5)).all()
    # A map that saw only a small patch keeps it (it is all the ground there is).
    alone = elevation_map(StereoPoints(p[hidden[keep]], pts.range_m[hidden[keep]],
                                       pts.sigma_z_m[hidden[keep]]),
                          bounds=BOUNDS, island_cells=400)
    assert alone.observed.sum() == 9
    assert _islands(np.pad(np.ones((3, 3), bool), 2), 400).sum() == 0


def test_a_tube_footprint_is_cut_out_and_refilled_from_the_ground():
    pts = _points(rock=False, tube=True)
    bump = elevation_map(pts, bounds=BOUNDS)
    assert bump.surface_at(0.9, -0.1) > _plane(0.9, -0.1) + 0.01
    fp = TubeFootprint(np.array([0.9, -0.1, 0.02]), np.array([1.0, 0.0, 0.0]), 0.075, 0.008)
    for m in (elevation_map(pts, bounds=BOUNDS, tubes=[fp]), bump.without([fp])):
        assert m.surface_at(0.9, -0.1) == pytest.approx(_plane(0.9, -0.1), abs=0.002)
        assert m.excluded.any() and not m.obstacle.any()


def _wall_view() -> tuple[RangeView, np.ndarray]:
    """A camera 1 m up looking along +x, tilted down; the ground is z = 0 with a thin
    10 cm tall wall across x = 1.0. The ray grazing its top, from (0, 1) over (1.0, 0.1),
    is 5.5 cm up at x = 1.05, 8.2 cm at 1.02, and meets the ground at 1.111. Returns the
    view and the (H, W) pixels on the wall."""
    tilt = np.radians(35)
    R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    cam = CameraModel("navcam_left", intrinsics_from_fovy(50.0, 320, 240),
                      make_T(R @ Rx.T, np.array([0.0, 0.0, 1.0])), 320, 240)
    v, u = np.mgrid[0:240, 0:320]
    rays = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1],
                     np.ones_like(u, float)], -1) @ cam.T_world_cam[:3, :3].T
    t_ground = -1.0 / rays[..., 2]
    t_wall = (1.0 - 0.0) / rays[..., 0]
    z_wall = 1.0 + rays[..., 2] * t_wall
    hits_wall = (z_wall >= 0.0) & (z_wall <= 0.1)
    on_wall = hits_wall & (t_wall > 0)
    t = np.where(on_wall, t_wall, t_ground)  # depth along z_cam = t
    return RangeView(cam, t.astype(np.float32)), on_wall


def test_unseen_cells_are_bounded_by_the_rays_that_passed_over_them():
    view, _ = _wall_view()
    x = np.array([1.05, 1.02, 1.30])
    bound = _ray_bound(view, x, np.zeros(3), np.zeros(3))
    assert bound[0] == pytest.approx(0.055, abs=0.012)  # in the shadow: under the ray
    assert bound[1] == pytest.approx(0.082, abs=0.012)
    assert bound[2] == pytest.approx(0.0, abs=0.011)  # seen ground: nothing above it


def test_cells_the_rovers_own_body_hides_take_the_ground_around():
    # The same wall, but it is the rover's own body, whose pixels perceive_ground leaves
    # unmeasured: what lies behind it is not known, so it is no obstacle. The rays that
    # pass over the rover's deck made a ramp of false obstacles beside it.
    view, on_wall = _wall_view()
    view = RangeView(view.camera, np.where(on_wall, np.nan, view.depth_m).astype(np.float32))
    x = np.array([1.05, 1.02, 1.30])
    assert _ray_bound(view, x, np.zeros(3), np.zeros(3)) == pytest.approx(0.0, abs=0.011)


def test_points_measured_on_the_rovers_boxes_are_the_rover():
    view, on_wall = _wall_view()
    # The wall as a box of the rover's, 2 cm thick, 4 m wide: its measured pixels are on
    # it; the ground's are not, but for the 1 cm strip at its foot inside the box and,
    # grown, a few centimetres more.
    wall = SelfBox(np.array([1.0, 0.0, 0.05]), np.eye(3), np.array([0.01, 2.0, 0.05]))
    on = _on_boxes(view.camera, view.depth_m, [wall], 0.0)
    assert on[on_wall].mean() > 0.99
    assert on[~on_wall].mean() < 0.01
    grown = _on_boxes(view.camera, view.depth_m, [wall], 0.03)
    assert on[~on_wall].mean() < grown[~on_wall].mean() < 0.05


def _cam(name: str, T_world_cam: np.ndarray) -> CameraModel:
    return CameraModel(name, intrinsics_from_fovy(45.0, 640, 480), T_world_cam, 640, 480)


def _looking_forward(x: float, y: float, z: float) -> np.ndarray:
    R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # OpenCV axes: z = world +x
    return make_T(R, np.array([x, y, z]))


def test_the_pair_must_be_rectified():
    left = _cam("navcam_left", _looking_forward(0, 0.1, 1.0))
    right = _cam("navcam_right", _looking_forward(0, -0.1, 1.0))
    assert baseline_m(left, right) == pytest.approx(0.2)
    with pytest.raises(NotRectifiedError,
                       match="navcam_right and navcam_left are not a rectified pair"):
        baseline_m(right, left)  # swapped: the right camera at -x
    T = _looking_forward(0, -0.1, 1.0)
    T[:3, :3] = T[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(0.05), -np.sin(0.05)],
                                      [0, np.sin(0.05), np.cos(0.05)]])
    with pytest.raises(NotRectifiedError):
        baseline_m(left, _cam("navcam_right", T))


def test_self_mask_covers_the_rover_body_but_not_the_camera_housing():
    cam = _cam("navcam_left", _looking_forward(0, 0, 1.0))
    body = SelfBox(np.array([1.0, 0.0, 0.8]), np.eye(3), np.array([0.1, 0.1, 0.1]))
    housing = SelfBox(np.array([0.0, 0.0, 1.0]), np.eye(3), np.array([0.05, 0.2, 0.05]))
    mask = self_mask(cam, [body, housing], grow_px=0)
    uv, _ = cam.project(np.array([[1.0, 0.0, 0.8], [1.0, 0.3, 0.9]]))
    assert mask[int(uv[0, 1]), int(uv[0, 0])]
    assert not mask[int(uv[1, 1]), int(uv[1, 0])]
    assert 0.02 < mask.mean() < 0.5
    # A box reaching behind the camera (the rover deck) is clipped, not skipped.
    deck = SelfBox(np.array([0.3, 0.0, 0.7]), np.eye(3), np.array([0.6, 0.4, 0.05]))
    assert self_mask(cam, [deck], grow_px=0)[-1].any()


def test_a_local_map_refines_the_cells_it_saw_where_the_grids_overlap():
    big = elevation_map(_points(rock=False), bounds=BOUNDS)
    pts = _points(rock=False, seed=1)
    lifted = StereoPoints(pts.p_world + [0, 0, 0.05], pts.range_m, pts.sigma_z_m)
    # A local map hanging over the big one's corner (x 1.3..1.7, y -0.7..-0.3).
    local = elevation_map(lifted, bounds=MapBounds(1.3, 1.7, -0.7, -0.3))
    m = big.refined(local)
    assert m.ground_at(1.4, -0.4) == pytest.approx(_plane(1.4, -0.4) + 0.05, abs=0.003)
    assert m.ground_at(0.8, 0.2) == pytest.approx(_plane(0.8, 0.2), abs=0.003)
    assert m.shape == big.shape
    assert big.refined(elevation_map(lifted, bounds=MapBounds(3.0, 3.2, 0.0, 0.2))) is big


def _overhead_view(x: float, y: float, height_m: float, hole, stray_px=None
                   ) -> tuple[RangeView, np.ndarray]:
    """A camera ``height_m`` over the plane at (x, y) looking straight down, and the depth
    it measured of the plane: NaN where its rays land in the rectangle ``hole`` (x0, x1,
    y0, y1: a stretch the matcher left empty); ``stray_px`` (v0, v1, u0, u1): pixels
    matched 15 cm over the plane there (a mismatch). Also the (H, W) ground hits."""
    R = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)  # x, y, optical axis
    c = np.array([x, y, _plane(x, y) + height_m])
    cam = CameraModel("wrist", intrinsics_from_fovy(60.0, 320, 240), make_T(R, c), 320, 240)
    v, u = np.mgrid[0:240, 0:320]
    rays = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1],
                     np.ones_like(u, float)], -1) @ R.T
    t = (0.01 + 0.02 * c[0] - 0.01 * c[1] - c[2]) / (rays[..., 2] - 0.02 * rays[..., 0]
                                                      + 0.01 * rays[..., 1])
    hx, hy = c[0] + t * rays[..., 0], c[1] + t * rays[..., 1]
    in_hole = (hx >= hole[0]) & (hx < hole[1]) & (hy >= hole[2]) & (hy < hole[3])
    depth = np.where(in_hole, np.nan, t)
    if stray_px is not None:
        v0, v1, u0, u1 = stray_px
        depth[v0:v1, u0:u1] = t[v0:v1, u0:u1] - 0.15
    return RangeView(cam, depth.astype(np.float32)), in_hole


def _shadowed(hole) -> tuple[ElevationMap, ElevationMap]:
    """A NavCam-like map whose cells in ``hole`` went unseen, bounded 12 cm over the
    ground (a rock's shadow), and a wrist map of the same ground that did not see them
    either."""
    pts = _points(rock=False)
    p = pts.p_world
    out = (p[:, 0] >= hole[0]) & (p[:, 0] < hole[1]) & (p[:, 1] >= hole[2]) & (p[:, 1] < hole[3])
    pts = StereoPoints(p[~out], pts.range_m[~out], pts.sigma_z_m[~out])
    big = elevation_map(pts, bounds=BOUNDS)
    X, Y = big.cell_centres()
    cells = (X >= hole[0]) & (X < hole[1]) & (Y >= hole[2]) & (Y < hole[3])
    assert not big.observed[cells].any()
    big = replace(big, surface=np.where(cells, big.ground + 0.12, big.surface),
                  obstacle=big.obstacle | cells)
    return big, elevation_map(pts, bounds=MapBounds(1.0, 1.4, -0.2, 0.2))


def test_range_view_of_points_keeps_the_nearest_point_of_each_pixel():
    R = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
    cam = CameraModel("wrist", intrinsics_from_fovy(60.0, 32, 24), make_T(R, np.zeros(3)), 32, 24)
    p = np.array([[0.0, 0.0, -0.5], [0.0, 0.0, -0.3], [0.0, 0.0, 0.4]])  # the last: behind
    view = RangeView.of_points(cam, p)
    v, u = int(round(cam.K[1, 2])), int(round(cam.K[0, 2]))
    assert view.depth_m[v, u] == pytest.approx(0.3)
    assert np.isnan(view.depth_m).sum() == 32 * 24 - 1
    exclude = np.zeros((24, 32), bool)
    exclude[v, u] = True
    assert np.isnan(RangeView.of_points(cam, p, exclude).depth_m).all()


def test_the_wrist_view_bounds_the_cells_neither_map_saw():
    # A 2 x 1 cell hole both matchers left empty, in the shadow the NavCams saw behind a
    # rock: the wrist camera's rays passed over it, so it is ground, not a 12 cm rock.
    hole = (1.23, 1.25, 0.06, 0.07)
    big, local = _shadowed(hole)
    view, _ = _overhead_view(1.2, 0.0, 0.35, hole)
    x, y = 1.24, 0.065
    assert big.refined(local).surface_at(x, y) - _plane(x, y) > 0.1  # without the view
    m = big.refined(local, view)
    assert m.surface_at(x, y) - _plane(x, y) < 0.006
    X, Y = m.cell_centres()
    assert not m.obstacle[(np.abs(X - x) < 0.02) & (np.abs(Y - y) < 0.01)].any()
    assert not m.observed[(np.abs(X - x) < 0.01) & (np.abs(Y - y) < 0.005)].any()  # bounded
    # Out of the wrist camera's view, the NavCams' bound stands.
    far = (0.6, 0.62, 0.3, 0.32)
    big, local = _shadowed(far)
    assert big.refined(local, view).surface_at(0.61, 0.31) - _plane(0.61, 0.31) > 0.1


def test_a_bound_that_stray_matches_made_is_no_rock():
    hole = (1.23, 1.25, 0.06, 0.07)
    big, local = _shadowed(hole)
    clean, in_hole = _overhead_view(1.2, 0.0, 0.35, hole)
    v, u = np.nonzero(in_hole)
    # A few pixels beside the hole matched 15 cm too near: they block the rays there.
    stray = (v.min() - 6, v.min() - 1, u.min(), u.min() + 6)
    view, _ = _overhead_view(1.2, 0.0, 0.35, hole, stray_px=stray)
    bound, passed = _ray_bound_passed(view, np.array([1.235, 1.245]), np.array([0.065] * 2),
                                      np.array([_plane(1.235, 0.065), _plane(1.245, 0.065)]),
                                      step_m=0.002, margin_m=0.005)
    assert bound[0] - _plane(1.235, 0.065) > 0.02 and passed.all()  # blocked there
    m = big.refined(local, view)
    assert m.surface_at(1.24, 0.065) - _plane(1.24, 0.065) < 0.006


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_sorted_median_is_numpys_nanmedian_bit_for_bit(dtype):
    # The map's spike filter takes the median of 25 stacked windows by one sort; it must
    # give np.nanmedian's numbers exactly (odd and even counts, infinities, empty columns).
    rng = np.random.default_rng(3)
    a = rng.normal(0.0, 0.05, (25, 40, 60)).astype(dtype)
    a[rng.random(a.shape) < 0.45] = np.nan
    a[:, :5, :5] = np.nan  # no number at all
    a[3, 10, 10], a[7, 11, 11] = np.inf, -np.inf
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        expected = np.nanmedian(a, axis=0)
    got = _nanmedian_first_axis(a)
    assert got.dtype == expected.dtype
    assert np.array_equal(got, expected, equal_nan=True)
