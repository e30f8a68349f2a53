"""Physics health: MuJoCo's warnings and non-finite state, as one exception.

MuJoCo does not stop on trouble. On a NaN, inf or huge position, velocity or
acceleration it prints a warning once, *resets* ``mjData`` to the model's
``qpos0`` and carries on; on a full contact or constraint buffer it drops
contacts. Either way the rest of the episode means nothing, so code that steps
the physics calls :func:`check_physics` and turns any of them into
:class:`~sim.errors.PhysicsError`. Counters live in ``data.warning`` and are
cleared by ``mj_resetData*`` (so by :meth:`sim.World.reset`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim.errors import PhysicsError

_WARNINGS = {int(v): name for name, v in mujoco.mjtWarning.__members__.items()
             if name != "mjNWARNING"}


def physics_warnings(data: mujoco.MjData) -> list[str]:
    """MuJoCo's sentence for every warning counted in ``data`` (empty when healthy)."""
    numbers = data.warning.number
    out = []
    for i in np.flatnonzero(numbers):
        text = mujoco.mju_warningText(int(i), int(data.warning[int(i)].lastinfo))
        name = _WARNINGS.get(int(i), str(i))
        out.append(f"{name} x{int(numbers[i])}: {text.strip()}")
    return out


def check_physics(data: mujoco.MjData, context: str) -> None:
    """Raises :class:`PhysicsError` if MuJoCo warned or the state is not finite.

    Args:
        data: the simulation state to check.
        context: what was being simulated, for the message (e.g. "the pickup").
    """
    problems = physics_warnings(data)
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        problems.append("the state (qpos/qvel) holds NaN or inf")
    if problems:
        raise PhysicsError(f"{context}: MuJoCo reported {'; '.join(problems)}; the physics "
                           "of this episode cannot be trusted")


def physics_faulted(data: mujoco.MjData) -> bool:
    """Cheap per-step test: any warning counted since the last reset."""
    return bool(data.warning.number.any())


__all__ = ["check_physics", "physics_faulted", "physics_warnings"]
