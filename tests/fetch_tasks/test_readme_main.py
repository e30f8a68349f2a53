"""The README's main command, as written, with one episode per scenario instead of ten.

Everything else is the user's default: the default suite, the learned estimator on the
shipped weights, the default worker count and the default output folder.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _readme_main_command() -> list[str]:
    """The arguments after ``fetchbench`` in the README's main command."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = re.search(r"^bash setup\.sh && \.venv/bin/fetchbench(.*)$", text, re.MULTILINE)
    assert found, "the README lost its main command `bash setup.sh && .venv/bin/fetchbench ...`"
    return shlex.split(found.group(1))


@pytest.mark.renderer
def test_the_readme_main_command_runs_end_to_end(tmp_path):
    args = _readme_main_command()
    assert args[0] == "run"
    exe = Path(sys.executable).with_name("fetchbench")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run([str(exe), *args, "--episodes", "1"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    (run_dir,) = (tmp_path / "out").glob("run-*")  # the default output folder
    summary = json.loads((run_dir / "summary.json").read_text())
    names = [n for n in summary["scenarios"] if n != "all"]
    assert len(names) == len(summary["meta"]["scenarios"]) >= 6
    assert summary["meta"]["estimator"] == "learned"
    for name in names:
        assert f"| {name} | 1 |" in done.stdout  # the printed success table
    assert (run_dir / "summary.md").read_text().startswith("# fetchbench run")
    for plot in ("success.png", "failures.png", "errors.png"):
        assert (run_dir / plot).stat().st_size > 5000, plot
    assert len((run_dir / "results.jsonl").read_text().splitlines()) == len(names)
