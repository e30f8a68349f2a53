"""The rover asset on its own: compiles, named parts, gripper stroke, reach."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim import rover
from sim.tube import TubeGeometry


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(rover.ROVER_XML))


def test_robot_compiles_with_named_parts(model):
    names = {model.joint(i).name for i in range(model.njnt)}
    assert set(rover.ARM_JOINTS) | set(rover.FINGER_JOINTS) == names
    assert {model.camera(i).name for i in range(model.ncam)} == set(rover.CAMERAS)
    assert model.site(rover.TCP_SITE).id >= 0
    assert model.nu == 8  # position actuators, one per joint
    assert (model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE).all()
    assert {model.key(i).name for i in range(model.nkey)} == {"home", "stow"}


def test_xml_keyframes_match_python_poses(model):
    for name in ("home", "stow"):
        np.testing.assert_allclose(model.key(name).qpos, rover.arm_qpos(name), atol=1e-9)


def test_visual_and_collision_classes(model):
    for g in range(model.ngeom):
        if model.geom_group[g] == 2:
            assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0
        elif model.geom_group[g] == 3:
            assert model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH  # primitives collide


def test_gripper_stroke_clears_the_tube_with_margin(model):
    lo, hi = model.jnt_range[model.joint("finger_left").id]
    assert lo == 0.0
    gap_open = 2 * hi
    tube = TubeGeometry()
    assert gap_open > tube.cap_diameter_m + 0.04  # 2 cm clearance each side


def test_arm_reaches_the_workspace_with_a_vertical_approach(model):
    data = mujoco.MjData(model)
    site = model.site(rover.TCP_SITE).id
    R_goal = np.stack([[-1, 0, 0], [0, 1, 0], [0, 0, -1.0]], axis=1)
    for target in ([1.0, 0.3, 0.02], [1.0, -0.3, 0.02], [1.7, 0.4, 0.02], [1.7, -0.4, 0.02],
                   [1.35, 0.0, 0.45]):
        data.qpos[:] = rover.arm_qpos("home")
        for _ in range(400):  # damped least squares on the site Jacobian
            mujoco.mj_forward(model, data)
            R = data.site_xmat[site].reshape(3, 3)
            err = np.r_[np.array(target) - data.site_xpos[site],
                        0.5 * sum(np.cross(R[:, k], R_goal[:, k]) for k in range(3))]
            jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jp, jr, site)
            J = np.r_[jp, jr][:, :6]
            data.qpos[:6] += J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err)
            data.qpos[:6] = np.clip(data.qpos[:6], model.jnt_range[:6, 0], model.jnt_range[:6, 1])
        assert np.linalg.norm(err) < 1e-4, target


@pytest.mark.parametrize(("height", "baseline", "tilt"), [(1.0, 0.2, 35.0), (2.0, 0.4, 55.0)])
def test_mast_settings_are_applied(height, baseline, tilt):
    spec = rover.load_rover_spec(
        rover.NavcamRig(height_m=height, baseline_m=baseline, tilt_deg=tilt, fovy_deg=45,
                        width=1280, height=960),
        rover.WristCam(fovy_deg=58, width=640, height=480))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    left, right = model.camera("navcam_left").id, model.camera("navcam_right").id
    assert data.cam_xpos[left][2] == pytest.approx(height)
    assert np.linalg.norm(data.cam_xpos[left] - data.cam_xpos[right]) == pytest.approx(baseline)
    forward = -data.cam_xmat[left].reshape(3, 3)[:, 2]
    assert np.degrees(np.arcsin(-forward[2])) == pytest.approx(tilt)
    np.testing.assert_allclose(data.cam_xmat[left], data.cam_xmat[right])
