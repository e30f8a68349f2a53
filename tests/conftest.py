"""Shared fixtures: worlds are built once per session and reused (a build costs ~2 s).

The ``renderer`` marker: a test that renders (in this process or in one it starts) is
marked ``renderer``; those that take the ``renderer`` fixture are marked here. Every
other test runs as on a machine without a renderer (``MUJOCO_GL=disabled``: MuJoCo loads
no OpenGL and fetchbench's renderer refuses to start), so a test that renders without the
mark fails in the default run, and ``-m "not slow and not renderer"`` is what a machine
without EGL or OSMesa can run.
"""

from __future__ import annotations

import functools

import pytest

import sim  # first: sets MUJOCO_GL before anything imports mujoco
from sim.scenario import EARTH_GRAVITY_M_S2, MARS_GRAVITY_M_S2


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "renderer" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.renderer)


@pytest.fixture(autouse=True)
def _no_renderer_unless_marked(request, monkeypatch):
    """``MUJOCO_GL=disabled`` for a test not marked ``renderer`` (its subprocesses and
    worker processes inherit it)."""
    if request.node.get_closest_marker("renderer") is None:
        monkeypatch.setenv("MUJOCO_GL", "disabled")


@functools.lru_cache(maxsize=32)
def cached_world(scenario: str, seed: int, gravity_m_s2: float | None = None) -> sim.World:
    """A built world shared between tests; tests must leave it in its stow state.

    ``gravity_m_s2`` overrides the scenario's (the scenes' draws stay the same)."""
    sc = sim.load_scenario(scenario)
    if gravity_m_s2 is not None:
        from sim.scenario import override

        sc = override(sc, {"physics.gravity_m_s2": gravity_m_s2})
    return sim.build_scene(sc, seed)


def wrist_pair_over_tube(world: sim.World, arm, frame, height_m: float = 0.40):
    """The ground look's pair over tube 0: the arm's tool ``height_m`` above the tube, a
    wrist frame, then one ``WRIST_BASELINE_M`` to the camera's right (the arm set there
    by IK, not driven). ``frame(world)`` renders the wrist camera; ``arm`` is a
    :class:`fetch_tasks.arm.Arm` of ``world``. The arm is left at the second pose."""
    from fetch_tasks.ground import WRIST_BASELINE_M

    tube = world.tube_pose(0)
    T = arm.tcp_pose(arm.home)
    T[:3, 3] = tube[:3, 3] + [0.0, 0.0, height_m]
    q = arm.ik(T).q
    world.set_arm_q(q)
    first = frame(world)
    T2 = arm.tcp_pose(q)
    T2[:3, 3] += WRIST_BASELINE_M * first.camera.T_world_cam[:3, 0]
    world.set_arm_q(arm.ik(T2, q).q)
    return first, frame(world)


@pytest.fixture(params=[MARS_GRAVITY_M_S2, EARTH_GRAVITY_M_S2], ids=["mars", "earth"])
def gravity(request) -> float:
    """A test that takes ``gravity`` runs at both gravities the scenarios use (Mars, the
    default, and Earth, the JPL Mars Yard's)."""
    return request.param


@pytest.fixture(scope="session")
def renderer():
    with sim.Renderer(max_width=1280, max_height=960) as r:
        yield r


@pytest.fixture
def world_factory():
    """Returns ``make(scenario, seed, gravity_m_s2=None)``; the world is reset to ``stow``
    after the test."""
    used = []

    def make(scenario: str, seed: int, gravity_m_s2: float | None = None) -> sim.World:
        w = cached_world(scenario, seed, gravity_m_s2)
        w.reset("stow")
        used.append(w)
        return w

    yield make
    for w in used:
        w.reset("stow")
