"""Keypoint crops: truth lands on the crop's mask, generation resumes (after a worker
died too), bad shards are named."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from perception import shards
from perception.keypoints import data as dataset
from perception.keypoints.data import load
from perception.shards import DatasetError, parse_seeds
from tests.fetch_tasks.small_scenes import TINY


def test_crop_truth_is_consistent(renderer):
    from fetch_tasks.views import wrist_look_qs
    from sim.camera import project_cam
    from sim.tube import TubeGeometry

    recs = dataset.render_scene_crops("nominal", 21, renderer, wrist_poser=wrist_look_qs,
                                      n_wrist=2, jitters=1)
    cams = {r["camera"] for r in recs}
    assert cams == {0, 1, 2}  # both NavCams and the wrist
    g = TubeGeometry()
    for r in recs:
        # The stored pose projected through the crop's K gives the stored keypoints.
        for scheme in ("paper8", "axis"):
            P = g.keypoints(scheme).p_tube
            T = r["T_cam_tube"]
            uv = project_cam(r["K"], P @ T[:3, :3].T + T[:3, 3])
            assert np.allclose(uv, r[f"kp_{scheme}"], atol=1e-6)
        # Visible keypoints sit on (or next to) the crop's tube mask.
        vis = r["vis_axis"]
        ij = np.clip(np.round(r["kp_axis"][vis]).astype(int), 0, 127)
        m = r["mask"]
        near = [m[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3].any() for u, v in ij]
        assert np.mean(near) > 0.9
        assert r["rgb"].shape == (128, 128, 3) and r["rgb"].dtype == np.uint8


@pytest.mark.renderer
def test_generation_resumes_and_skips_corrupt_shards(tmp_path, monkeypatch):
    monkeypatch.setattr(shards, "SCENES_PER_SHARD", 1)
    calls = []
    real = shards._do_chunk

    def counting(job):
        calls.append(job[0].name)
        return real(job)

    monkeypatch.setattr(shards, "_do_chunk", counting)
    out = tmp_path / "ds"
    dataset.generate(["nominal"], [31, 32], out, n_wrist=0, jitters=1, progress=False)
    assert len(calls) == 2
    n = len(load(out))
    lines = (out / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == n and json.loads(lines[0])["scenario"] == "nominal"
    # Same command again: nothing to do. Extending the seeds renders only the new one.
    dataset.generate(["nominal"], [31, 32], out, n_wrist=0, jitters=1, progress=False)
    assert len(calls) == 2
    dataset.generate(["nominal"], [31, 32, 33], out, n_wrist=0, jitters=1, progress=False)
    assert len(calls) == 3
    assert json.loads((out / "dataset.json").read_text())["seed_ranges"] == [[31, 34]]
    n3 = len(load(out))
    # Other options into the same folder: refused with the reason.
    with pytest.raises(DatasetError, match="other options"):
        dataset.generate(["nominal"], [31], out, n_wrist=0, jitters=2, progress=False)
    # A truncated shard is skipped with a warning naming it, never half-read.
    shard = sorted((out / "shards").glob("*.npz"))[0]
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.warns(UserWarning, match=shard.name):
        assert 0 < len(load(out)) < n3


_DOOMED_WORKER = '''
"""Two workers render keypoint crops of two one-scene chunks; the worker that renders
the second dies (SIGKILL, as the out-of-memory killer kills) once the first's shard is on
disk."""
import os
import signal
import sys
import time
from pathlib import Path

from perception import shards
from perception.keypoints import data

shards.SCENES_PER_SHARD = 1
FIRST, DOOMED = 31, 32
real_render = data.render_scene_crops


def render_or_die(scenario, seed, renderer, **options):
    if seed == DOOMED:
        first = Path("ds/shards") / f"{scenario}-{FIRST:07d}-{FIRST:07d}.npz"
        t0 = time.monotonic()
        while not first.exists() and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGKILL)
    return real_render(scenario, seed, renderer, **options)


data.render_scene_crops = render_or_die  # what generate() hands the workers
if __name__ == "__main__":
    try:
        data.generate(["tiny.yaml"], [FIRST, DOOMED], "ds", workers=2, n_wrist=0, jitters=1,
                      progress=False)
    except shards.DatasetIncompleteError as exc:
        sys.exit(f"{exc.unfinished}\\n{exc}")
'''


@pytest.mark.renderer
def test_a_dead_worker_names_what_is_missing_and_the_dataset_resumes(tmp_path, monkeypatch):
    (tmp_path / "tiny.yaml").write_text(TINY)
    (tmp_path / "doomed_worker.py").write_text(_DOOMED_WORKER)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(shards, "SCENES_PER_SHARD", 1)
    options = {"n_wrist": 0, "jitters": 1, "progress": False}
    dataset.generate(["tiny.yaml"], [31, 32], "whole", **options)

    died = subprocess.run([sys.executable, "doomed_worker.py"], capture_output=True,
                          text=True, timeout=180)
    assert died.returncode == 1, died.stderr
    assert died.stderr.startswith("('tiny.yaml-0000032-0000032',)\n"
                                  "a worker process died"), died.stderr
    assert "1 of 2 chunks did not finish (tiny.yaml-0000032-0000032). The finished shards " \
           "are kept in ds/shards; generating the same dataset there again renders only " \
           "the rest" in died.stderr
    kept = tmp_path / "ds" / "shards" / "tiny.yaml-0000031-0000031.npz"
    written = kept.stat().st_mtime_ns
    assert not (tmp_path / "ds" / "manifest.jsonl").exists()

    dataset.generate(["tiny.yaml"], [31, 32], "ds", **options)
    assert kept.stat().st_mtime_ns == written  # resumed: the finished chunk is not redone
    files = sorted(p.relative_to(tmp_path / "whole")
                   for p in (tmp_path / "whole").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "ds")
                           for p in (tmp_path / "ds").rglob("*") if p.is_file())
    for f in files:  # the same bytes as a generation that nothing interrupted
        assert (tmp_path / "ds" / f).read_bytes() == (tmp_path / "whole" / f).read_bytes(), f


def test_bad_folders_and_seeds_are_explained(tmp_path):
    with pytest.raises(DatasetError, match="not a keypoints dataset"):
        load(tmp_path)
    assert parse_seeds("3:6") == range(3, 6) and parse_seeds("4") == range(4, 5)
    with pytest.raises(ValueError, match="A:B"):
        parse_seeds("x")
    with pytest.raises(ValueError, match="0 <= A < B"):
        parse_seeds("5:5")
