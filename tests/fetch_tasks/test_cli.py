"""The fetchbench command line: help everywhere, render writes the documented files."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fetch_tasks.cli import build_parser, main


def _fetchbench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fetch_tasks.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_help_on_every_subcommand(capsys):
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    assert {"render", "scenarios"} <= set(commands)
    result = _fetchbench("--help")  # the installed entry point, once
    assert result.returncode == 0, result.stderr
    assert "usage: fetchbench" in result.stdout
    for name in commands:  # each command's parser, in this process
        with pytest.raises(SystemExit) as stop:
            main([name, "--help"])
        assert stop.value.code == 0
        assert f"usage: fetchbench {name}" in capsys.readouterr().out


@pytest.mark.renderer
def test_render_writes_images_depth_segmentation_and_truth(tmp_path, capsys):
    out = tmp_path / "render"
    assert main(["render", "--scenario", "nominal", "--seed", "0", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    for cam in ("navcam_left", "navcam_right", "wrist"):
        assert {f"{cam}.png", f"{cam}_depth.npy", f"{cam}_seg.png"} <= names
    assert {"montage.png", "truth.json"} <= names
    left = cv2.imread(str(out / "navcam_left.png"))
    assert left.shape == (960, 1280, 3)
    assert cv2.imread(str(out / "wrist.png")).shape == (480, 640, 3)
    depth = np.load(out / "navcam_left_depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (960, 1280)
    seg = cv2.imread(str(out / "navcam_left_seg.png"), cv2.IMREAD_UNCHANGED)
    assert seg.dtype == np.uint16 and 10 in np.unique(seg)

    truth = json.loads((out / "truth.json").read_text())
    assert set(truth["cameras"]) == {"navcam_left", "navcam_right", "wrist"}
    for cam in truth["cameras"].values():
        assert np.array(cam["K"]).shape == (3, 3)
        assert np.array(cam["T_world_cam"]).shape == (4, 4)
        assert {"width", "height"} <= set(cam)
    tube = truth["tubes"][0]
    assert np.array(tube["T_world_tube"]).shape == (4, 4)
    view = tube["cameras"]["navcam_left"]
    assert len(view["bbox_xyxy"]) == 4
    assert len(view["keypoints_uv"]["paper8"]) == 8
    assert len(view["keypoints_uv"]["axis"]) == 7
    assert 0.9 < view["visible_fraction"] <= 1.0
    assert "wrote" in capsys.readouterr().out


def test_render_refuses_to_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("results")
    assert main(["render", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "keep.txt").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["render", "--scenario", "lunar"], "unknown scenario 'lunar'"),
    (["render", "--seed", "-3"], "non-negative"),
    (["scenarios", "--show", "nowhere.yaml"], "does not exist"),
])
def test_bad_input_is_one_sentence_not_a_traceback(args, message):
    result = _fetchbench(*args)
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


def test_scenarios_lists_and_shows():
    result = _fetchbench("scenarios")
    assert result.returncode == 0 and "high_mast" in result.stdout and "default" in result.stdout
    shown = _fetchbench("scenarios", "--show", "dusty")
    assert shown.returncode == 0 and "burial:" in shown.stdout


@pytest.mark.parametrize(("argv", "message"), [
    (["run", "--workers", "0"], "--workers: expected a positive integer (got '0')"),
    (["run", "--episodes", "many"], "--episodes: expected a positive integer (got 'many')"),
    (["run", "--seed", "-1"], "--seed: expected a non-negative integer (got '-1')"),
    (["run", "--oracle-noise", "5,-2"], "errors must be >= 0"),
    (["run", "--estimator", "magic"], "--estimator magic: no estimator of that name; "
                                         "installed: learned, oracle"),
    (["run", "--min-pose-confidence", "2"], "--min-pose-confidence: min_pose_confidence must "
                                            "be in [0, 1]"),
    (["run", "--estimator", "oracle", "--no-stereo"], "--no-stereo applies to --estimator "
                                                      "learned only"),
    (["run", "--rerun", "out.txt"], "the file name must end in .rrd"),
    (["run", "--scenario", "nominal", "--suite", "default"], "not allowed with argument"),
    (["render", "--seed", "1.5"], "expected a non-negative integer (got '1.5')"),
    (["tolerance", "--position-mm", "0,x"], "--position-mm: expected comma-separated numbers"),
    (["tolerance", "--axis-deg", "5,5"], "--axis-deg: values must be distinct and >= 0"),
    (["tolerance", "--directions", "across,sideways"], "--directions: unknown direction "
                                                       "'sideways'; allowed: across, along, "
                                                       "up, down"),
    (["tolerance", "--directions", "random"], "unknown direction 'random'"),
    (["tolerance", "--directions", "up,up"], "--directions: each direction at most once"),
    (["tolerance", "--height-mm", "-5"], "--height-mm: values must be distinct and >= 0"),
    (["launch"], "invalid choice: 'launch'"),
])
def test_bad_options_are_one_sentence_and_status_2(argv, message, capsys, tmp_path):
    argv = [*argv, "--out", str(tmp_path / "o")] if argv[0] != "launch" else argv
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse: usage line, then the error
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


_SNAPSHOT_NAMES = ["montage.png", "truth.json", "navcam_left.png", "wrist_depth.npy",
                   "navcam_right_seg_preview.png"]
_FOREIGN_NAME = st.text(st.characters(codec="utf-8", exclude_characters="/\\\x00"),
                        min_size=1, max_size=12).filter(
    lambda n: n not in (".", "..") and n not in _SNAPSHOT_NAMES and n.strip() == n)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(foreign=st.lists(_FOREIGN_NAME, min_size=1, max_size=4, unique_by=str.lower),
       ours=st.lists(st.sampled_from(_SNAPSHOT_NAMES), max_size=3, unique=True),
       as_folder=st.booleans(), cwd=st.booleans())
def test_render_force_never_deletes_what_fetchbench_did_not_write(
        tmp_path_factory, monkeypatch, capsys, foreign, ours, as_folder, cwd):
    out = tmp_path_factory.mktemp("out")
    for name in ours:
        (out / name).write_bytes(b"old")
    for name in foreign:
        if as_folder:
            (out / name).mkdir()
            (out / name / "notes.txt").write_text("x")
        else:
            (out / name).write_text("x")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    if cwd:  # `--out .`
        monkeypatch.chdir(out)
    assert main(["render", "--seed", "5", "--out", "." if cwd else str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert str(out) in err and any(repr(n) in err for n in foreign), err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
