"""Rendering and ground truth: K and T_world_cam agree with what MuJoCo draws."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sim
from sim.camera import T_world_cam_from_mujoco
from sim.rover import CAMERAS
from sim.snapshot import ARM_POSE_FOR_CAMERA
from sim.truth import KEYPOINT_MASK_RADIUS_PX, mask_distance, tube_views
from sim.tube import SCHEMES


def _views(world, renderer, camera):
    world.set_arm_pose(ARM_POSE_FOR_CAMERA[camera])
    renderer.bind(world)
    return tube_views(world, renderer, camera)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("camera", CAMERAS)
def test_projected_keypoints_land_on_the_tube_mask(world_factory, renderer, camera, seed):
    world = world_factory("nominal", seed)
    checked = 0
    for tv in _views(world, renderer, camera):
        if tv.visible_fraction < 0.97:  # partly out of view or behind the arm
            continue
        for scheme in SCHEMES:
            d = mask_distance(tv.mask, tv.keypoints_uv[scheme])
            # An outline corner lies on the silhouette (sim.truth.KEYPOINT_MASK_RADIUS_PX);
            # a wrong K or camera pose puts keypoints several pixels off.
            assert (d <= KEYPOINT_MASK_RADIUS_PX).all(), (scheme, d)
            assert tv.keypoints_visible[scheme].all()
            checked += 1
    if camera != "wrist":  # the wrist view at home may miss a tube near the edge
        assert checked == 2


@pytest.mark.parametrize("camera", CAMERAS)
def test_intrinsics_match_mask_centroid(world_factory, renderer, camera):
    # The tube's centre projects within a pixel or two of its mask's centroid.
    world = world_factory("nominal", 0)
    tv = _views(world, renderer, camera)[0]
    assert tv.visible_fraction > 0.97  # nominal seed 0: fully in view of all three cameras
    rows, cols = np.nonzero(tv.mask)
    centre_uv, _ = world.camera_model(camera).project(tv.T_world_tube[None, :3, 3])
    assert np.hypot(cols.mean() - centre_uv[0, 0], rows.mean() - centre_uv[0, 1]) < 2.0


def test_camera_frame_conversion_is_opencv():
    R = np.eye(3)  # MuJoCo camera looking down world -Z, image up = world +Y
    T = T_world_cam_from_mujoco(np.zeros(3), R.ravel())
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1])  # optical axis
    np.testing.assert_allclose(T[:3, 1], [0, -1, 0])  # image down
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0])  # image right


@pytest.mark.parametrize("scenario", ["nominal", "high_mast"])
def test_navcam_pair_is_rectified(world_factory, scenario):
    world = world_factory(scenario, 0)
    left, right = world.camera_model("navcam_left"), world.camera_model("navcam_right")
    np.testing.assert_allclose(left.K, right.K)
    np.testing.assert_allclose(left.T_world_cam[:3, :3], right.T_world_cam[:3, :3], atol=1e-12)
    baseline = (left.T_cam_world @ np.r_[right.centre_world, 1.0])[:3]
    expected = world.params.navcam.baseline_m
    np.testing.assert_allclose(baseline, [expected, 0, 0], atol=1e-9)  # right = +x of left
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(1.0, 2.0, 50), rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.05, 0.1, 50)]
    p = np.r_[p, [world.tube_pose(0)[:3, 3]]]
    uv_l, _ = left.project(p)
    uv_r, _ = right.project(p)
    assert np.abs(uv_l[:, 1] - uv_r[:, 1]).max() < 0.5
    assert (uv_l[:, 0] - uv_r[:, 0] > 0).all()  # positive disparity


def test_rendered_stereo_rows_agree(world_factory, renderer):
    world = world_factory("nominal", 1)
    rows = []
    for cam in ("navcam_left", "navcam_right"):
        tv = _views(world, renderer, cam)[0]
        rows.append(np.nonzero(tv.mask)[0].mean())
    assert abs(rows[0] - rows[1]) < 1.0


def test_navcam_presets_are_applied(world_factory):
    for scenario, height, baseline in (("nominal", 1.0, 0.2), ("high_mast", 2.0, 0.4)):
        world = world_factory(scenario, 0)
        left = world.camera_model("navcam_left")
        right = world.camera_model("navcam_right")
        assert left.centre_world[2] == pytest.approx(height)
        assert np.linalg.norm(left.centre_world - right.centre_world) == pytest.approx(baseline)
        assert (left.width, left.height) == (1280, 960)
    assert world.camera_model("wrist").width == 640


def test_depth_is_metric_along_the_optical_axis(world_factory, renderer):
    world = world_factory("nominal", 0)
    renderer.bind(world)
    cam = world.camera_model("navcam_left")
    depth = renderer.depth("navcam_left")
    assert depth.dtype == np.float32 and depth.shape == (960, 1280)
    # Cast rays through a grid of pixels and compare with MuJoCo's own ray caster.
    geomgroup = np.array([0, 0, 1, 0, 0, 0], np.uint8)  # visuals only (as drawn)
    Kinv = np.linalg.inv(cam.K)
    head = world.model.body("navcam_head").id  # skip the lens the camera sits in
    errs = []
    for v in range(100, 960, 150):
        for u in range(100, 1280, 200):
            d_cam = Kinv @ np.array([u, v, 1.0])
            d_world = cam.T_world_cam[:3, :3] @ d_cam
            gid = np.zeros(1, np.int32)
            dist = mujoco.mj_ray(world.model, world.data, cam.centre_world, d_world, geomgroup, 1,
                                 head, gid)
            if dist > 0:
                errs.append(abs(dist * d_cam[2] - depth[v, u]))
    assert len(errs) > 10
    assert np.median(errs) < 0.001


def test_matches_bare_mujoco_renderer(world_factory, renderer):
    world = world_factory("nominal", 0)
    renderer.bind(world)
    with mujoco.Renderer(world.model, 960, 1280) as bare:
        bare.update_scene(world.data, "navcam_left")
        rgb = bare.render()
        bare.enable_depth_rendering()
        depth = bare.render()
        bare.enable_segmentation_rendering()
        seg = bare.render()
    ours = renderer.rgb("navcam_left")
    assert ours.dtype == np.uint8 and ours.shape == (960, 1280, 3)
    assert np.abs(ours.astype(int) - rgb.astype(int)).mean() < 0.5
    np.testing.assert_allclose(renderer.depth("navcam_left"), depth, rtol=1e-5)
    expected = np.where(seg[..., 0] >= 0, world.geom_labels[seg[..., 0]], sim.LABEL_SKY)
    np.testing.assert_array_equal(renderer.segmentation("navcam_left"), expected)


def test_segmentation_labels_and_visible_fraction(world_factory, renderer):
    nominal = world_factory("nominal", 0)
    renderer.bind(nominal)
    labels = renderer.segmentation("navcam_left")
    assert labels.dtype == np.int32
    present = set(np.unique(labels))
    assert {sim.LABEL_TERRAIN, sim.LABEL_ROVER, nominal.tubes[0].label} <= present
    tv = _views(nominal, renderer, "navcam_left")[0]
    assert tv.visible_fraction > 0.97
    x0, y0, x1, y1 = tv.bbox_xyxy
    assert 20 <= x1 - x0 <= 300 or 20 <= y1 - y0 <= 300  # tens of pixels at 2 m
    occluded = world_factory("occluded", 0)
    tvo = [_views(occluded, renderer, c)[0] for c in ("navcam_left", "navcam_right")]
    target = occluded.tubes[0].occlusion_target
    assert min(t.visible_fraction for t in tvo) < 0.95
    assert np.mean([t.visible_fraction for t in tvo]) == pytest.approx(1 - target, abs=0.3)


def test_same_seed_same_images(renderer):
    scenario = sim.load_scenario("dusty")
    images = []
    for _ in range(2):
        w = sim.build_scene(scenario, 5)
        renderer.bind(w)
        images.append((renderer.rgb("navcam_left"), renderer.segmentation("wrist")))
    np.testing.assert_array_equal(images[0][0], images[1][0])
    np.testing.assert_array_equal(images[0][1], images[1][1])
    other = sim.build_scene(scenario, 6)
    renderer.bind(other)
    assert not np.array_equal(renderer.rgb("navcam_left"), images[0][0])


def test_a_world_makes_its_ground_textures_when_first_drawn(renderer):
    """A build leaves the regolith textures black (physics never reads them); binding a
    renderer writes the images in, the same bytes the patches hold, and the render shows
    them."""
    from fetch_tasks.episode import EstimatorConfig, run_episode

    world = sim.build_scene(sim.load_scenario("nominal"), 5)
    patches = world.terrain.textures
    assert len(patches) == 2 and not any(p.is_made for p in patches)

    def texture_bytes(k: int) -> np.ndarray:
        tid = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_TEXTURE, f"regolith_{k}")
        adr, (h, w) = int(world.model.tex_adr[tid]), patches[k].size_px
        return world.model.tex_data[adr:adr + h * w * 3]

    assert not texture_bytes(0).any()
    # An oracle episode on the exact ground draws nothing, so it never makes them.
    run_episode(world.scenario, world.seed, EstimatorConfig("oracle"), world=world)
    assert not any(p.is_made for p in patches) and not texture_bytes(1).any()
    renderer.bind(world)
    for k, patch in enumerate(patches):
        assert patch.is_made and patch.image.shape == (*patch.size_px, 3)
        np.testing.assert_array_equal(texture_bytes(k), patch.image.reshape(-1))
    assert renderer.rgb("navcam_left").std() > 10  # the ground is not black
