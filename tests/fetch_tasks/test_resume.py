"""Nothing is lost: a killed run resumes to the uninterrupted result; Ctrl-C and a dying
worker stop cleanly with what finished kept on disk."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fetch_tasks.cli import main
from fetch_tasks.runner import read_results

RUN = ["run", "--estimator", "oracle", "--scenario", "nominal", "--seed", "1100"]


def _default_sigint() -> None:
    # A terminal's foreground job gets Ctrl-C; a test run launched as a background job
    # (`cmd &` in a script) inherits SIGINT ignored, and Python then never raises
    # KeyboardInterrupt. Give the child a terminal's disposition.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _fetchbench(*args: str, cwd: Path) -> subprocess.Popen:
    # A session of its own: a signal to its process group reaches the workers too, as
    # Ctrl-C in a terminal does.
    return subprocess.Popen([sys.executable, "-m", "fetch_tasks.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)


def _wait_for_lines(path: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        lines = len(read_results(path)[0])
        if lines >= n:
            return lines
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {n} records in {timeout_s} s")


def _untimed(path: Path) -> list[dict]:
    records = [json.loads(line) for line in path.read_text().splitlines()]
    for r in records:
        r.pop("timings")
    return records


def test_sigkill_then_resume_equals_an_uninterrupted_run(tmp_path, capsys):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert main([*RUN, "--episodes", "6", "--workers", "1", "--out", str(whole)]) == 0

    proc = _fetchbench(*RUN, "--episodes", "6", "--workers", "1", "--out", str(killed),
                       cwd=tmp_path)
    _wait_for_lines(killed / "results.jsonl", 2, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    kept = len(read_results(killed / "results.jsonl")[0])
    assert 2 <= kept < 6
    with open(killed / "results.jsonl", "a") as f:
        f.write('{"scenario": "nominal", "seed": 11')  # a line the kill tore in half

    capsys.readouterr()
    # Resumed with two workers: another worker count, another order of completion.
    assert main(["run", "--resume", str(killed), "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    assert f"resuming {killed}: {kept} of 6 episodes finished, running the other {6 - kept} " \
           "(dropped 1 unreadable line of results.jsonl" in printed
    assert "| nominal | 6 |" in printed
    assert _untimed(killed / "results.jsonl") == _untimed(whole / "results.jsonl")
    summary = {d: json.loads((d / "summary.json").read_text()) for d in (whole, killed)}
    assert summary[killed]["scenarios"] == summary[whole]["scenarios"]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_stops_with_the_summary_of_what_finished(tmp_path, workers):
    out = tmp_path / "run"
    proc = _fetchbench(*RUN, "--episodes", "8", "--workers", workers, "--out", str(out),
                       cwd=tmp_path)
    _wait_for_lines(out / "results.jsonl", 1, proc)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: parent and workers alike
    t0 = time.monotonic()
    stdout, stderr = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 20  # stops now, does not run the queue
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    records, _ = read_results(out / "results.jsonl")
    k = len(records)
    assert 1 <= k < 8
    assert f"interrupted: {k} of 8 episodes finished" in stderr
    assert f"--resume {out}` runs the other {8 - k}" in stderr
    assert f"| nominal | {k} |" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["meta"]["interrupted"] is True
    assert summary["scenarios"]["all"]["episodes"] == k


def _workers_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and b"spawn_main" in cmd:
            found.append(int(entry.name))
    return found


def test_a_dying_worker_stops_the_run_with_a_sentence(tmp_path):
    out = tmp_path / "run"
    proc = _fetchbench(*RUN, "--episodes", "8", "--workers", "2", "--out", str(out),
                       cwd=tmp_path)
    _wait_for_lines(out / "results.jsonl", 1, proc)
    workers = _workers_of(proc.pid)
    assert workers, "no worker processes found"
    os.kill(workers[0], signal.SIGKILL)  # as the kernel's OOM killer would
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2, stderr
    assert "a worker process died" in stderr and f"--resume {out}" in stderr
    assert "Traceback" not in stderr
    assert len(read_results(out / "results.jsonl")[0]) >= 1


def test_resume_explains_what_it_cannot_do(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path / "nowhere")]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert main(["run", "--resume", str(tmp_path)]) == 2
    assert "has no config.json" in capsys.readouterr().err
    (tmp_path / "config.json").write_text('{"episodes": 3}')
    assert main(["run", "--resume", str(tmp_path)]) == 2
    assert "damaged or from an older fetchbench (missing key" in capsys.readouterr().err
    assert main(["run", "--resume", str(tmp_path), "--episodes", "4", "--seed", "3"]) == 2
    assert "drop --episodes, --seed (only --workers may change)" in capsys.readouterr().err


def test_a_busy_folder_points_to_force_and_resume(tmp_path, capsys):
    (tmp_path / "results.jsonl").write_text("")
    assert main([*RUN, "--episodes", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--force" in err and f"--resume {tmp_path}" in err


_STAND_IN_RUN = '''
"""fetchbench with stand-in episodes (0.4 s each, no scene): what the signals meet."""
import sys
import time

import fetch_tasks.runner as runner
from fetch_tasks.episode import Outcome


def slow_episode(scenario, seed, config, **_):
    time.sleep(0.4)
    return Outcome(scenario.name, seed, config.label(), True, None, "stand-in")


runner.run_episode = slow_episode  # in the spawned workers too: they import this file
if __name__ == "__main__":
    from fetch_tasks.cli import main

    sys.exit(main(sys.argv[1:]))
'''


def _stand_in_run(tmp_path: Path, out: Path, episodes: int) -> subprocess.Popen:
    script = tmp_path / "stand_in_run.py"
    script.write_text(_STAND_IN_RUN)
    return subprocess.Popen([sys.executable, str(script), *RUN, "--episodes", str(episodes),
                             "--workers", "2", "--out", str(out)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)


def _gone(pids: list[int], timeout_s: float = 10) -> bool:
    """Whether every pid has exited (a zombie waiting for its reaper counts as gone)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        alive = []
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                alive.append(pid)
        if not alive:
            return True
        time.sleep(0.1)
    return False


