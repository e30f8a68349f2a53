"""``write_snapshot`` replaces only its own files: ``force`` never deletes anything else."""

from __future__ import annotations

import json
import os

import pytest

import sim
from sim.errors import FetchbenchError, OutDirError
from sim.snapshot import snapshot_files, write_snapshot

TINY = """base: nominal
name: tiny
terrain: {x_range_m: [-0.5, 2.5], y_range_m: [-1.0, 1.0], texture_px: 256,
          detail_texture_px: 0}
rocks: {density_per_m2: 0.5}
navcam: {width: 96, height: 72}
wrist_camera: {width: 64, height: 48}
render: {shadow_size: 256, msaa_samples: 0}
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "tiny.yaml"
    path.write_text(TINY)
    world = sim.build_scene(sim.load_scenario(path), 5)
    with sim.Renderer(max_width=96, max_height=72) as renderer:
        yield world, renderer


def test_force_replaces_an_earlier_snapshot_in_place_even_in_the_working_folder(
        tiny, tmp_path, monkeypatch):
    world, renderer = tiny
    out = tmp_path / "snap"
    write_snapshot(world, renderer, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(snapshot_files())
    with pytest.raises(OutDirError, match="not empty") as refused:
        write_snapshot(world, renderer, out)
    assert refused.value.reason == "not_empty" and refused.value.path == out.resolve()
    (out / "truth.json").write_text("old")
    inode = out.stat().st_ino
    monkeypatch.chdir(out)  # `fetchbench render --out . --force`
    files = write_snapshot(world, renderer, ".", force=True)
    assert os.getcwd() == str(out) and out.stat().st_ino == inode  # the folder itself stays
    assert sorted(p.name for p in out.iterdir()) == sorted(snapshot_files())
    assert [p.name for p in files] == sorted(snapshot_files())
    assert "tubes" in json.loads((out / "truth.json").read_text())


def test_force_refuses_a_folder_with_foreign_files_before_rendering(tiny, tmp_path):
    world, renderer = tiny
    out = tmp_path / "d"
    (out / "project").mkdir(parents=True)
    (out / "notes.txt").write_text("x")
    (out / "truth.json").write_text("old")
    with pytest.raises(FetchbenchError) as err:
        write_snapshot(world, renderer, out, force=True)
    message = str(err.value)
    assert str(out) in message and "'notes.txt', 'project'" in message
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "project", "truth.json"]
    assert (out / "truth.json").read_text() == "old"
