"""`fetchbench run` guards its output folder: one run at a time, strict JSON, no torn
files on a full disk, nothing deleted without a word, bounded plans.

Episodes are stand-ins (no scene, no physics): these tests are about the files.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import fcntl
import functools
import io
import json
import math
import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fetch_tasks.plots
import fetch_tasks.runner as runner_mod
from fetch_tasks.cli import build_parser, main
from fetch_tasks.cli._common import MAX_EPISODES
from fetch_tasks.episode import Outcome

RUN = ["run", "--estimator", "oracle", "--scenario", "nominal", "--workers", "1"]


@pytest.fixture
def stand_in(monkeypatch, tmp_path):
    """Episodes that take no time (seed s succeeds unless s % 3 == 2); no plots. Returns
    the list of seeds run, and ``calls['during']`` runs inside each episode if set."""
    calls: dict = {"seeds": [], "during": None}

    def run_episode(scenario, seed, config, **_):
        calls["seeds"].append(seed)
        if calls["during"] is not None:
            calls["during"](seed)
        ok = seed % 3 != 2
        return Outcome(scenario.name, seed, config.label(), ok, None if ok else "missed",
                       "stand-in", position_error_mm=float(seed % 7), axis_error_deg=1.0)

    monkeypatch.setattr(runner_mod, "run_episode", run_episode)
    monkeypatch.setattr(fetch_tasks.plots, "write_plots", lambda out, records: [])
    monkeypatch.chdir(tmp_path)
    return calls


@functools.cache
def _parser():
    return build_parser()  # parsing leaves it unchanged: one for all the fuzzed examples


def _strict(text: str):
    def refuse(name):
        raise AssertionError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _messages(err: str) -> list[str]:
    """The lines of ``err`` other than the progress bar's."""
    return [line for line in err.replace("\r", "\n").splitlines()
            if line.strip() and not line.startswith("episodes:")]


def _seeds(path: Path) -> list[int]:
    return [_strict(line)["seed"] for line in path.read_text().splitlines()]


# --- one run per folder -------------------------------------------------------------------


def test_a_running_run_holds_its_folder_and_a_second_one_is_refused(stand_in, tmp_path,
                                                                     capsys):
    out = tmp_path / "run"
    held = []

    def try_lock(seed):  # what a second `fetchbench run` into the same folder would do
        with open(out / ".lock", "a") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held.append(False)
            except BlockingIOError:
                held.append(True)

    stand_in["during"] = try_lock
    assert main([*RUN, "--episodes", "2", "--seed", "10", "--out", str(out)]) == 0
    assert held == [True, True]
    stand_in["during"] = None
    config = (out / "config.json").read_text()
    results = (out / "results.jsonl").read_text()
    capsys.readouterr()

    with open(out / ".lock", "a") as other:  # another run holds the folder
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        for argv in ([*RUN, "--episodes", "2", "--seed", "50", "--force", "--out", str(out)],
                     ["run", "--resume", str(out)]):
            assert main(argv) == 2
            err = capsys.readouterr().err
            assert err.startswith(f"fetchbench run: error: {out} is in use by another "
                                  "`fetchbench run`") and len(_messages(err)) == 1, err
    assert (out / "config.json").read_text() == config
    assert (out / "results.jsonl").read_text() == results
    assert stand_in["seeds"] == [10, 11]  # the refused runs ran nothing
    # The lock ends with its run: the folder is free again.
    assert main([*RUN, "--episodes", "2", "--seed", "50", "--force", "--out", str(out)]) == 0
    assert _seeds(out / "results.jsonl") == [50, 51]


# --- --resume never deletes a finished line silently --------------------------------------


def test_resume_keeps_the_lines_that_do_not_fit_the_plan_in_a_side_file(stand_in, tmp_path,
                                                                         capsys):
    out = tmp_path / "run"
    assert main([*RUN, "--episodes", "4", "--seed", "100", "--out", str(out)]) == 0
    lines = (out / "results.jsonl").read_text().splitlines()
    config = json.loads((out / "config.json").read_text())
    config["episodes"] = 2  # a lowered episode count: seeds 102 and 103 are out of the plan
    (out / "config.json").write_text(json.dumps(config))
    foreign = {**json.loads(lines[0]), "seed": 999}
    conflicting = {**json.loads(lines[1]), "success": False, "failure": "missed"}
    with open(out / "results.jsonl", "a") as f:
        f.write(json.dumps(foreign) + "\n" + json.dumps(conflicting) + "\n")
    capsys.readouterr()

    assert main(["run", "--resume", str(out)]) == 0
    printed = capsys.readouterr().out
    orphaned = out / "results.orphaned.jsonl"
    assert (f"kept 4 finished lines that do not fit the plan (3 outside it, 1 duplicate) in "
            f"{orphaned}") in printed
    assert _seeds(out / "results.jsonl") == [100, 101]
    kept = [_strict(line) for line in orphaned.read_text().splitlines()]
    assert sorted(r["seed"] for r in kept) == [101, 102, 103, 999]
    assert conflicting in kept
    # Appended, never replaced: a second resume finds nothing more to set aside.
    assert main(["run", "--resume", str(out)]) == 0
    assert "do not fit the plan" not in capsys.readouterr().out
    assert len(orphaned.read_text().splitlines()) == 4