def _kill(pids: list[int]) -> None:
    for pid in pids:  # leave no process behind, even when the test fails
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


@contextlib.contextmanager
def _stand_in_run_with_workers(tmp_path, out):
    """A 60-episode stand-in run with its first result on disk and its two workers;
    whatever happens, no process is left behind."""
    proc = _stand_in_run(tmp_path, out, episodes=60)
    workers: list[int] = []
    try:
        _wait_for_lines(out / "results.jsonl", 1, proc)
        workers = _workers_of(proc.pid)
        assert len(workers) == 2
        yield proc, workers
    finally:
        _kill([proc.pid, *workers])
        proc.communicate(timeout=10)


def test_sigterm_stops_like_ctrl_c_and_leaves_no_worker(tmp_path):
    out = tmp_path / "run"
    with _stand_in_run_with_workers(tmp_path, out) as (proc, workers):
        proc.send_signal(signal.SIGTERM)  # the parent alone, as `docker stop` does
        proc.wait(timeout=60)
        stdout, stderr = proc.communicate(timeout=10)  # hangs if a worker holds the pipes
        assert proc.returncode == 143, stderr
        assert "Traceback" not in stderr
        k = len(read_results(out / "results.jsonl")[0])
        assert 1 <= k < 60
        assert f"terminated (SIGTERM): {k} of 60 episodes finished" in stderr
        assert f"| nominal | {k} |" in stdout
        summary = json.loads((out / "summary.json").read_text())
        assert summary["meta"]["interrupted"] is True
        assert summary["meta"]["signal"] == "SIGTERM"
        assert summary["scenarios"]["all"]["episodes"] == k
        assert _gone(workers), "worker processes outlived the run"


def test_workers_die_with_their_parent(tmp_path):
    with _stand_in_run_with_workers(tmp_path, tmp_path / "run") as (proc, workers):
        os.kill(proc.pid, signal.SIGKILL)  # the parent alone: nothing can clean up after it
        proc.wait(timeout=30)
        assert _gone(workers), "orphaned workers are still alive"
