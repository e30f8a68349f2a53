"""fetchbench's tasks: episodes, grasping, metrics, recordings and the ``fetchbench`` CLI.

Imports point down: ``fetch_tasks`` -> ``perception`` -> ``sim``. Importing this
package registers the gymnasium environments ``fetchbench/TubeFetch-v1`` (the planner
on the perceived ground: for estimators under test) and ``fetchbench/TubeFetch-v0`` (the
earlier task, on the exact ground).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium  # noqa: E402

if "fetchbench/TubeFetch-v0" not in gymnasium.registry:
    gymnasium.register(id="fetchbench/TubeFetch-v0", entry_point="fetch_tasks.env:TubeFetchEnv")
    gymnasium.register(id="fetchbench/TubeFetch-v1", entry_point="fetch_tasks.env:TubeFetchEnv",
                       kwargs={"ground": "perceived"})
