"""Keypoint crops: truth lands on the crop's mask, generation resumes, bad shards are named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from perception import shards
from perception.keypoints import data as dataset
from perception.keypoints.data import load
from perception.shards import DatasetError, parse_seeds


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


def test_bad_folders_and_seeds_are_explained(tmp_path):
    with pytest.raises(DatasetError, match="not a keypoints dataset"):
        load(tmp_path)
    assert parse_seeds("3:6") == range(3, 6) and parse_seeds("4") == range(4, 5)
    with pytest.raises(ValueError, match="A:B"):
        parse_seeds("x")
    with pytest.raises(ValueError, match="0 <= A < B"):
        parse_seeds("5:5")
