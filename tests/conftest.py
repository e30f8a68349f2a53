"""Shared fixtures: worlds are built once per session and reused (a build costs ~2 s)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import functools

import pytest

import sim


@functools.lru_cache(maxsize=32)
def cached_world(scenario: str, seed: int) -> sim.World:
    """A built world shared between tests; tests must leave it in its stow state."""
    return sim.build_scene(sim.load_scenario(scenario), seed)


@pytest.fixture(scope="session")
def renderer():
    with sim.Renderer(max_width=1280, max_height=960) as r:
        yield r


@pytest.fixture
def world_factory():
    """Returns ``make(scenario, seed)``; the world is reset to ``stow`` after the test."""
    used = []

    def make(scenario: str, seed: int) -> sim.World:
        w = cached_world(scenario, seed)
        w.reset("stow")
        used.append(w)
        return w

    yield make
    for w in used:
        w.reset("stow")
