"""What episodes reuse, owned by whoever runs them: the renderer, the loaded estimators
and the last world built.

An :class:`EpisodeResources` is made by its user and closed by it, as Gymnasium's
``MujocoEnv`` owns its renderer: the runner makes one per worker process (and one for a
run in-process), :func:`fetch_tasks.episode.run_episode` makes and closes its own when
given none. Nothing here is kept at module level.

- The renderer is made at the first frame asked for (an oracle episode on the exact
  ground never opens a GL context), sized for the scenario's cameras
  (:meth:`sim.render.Renderer.for_scenario`), and made again, larger, for a world whose
  cameras do not fit.
- An estimator is loaded once per configuration (the weights load once per process),
  and a plug-in once per ``--estimator`` spec (:mod:`fetch_tasks.plugins`).
- :meth:`EpisodeResources.world` keeps the last world it built, for runs that play one
  scene many times (``fetchbench tolerance``: every cell of a seed): the same scenario and
  seed again get it back reset, which behaves exactly like a freshly built one.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from fetch_tasks.plugins import load_estimator
from perception.estimate import Observation, TubeEstimator
from sim.render import Renderer
from sim.rover import ARM_JOINTS, FINGER_JOINTS
from sim.scenario import Scenario
from sim.scene import World, build_scene

if TYPE_CHECKING:
    from perception.two_stage import TwoStageConfig, TwoStageEstimator


def networks_on_every_cpu() -> None:
    """PyTorch on one thread per CPU in every process that plays learned episodes (this
    one, a local pool worker, a Ray worker), so that the networks' sums, and with them the
    records, do not depend on which process plays an episode: a pool worker sets
    ``OMP_NUM_THREADS=1`` and Ray sets it for its workers, and a torch imported after that
    would start on one thread. (One thread everywhere would be the better pin; it changes
    every learned record, so it waits for a round that re-measures them.)"""
    import torch

    torch.set_num_threads(os.cpu_count() or 1)


class EpisodeResources:
    """The renderer, the estimators and the last world a run of episodes shares;
    :meth:`close` frees them.

    Usage::

        with EpisodeResources() as resources:
            for seed in seeds:
                run_episode(scenario, seed, config, resources=resources)
    """

    def __init__(self) -> None:
        self._renderer: Renderer | None = None
        self._estimators: dict[TwoStageConfig, TwoStageEstimator] = {}
        self._plugins: dict[str, TubeEstimator] = {}
        self._world: World | None = None

    def world(self, scenario: Scenario, seed: int) -> World:
        """The world of ``scenario`` and ``seed`` in its start state: the one the last call
        built if that was for the same scenario and seed (reset), else a new one, which
        replaces it (one world is kept)."""
        w = self._world
        if w is not None and w.seed == seed and w.scenario == scenario:
            w.reset("stow")
            return w
        self._world = None  # the old one is freed before the next is built
        self._world = build_scene(scenario, seed)
        return self._world

    def renderer(self, world: World) -> Renderer:
        """The renderer, bound to ``world`` (made, or made again larger, to fit its cameras)."""
        r = self._renderer
        if r is None or not r.fits(world.scenario):
            if r is not None:
                r.close()
            r = self._renderer = Renderer.for_scenario(world.scenario)
        r.bind(world)
        return r

    def observe(self, world: World, cameras: tuple[str, ...]) -> Observation:
        """The cameras' frames (RGB + camera model) and the arm's joints in the world's
        current state."""
        r = self.renderer(world)
        joints = np.array([world.data.joint(j).qpos[0] for j in (*ARM_JOINTS, *FINGER_JOINTS)])
        return Observation({c: r.frame(c) for c in cameras}, joints)

    def estimator(self, config: TwoStageConfig) -> TwoStageEstimator:
        """The two-stage estimator for ``config``, loaded at the first call for it, with
        PyTorch on one thread per CPU (:func:`networks_on_every_cpu`)."""
        if config not in self._estimators:
            # local: torch loads with it, and an oracle run never asks for one
            from perception.two_stage import TwoStageEstimator

            self._estimators[config] = TwoStageEstimator.from_config(config)
        networks_on_every_cpu()  # each episode: something else may have changed it
        return self._estimators[config]

    def plugin(self, spec: str) -> TubeEstimator:
        """The estimator ``spec`` names (:func:`fetch_tasks.plugins.load_estimator`), made
        at the first call for it."""
        if spec not in self._plugins:
            self._plugins[spec] = load_estimator(spec)
        return self._plugins[spec]

    def close(self) -> None:
        """Frees the renderer's GL context and drops the estimators (a plug-in's ``close()``
        is called if it has one); the object stays usable (a later call makes them
        again)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._estimators.clear()
        self._world = None
        plugins, self._plugins = list(self._plugins.values()), {}
        for est in plugins:
            close = getattr(est, "close", None)
            if callable(close):
                close()

    def __enter__(self) -> EpisodeResources:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
