"""--backend ray: the same records as the local pool, a cluster joined by address, and a
killed worker's episode retried, never duplicated and never lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from fetch_tasks.cli import main
from fetch_tasks.ray_backend import import_ray
from tests.fetch_tasks.test_one_loop_records import mismatches, stored_record, trim

ray = import_ray()  # the dev set installs it: a missing Ray is a failure, not a skip


def _records(folder):
    rows = [json.loads(x) for x in (folder / "results.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("timings")
    return rows


def test_ray_gives_the_records_of_the_local_pool(tmp_path):
    common = ["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "3",
              "--seed", "200000", "--workers", "2"]
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    assert _records(tmp_path / "ray") == _records(tmp_path / "local")
    assert not ray.is_initialized()  # the run's own local instance is shut down


@pytest.mark.renderer
def test_ray_gives_the_learned_estimator_s_records_bit_for_bit(tmp_path):
    """The networks' sums depend on PyTorch's thread count: every process that plays
    learned episodes sets the same one (the perception log's covariances differ in the
    6th digit otherwise). The local pool's records are those test_one_loop_records
    stores and plays again (the perception log as a digest of every digit, where this
    machine is the records' platform: :func:`mismatches`)."""
    assert main(["run", "--scenario", "multi_tube", "--episodes", "2", "--seed", "210000",
                 "--workers", "2", "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    rows = (tmp_path / "ray" / "results.jsonl").read_text().splitlines()
    assert [mismatches(trim(json.loads(x)), stored_record({"kind": "learned"}, "multi_tube", s))
            for x, s in zip(rows, (210000, 210001), strict=True)] == [{}, {}]


def test_a_local_run_is_resumed_on_ray(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "3",
                 "--seed", "200000", "--workers", "1", "--out", str(out)]) == 0
    whole = _records(out)
    lines = (out / "results.jsonl").read_text().splitlines()
    (out / "results.jsonl").write_text(lines[0] + "\n")  # as if killed after one episode
    assert main(["run", "--resume", str(out), "--backend", "ray", "--workers", "2"]) == 0
    assert _records(out) == whole


def test_ray_address_needs_the_ray_backend(tmp_path, capsys):
    assert main(["run", "--ray-address", "127.0.0.1:6379", "--out", str(tmp_path / "x")]) == 2
    assert "--ray-address needs --backend ray" in capsys.readouterr().err


KILLER = textwrap.dedent('''
    import os, signal
    from pathlib import Path

    MARK = Path(os.environ["FB_KILL_MARK"])

    class Killer:
        """Kills its own worker process at its first estimate of the run, then sees nothing."""
        wrist_looks = 0
        def estimate(self, observation):
            if not MARK.exists():
                MARK.write_text(str(os.getpid()))
                os.kill(os.getpid(), signal.SIGKILL)
            return []

    def make():
        return Killer()
''')


@pytest.mark.renderer
def test_a_killed_worker_s_episode_is_retried_once_and_recorded_once(tmp_path, monkeypatch):
    (tmp_path / "fb_killer.py").write_text(KILLER)
    mark = tmp_path / "killed"
    # The local Ray instance's workers inherit this process's environment.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path),
                                                      os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("FB_KILL_MARK", str(mark))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    assert main(["run", "--backend", "ray", "--workers", "1", "--estimator", "fb_killer:make",
                 "--scenario", "nominal", "--episodes", "2", "--seed", "200000",
                 "--out", str(out)]) == 0
    rows = _records(out)
    assert mark.exists()  # a worker was killed mid-episode
    assert [r["seed"] for r in rows] == [200000, 200001]  # each episode once
    assert all(r["failure"] == "not_detected" for r in rows)  # the retry finished it


@pytest.mark.slow
def test_a_run_joins_a_cluster_started_with_ray_start(tmp_path):
    port = "6391"
    # The head inherits RAY_AUTH_MODE=token (import_ray sets it): token authentication on
    # the head and on the driver, with Ray's default token file.
    assert os.environ["RAY_AUTH_MODE"] == "token"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    ray_cli = os.path.join(os.path.dirname(sys.executable), "ray")
    subprocess.run([ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port",
                    port, "--num-cpus", "2", "--include-dashboard", "false",
                    "--disable-usage-stats"], check=True, env=env, capture_output=True,
                   timeout=180)
    try:
        out = tmp_path / "run"
        assert main(["run", "--backend", "ray", "--ray-address", f"127.0.0.1:{port}",
                     "--estimator", "oracle", "--scenario", "nominal", "--episodes", "2",
                     "--seed", "200000", "--out", str(out)]) == 0
        local = tmp_path / "local"
        assert main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes",
                     "2", "--seed", "200000", "--workers", "1", "--out", str(local)]) == 0
        assert _records(out) == _records(local)
    finally:
        subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True,
                       timeout=120)


def test_a_tolerance_map_on_ray_gives_the_local_records(tmp_path):
    common = ["tolerance", "--episodes", "1", "--seed", "800", "--directions", "across",
              "--position-mm", "0,45", "--axis-deg", "0"]
    assert main([*common, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--backend", "ray", "--workers", "2",
                 "--out", str(tmp_path / "ray")]) == 0
    assert _records(tmp_path / "ray") == _records(tmp_path / "local")
    assert (tmp_path / "ray" / "tolerance.csv").read_text() == \
        (tmp_path / "local" / "tolerance.csv").read_text()


def _terminal_sigint() -> None:
    # A run of the tests launched as a background job (`cmd &` in a script) inherits
    # SIGINT ignored, and so would the child: give it a terminal's disposition.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl_c", "sigterm"])
def test_a_signal_on_ray_cancels_the_rest_and_writes_the_summary(tmp_path, signum):
    """SIGINT (as Ctrl-C sends it) or SIGTERM after the first record: the run stops with
    status 128 + the signal, keeps what finished and writes the summary. (``ray.init``
    replaces the SIGTERM handler with its own ``sys.exit``; the backend puts the runner's
    back.)"""
    import time

    out, err_path = tmp_path / "run", tmp_path / "stderr.txt"
    with open(err_path, "w") as err_file:  # a file, not a pipe: Ray's workers inherit it
        proc = subprocess.Popen(
            [sys.executable, "-m", "fetch_tasks.cli", "run", "--estimator", "oracle",
             "--scenario", "nominal", "--episodes", "12", "--seed", "200000", "--backend",
             "ray", "--workers", "2", "--out", str(out)],
            stdout=subprocess.DEVNULL, stderr=err_file, preexec_fn=_terminal_sigint)
    try:
        deadline = time.monotonic() + 600
        results = out / "results.jsonl"
        while not (results.is_file() and results.read_text().strip()):
            assert proc.poll() is None, err_path.read_text()
            assert time.monotonic() < deadline, "no episode finished in 10 minutes"
            time.sleep(0.5)
        proc.send_signal(signum)
        proc.wait(timeout=120)
    finally:
        proc.kill()
    err = err_path.read_text()
    assert proc.returncode == 128 + signum, err
    kept = _records(out)
    assert 1 <= len(kept) < 12 and f"--resume {out}" in err
    meta = json.loads((out / "summary.json").read_text())["meta"]
    assert meta["interrupted"] is True and meta["finished"] == len(kept)