# --- strict JSON ---------------------------------------------------------------------------


@pytest.mark.parametrize("noise", ["nan,nan", "inf,0", "0,-inf", "1e999,2", "NaN,1"])
def test_non_finite_oracle_noise_is_refused(noise, capsys):
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(["run", "--oracle-noise", noise])
    assert stop.value.code == 2
    assert "finite" in capsys.readouterr().err


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.tuples(st.floats(), st.floats()).map(lambda p: f"{p[0]!r},{p[1]!r}"),
                 st.text(max_size=12)))
def test_oracle_noise_parses_to_finite_non_negative_errors_or_refuses(text):
    with contextlib.redirect_stderr(io.StringIO()):
        try:
            args = _parser().parse_args(["run", "--oracle-noise", text])
        except SystemExit as stop:
            assert stop.code == 2
            return
    pos, ax = args.oracle_noise
    assert math.isfinite(pos) and math.isfinite(ax) and pos >= 0 and ax >= 0


def test_non_finite_numbers_in_a_result_become_null(stand_in, monkeypatch, tmp_path):
    def run_episode(scenario, seed, config, **_):
        return Outcome(scenario.name, seed, config.label(), False, "missed", "stand-in",
                       position_error_mm=math.nan if seed == 0 else 3.0,
                       axis_error_deg=math.inf, timings={"total": -math.inf})

    monkeypatch.setattr(runner_mod, "run_episode", run_episode)
    out = tmp_path / "run"
    assert main([*RUN, "--episodes", "2", "--seed", "0", "--out", str(out)]) == 0
    records = [_strict(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["position_error_mm"] for r in records] == [None, 3.0]
    assert records[0]["axis_error_deg"] is None and records[0]["timings"] == {"total": None}
    summary = _strict((out / "summary.json").read_text())
    assert summary["scenarios"]["all"]["position_error_mm_median"] == 3.0
    assert summary["scenarios"]["all"]["axis_error_deg_median"] is None
    _strict((out / "config.json").read_text())


# --- unwritable folders and a full disk ----------------------------------------------------


@pytest.mark.parametrize("where", ["/proc/fetchbench-test/run", "/sys/fetchbench-test"])
def test_an_unwritable_out_is_one_line(stand_in, where, capsys):
    assert main([*RUN, "--episodes", "1", "--out", where]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fetchbench run: error: cannot create --out {where}: ")
    assert len(_messages(err)) == 1 and "Traceback" not in err
    assert stand_in["seeds"] == []


def test_a_read_only_folder_is_one_line(stand_in, tmp_path, capsys, monkeypatch):
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o500)
    # Root writes into a 0o500 folder anyway: refuse the creation as the kernel would.
    real_mkdir = Path.mkdir

    def mkdir(self, *args, **kwargs):
        if parent in self.parents:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    try:
        assert main([*RUN, "--episodes", "1", "--out", str(parent / "run")]) == 2
    finally:
        parent.chmod(0o700)
    err = capsys.readouterr().err
    assert "cannot create --out" in err and len(_messages(err)) == 1
    assert not (parent / "run").exists()


class _FullDisk:
    """A file whose writes fail with ENOSPC after ``room`` bytes (the rest is lost)."""

    def __init__(self, f, room: int) -> None:
        self._f, self._room = f, room

    def write(self, data):
        if len(data) > self._room:
            self._f.write(data[:self._room])
            self._f.flush()
            self._room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(data)
        return self._f.write(data)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()

    def __getattr__(self, name):
        return getattr(self._f, name)


def _fill_disk(monkeypatch, name: str, room: int = 0) -> None:
    """Files whose name contains ``name`` fill the disk after ``room`` bytes (both
    ``open`` and ``Path.write_text`` go through the patched ``open``)."""
    real = builtins.open

    def fake_open(file, mode="r", *args, **kwargs):
        f = real(file, mode, *args, **kwargs)
        if name in Path(str(file)).name and any(m in mode for m in "wax"):
            return _FullDisk(f, room)
        return f

    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(io, "open", fake_open)


def test_a_full_disk_while_writing_the_config_leaves_no_torn_file(stand_in, monkeypatch,
                                                                  tmp_path, capsys):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        _fill_disk(m, "config.json")
        assert main([*RUN, "--episodes", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {out}/config.json: No space left on device" in err
    assert len(_messages(err)) == 1 and "Traceback" not in err
    assert not [p for p in out.iterdir() if "config" in p.name]  # no 0-byte config.json
    assert stand_in["seeds"] == []
    # Once there is room, the same command runs there (the folder holds no results).
    assert main([*RUN, "--episodes", "2", "--out", str(out)]) == 0


def test_a_full_disk_in_the_results_stream_stops_and_resumes(stand_in, monkeypatch,
                                                             tmp_path, capsys):
    out = tmp_path / "run"
    line = len(json.dumps(Outcome("nominal", 0, "oracle", True, None, "stand-in",
                                  position_error_mm=0.0, axis_error_deg=1.0).to_json()))
    with monkeypatch.context() as m:
        _fill_disk(m, "results.jsonl", room=int(2.5 * line))  # two lines and a torn third
        assert main([*RUN, "--episodes", "5", "--seed", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {out}/results.jsonl: No space left on device" in err
    assert f"--resume {out}" in err and len(_messages(err)) == 1 and "Traceback" not in err
    assert len(runner_mod.read_results(out / "results.jsonl")[0]) == 2

    assert main(["run", "--resume", str(out)]) == 0
    assert "resuming" in capsys.readouterr().out
    assert _seeds(out / "results.jsonl") == [0, 1, 2, 3, 4]
    assert _strict((out / "summary.json").read_text())["scenarios"]["all"]["episodes"] == 5


def test_a_full_disk_while_writing_the_summary_is_one_line_and_resumable(stand_in, monkeypatch,
                                                                         tmp_path, capsys):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        _fill_disk(m, "summary")
        assert main([*RUN, "--episodes", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and f"--resume {out}" in err
    assert len(_messages(err)) == 1 and "Traceback" not in err
    assert not (out / "summary.json").exists()
    assert main(["run", "--resume", str(out)]) == 0
    assert _strict((out / "summary.json").read_text())["scenarios"]["all"]["episodes"] == 2


def test_a_full_disk_while_drawing_a_plot_is_a_warning(stand_in, monkeypatch, tmp_path,
                                                       capsys):
    def full(out, records):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(fetch_tasks.plots, "write_plots", full)
    assert main([*RUN, "--episodes", "1", "--out", str(tmp_path / "run")]) == 0
    err = capsys.readouterr().err
    assert "warning: could not draw the plots (OSError: [Errno 28] No space left on device)" \
        in err and len(_messages(err)) == 1


# --- bounded plans and honest messages -----------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=-10, max_value=10 ** 12))
def test_episode_counts_above_the_maximum_are_refused(n):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            args = _parser().parse_args(["run", "--episodes", str(n)])
        except SystemExit as stop:
            assert stop.code == 2
            assert not 1 <= n <= MAX_EPISODES
            if n > MAX_EPISODES:
                assert f"at most {MAX_EPISODES:,} episodes per scenario" in err.getvalue()
            return
    assert 1 <= args.episodes == n <= MAX_EPISODES


def test_the_maximum_is_in_the_help():
    parser = build_parser()
    run = parser._subparsers._group_actions[0].choices["run"]
    assert f"at most {MAX_EPISODES:,}" in " ".join(run.format_help().split())


def test_a_folder_without_results_is_not_said_to_hold_results(stand_in, tmp_path, capsys):
    (tmp_path / "config.json").write_text("")
    (tmp_path / "notes.txt").write_text("mine")
    assert main([*RUN, "--episodes", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "already holds results" not in err
    assert f"{tmp_path} holds no results but is not empty (config.json (empty), notes.txt)" \
        in err
    (tmp_path / "results.jsonl").write_text(json.dumps(Outcome(
        "nominal", 0, "oracle", True, None, "").to_json()) + "\n")
    assert main([*RUN, "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert f"{tmp_path} already holds results (1 episode in results.jsonl)" \
        in capsys.readouterr().err
