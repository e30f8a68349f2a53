"""fetchbench's simulated world: scenario files, the MuJoCo Mars scene, rendering and truth.

``import sim`` selects MuJoCo's EGL backend for off-screen rendering unless
``MUJOCO_GL`` is already set; it must happen before ``mujoco`` is imported.
A backend MuJoCo cannot load (an unknown ``MUJOCO_GL``, ``osmesa`` without
libOSMesa) makes ``import mujoco`` itself raise; ``import sim`` then imports
MuJoCo without one, so physics, scenario files and ``--help`` still work and
:class:`Renderer` explains the problem when something is to be drawn.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")


def _import_mujoco() -> None:
    try:
        import mujoco  # noqa: F401
    except (RuntimeError, AttributeError, OSError):
        requested = os.environ["MUJOCO_GL"]
        os.environ["MUJOCO_GL"] = "disable"
        try:
            import mujoco  # noqa: F401, F811
        finally:
            os.environ["MUJOCO_GL"] = requested  # sim.render reports on what was asked for


_import_mujoco()

from sim.camera import CameraModel, T_world_cam_from_mujoco, intrinsics_from_fovy  # noqa: E402
from sim.errors import (  # noqa: E402
    FetchbenchError,
    PhysicsError,
    RenderError,
    ScenarioError,
    SceneBuildError,
)
from sim.render import Frame, Renderer  # noqa: E402
from sim.scenario import (  # noqa: E402
    Scenario,
    available_scenarios,
    available_suites,
    load_scenario,
    load_suite,
)
from sim.scene import (  # noqa: E402
    LABEL_ROCK,
    LABEL_ROVER,
    LABEL_SKY,
    LABEL_TERRAIN,
    LABEL_TUBE0,
    World,
    build_scene,
)
from sim.tube import SCHEMES, TubeGeometry  # noqa: E402

__all__ = [
    "LABEL_ROCK", "LABEL_ROVER", "LABEL_SKY", "LABEL_TERRAIN", "LABEL_TUBE0", "SCHEMES",
    "CameraModel", "FetchbenchError", "Frame", "PhysicsError", "RenderError", "Renderer",
    "Scenario", "ScenarioError", "SceneBuildError", "TubeGeometry", "World",
    "T_world_cam_from_mujoco", "available_scenarios", "available_suites", "build_scene",
    "intrinsics_from_fovy", "load_scenario", "load_suite",
]
