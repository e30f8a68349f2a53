"""fetchbench's tasks: episodes, grasping, metrics, recordings and the ``fetchbench`` CLI.

Imports point down: ``fetch_tasks`` -> ``perception`` -> ``sim``. Importing this
package registers the gymnasium environments ``fetchbench/TubeFetch-v2`` (the planner
on the perceived ground, a look's observation with the wrist pair: for estimators under
test), ``-v1`` (the same without ``wrist_side``) and ``fetchbench/TubeFetch-v0`` (the
earlier task, on the exact ground).

``sim`` is imported first: it chooses MuJoCo's off-screen backend (``MUJOCO_GL``, the
one place that does) before any module here imports ``mujoco``, in this process and in
every worker process that imports a module of this package.

Layout, by concept (a module imports only those listed above it)::

    metrics.py       pose errors against the truth, Wilson intervals
    records.py       Outcome: an episode's record (a results.jsonl line), its perception log
    ground.py        what the planner knows of the ground: exact, or perceived
    arm.py           IK, trajectories, execution with contact checks
    grasp.py, oracle.py
                     grasp planning; the oracle estimator
    pickup.py        one grasp attempt on the physics, and its judgement
    env.py           TubeFetch-v0/v1/v2: the episode as a gymnasium environment
    plugins.py       estimators users bring: found by name or ``module:function``, checked
    resources.py     EpisodeResources: the renderer and loaded estimators episodes share
    recording.py     rerun recordings of episodes (meshes from sim.meshes)
    closed_loop.py   the agents: an estimator in the loop (looks, settling), the oracle
    episode.py       one episode: the env over a world, played by an agent -> Outcome
    ray_backend.py   episodes as Ray tasks (the runner passes its episode function in)
    runner.py        many episodes in worker processes; results, resume, summaries
    tolerance.py, plots.py, views.py
                     the tolerance map, a run's figures, data-set views
    compare.py       a leaderboard of finished runs on the seeds they share
    sweep.py         condition sweeps: scenario keys over values, every combination
    cli/             the ``fetchbench`` command line, one module per command
"""

import gymnasium

import sim  # noqa: F401 (first of the project: sets MUJOCO_GL before mujoco is imported)

if "fetchbench/TubeFetch-v0" not in gymnasium.registry:
    gymnasium.register(id="fetchbench/TubeFetch-v0", entry_point="fetch_tasks.env:TubeFetchEnv")
    gymnasium.register(id="fetchbench/TubeFetch-v1", entry_point="fetch_tasks.env:TubeFetchEnv",
                       kwargs={"ground": "perceived"})
    gymnasium.register(id="fetchbench/TubeFetch-v2", entry_point="fetch_tasks.env:TubeFetchEnv",
                       kwargs={"ground": "perceived", "wrist_pair": True})
