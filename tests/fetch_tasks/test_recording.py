"""Rerun recordings: written by real episodes, read back with rerun's own reader."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import rerun as rr

import sim
from fetch_tasks.cli import main
from fetch_tasks.episode import EstimatorConfig, run_episode
from fetch_tasks.recording import CAMERAS
from tests.fetch_tasks.small_scenes import TINY


def read_recordings(path) -> dict[str, Counter]:
    """The one read-back helper: episode timeline -> {entity path: rows}, for the single
    ``fetchbench`` recording of the file; plus ``"__meta__"`` (recordings, blueprints)."""
    reader = rr.chunk.RrdReader(path)
    stores = reader.recordings()
    out: dict[str, Counter] = {"__meta__": Counter(recordings=len(stores),
                                                   blueprints=len(reader.blueprints()))}
    for store in stores:
        assert store.application_id == "fetchbench"
        for chunk in reader.stream(store=store):
            # rows on two episodes' timelines would show one episode inside the other
            out["__meta__"]["mixed_chunks"] += len(chunk.timeline_names) > 1
            for timeline in chunk.timeline_names:
                out.setdefault(timeline, Counter())[chunk.entity_path] += chunk.num_rows
    return out


def _column(path, entity: str, suffix: str) -> list:
    """Values of the first column ending with ``suffix`` of ``entity`` (all chunks)."""
    reader = rr.chunk.RrdReader(path)
    values = []
    for chunk in reader.stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        name = next(n for n in batch.schema.names if n.endswith(suffix))
        values += batch.column(name).to_pylist()
    return values


@pytest.mark.renderer
def test_a_learned_episode_recorded_reads_back_and_changes_nothing(tmp_path):
    from tests.fetch_tasks.test_one_loop_records import mismatches, stored_record, trim

    path = tmp_path / "episode.rrd"
    recorded = run_episode(sim.load_scenario("nominal"), 210000, EstimatorConfig("learned"),
                           record_to=path).to_json()
    # Recording only reads the simulation: the record is the one stored from a plain
    # fetchbench run (and played again by test_one_loop_records), to the perception log.
    assert mismatches(trim(recorded), stored_record({"kind": "learned"}, "nominal", 210000)) == {}

    rec = read_recordings(path)
    assert rec.pop("__meta__") == Counter(recordings=1, blueprints=1)  # and no mixed chunk
    assert list(rec) == ["nominal-210000"]  # nothing but the episode's own timeline
    rows = rec["nominal-210000"]
    for entity in ("/world/terrain", "/world/rocks", "/world/robot/rover/mesh",
                   "/world/tubes/tube_0/mesh", "/world/plan", "/world/estimates/navcam",
                   "/world/estimates/used", "/events",
                   *(f"/world/cameras/{c}/image/{what}" for c in CAMERAS
                     for what in ("detections", "keypoints/predicted", "keypoints/true"))):
        assert rows[entity] >= 1, entity
    # The arm, the wrist camera and the tube move over the episode's timeline.
    assert rows["/world/robot/gripper"] > 100
    assert rows["/world/cameras/wrist"] > 100
    assert rows["/world/cameras/wrist/image"] > 5  # the looks and the wrist video
    assert rows["/metrics/tube_lift_mm/tube_0"] > 100
    lift = [v[0] if isinstance(v, list) else v
            for v in _column(path, "/metrics/tube_lift_mm/tube_0", "scalars")]
    assert recorded["success"]
    assert max(lift) > 100 and abs(lift[0]) < 5  # at rest first, lifted (mm) at the end
    width = _column(path, "/metrics/gripper_width_mm", "scalars")
    assert np.ptp(np.ravel(width)) > 20  # the jaws opened and closed


@pytest.mark.renderer
def test_run_records_every_episode_or_only_failures(tmp_path, capsys):
    # A small, plain scene: what is checked here is the streams, not the scene.
    (tmp_path / "tiny.yaml").write_text(TINY)
    args = ["run", "--estimator", "oracle", "--scenario", str(tmp_path / "tiny.yaml"),
            "--episodes", "2", "--seed", "720"]
    # One worker: both episodes' streams live in one process, one after the other.
    assert main([*args, "--workers", "1", "--out", str(tmp_path / "a"),
                 "--rerun", str(tmp_path / "all.rrd")]) == 0
    assert "rerun recording:" in capsys.readouterr().out
    rec = read_recordings(tmp_path / "all.rrd")
    meta = rec.pop("__meta__")
    assert meta["recordings"] == 1 and meta["mixed_chunks"] == 0  # a timeline per episode
    assert sorted(rec) == ["nominal_tiny-720", "nominal_tiny-721"]
    assert rec["nominal_tiny-720"]["/world/terrain"] == rec["nominal_tiny-721"][
        "/world/terrain"] == 1
    assert not (tmp_path / "a" / "rerun-parts").exists()

    # 60 mm of oracle error misses the tube of seed 723, not 722's: only the failures
    # are kept.
    args[args.index("720")] = "722"
    assert main([*args, "--workers", "2", "--oracle-noise", "60,0", "--out", str(tmp_path / "b"),
                 "--rerun",
                 str(tmp_path / "fail.rrd"), "--rerun-only", "failures"]) == 0
    results = [json.loads(x) for x in (tmp_path / "b" / "results.jsonl").read_text().split("\n")
               if x]
    failed = {f"nominal_tiny-{r['seed']}" for r in results if not r["success"]}
    rec = read_recordings(tmp_path / "fail.rrd")
    rec.pop("__meta__")
    assert set(rec) == failed and failed


@pytest.mark.parametrize(("extra", "message"), [
    (["--rerun", "episodes.txt"], "must end in .rrd"),
    (["--rerun-only", "failures"], "--rerun-only needs --rerun"),
])
def test_run_refuses_bad_recording_options(tmp_path, capsys, extra, message):
    code = main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
                 "--out", str(tmp_path / "o"), *extra])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before anything ran
