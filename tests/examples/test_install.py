"""The example plug-in installed from outside the package and played through the CLI:
the public estimator interface as a user's package meets it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def installed_copy(tmp_path_factory) -> Path:
    """examples/classical installed into a folder of its own (pip, no index)."""
    tmp = tmp_path_factory.mktemp("classical")
    src = tmp / "src"
    shutil.copytree(ROOT / "examples" / "classical", src,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--no-index", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True)
    return target


def _run(args: list[str], site: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)]),
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_the_installed_plugin_is_listed_and_loads_from_its_install(installed_copy, tmp_path):
    where = _run(["-c", "import fetchbench_classical; print(fetchbench_classical.__file__)"],
                 installed_copy, tmp_path)
    assert Path(where.stdout.strip()).is_relative_to(installed_copy), where.stderr
    listing = _run(["-m", "fetch_tasks.cli", "estimators", "--check"], installed_copy, tmp_path)
    assert listing.returncode == 0, listing.stderr
    lines = listing.stdout.splitlines()
    assert [ln.split()[0] for ln in lines if ln.startswith("  ") and ln.split()[0] in
            ("learned", "oracle", "classical")] == ["learned", "oracle", "classical"]
    assert "fetchbench_classical:make_estimator" in listing.stdout and "[ok]" in listing.stdout


@pytest.mark.renderer
def test_fetchbench_run_plays_the_installed_plugin(installed_copy, tmp_path):
    out = tmp_path / "run"
    done = _run(["-m", "fetch_tasks.cli", "run", "--estimator", "classical", "--scenario",
                 "nominal", "--episodes", "1", "--seed", "100000", "--workers", "1",
                 "--out", str(out)], installed_copy, tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    (record,) = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert record["estimator"] == "classical" and record["ground"] == "perceived"
    assert record["failure"] != "error", record["detail"]
    assert record["wrist_looks"] >= 1 and record["estimate_source"].startswith(
        ("classical", "fused_classical"))
    assert record["navcam_detected"] is None  # the plug-in reports no detections
    assert record["navcam_position_error_mm"] is not None
    config = json.loads((out / "config.json").read_text())
    assert config["estimator_config"]["plugin"] == "classical"
