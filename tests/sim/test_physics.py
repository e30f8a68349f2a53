"""Physics health checks on MuJoCo's own warnings, raised for real on small models."""

from __future__ import annotations

import mujoco
import pytest

from sim.errors import PhysicsError
from sim.physics import check_physics, physics_faulted, physics_warnings


def _boxes(n: int, memory: str = "1M") -> tuple[mujoco.MjModel, mujoco.MjData]:
    bodies = "".join(f"<body pos='{(i % 4) * 0.2} {(i // 4) * 0.2} 0.05'><freejoint/>"
                     "<geom type='box' size='.05 .05 .05'/></body>" for i in range(n))
    model = mujoco.MjModel.from_xml_string(
        f"<mujoco><size memory='{memory}'/><worldbody><geom type='plane' size='2 2 0.1'/>"
        f"{bodies}</worldbody></mujoco>")
    return model, mujoco.MjData(model)


@pytest.fixture(autouse=True)
def _log_elsewhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT


def test_healthy_physics_passes():
    m, d = _boxes(4)
    mujoco.mj_step(m, d, 50)
    assert physics_warnings(d) == [] and not physics_faulted(d)
    check_physics(d, "four boxes")


def test_nan_velocity_is_reported_although_mujoco_reset_the_state():
    m, d = _boxes(2)
    d.qvel[3] = float("nan")
    mujoco.mj_step(m, d)
    assert physics_faulted(d)
    with pytest.raises(PhysicsError, match=r"^two boxes: MuJoCo reported mjWARN_BADQVEL x1: "
                                           r"Nan, Inf or huge value in QVEL at DOF 3"):
        check_physics(d, "two boxes")
    mujoco.mj_resetData(m, d)  # a reset (World.reset) clears the counters
    check_physics(d, "two boxes")


def test_a_full_constraint_buffer_is_reported():
    m, d = _boxes(12, memory="64K")  # room for the contacts, not for their constraints
    mujoco.mj_step(m, d, 20)
    with pytest.raises(PhysicsError, match="mjWARN_CNSTRFULL .*Insufficient arena memory"):
        check_physics(d, "twelve boxes")


def test_a_shipped_scene_steps_a_second_without_warnings(world_factory):
    world = world_factory("nominal", 0)
    mujoco.mj_step(world.model, world.data, 500)
    check_physics(world.data, "nominal seed 0")
