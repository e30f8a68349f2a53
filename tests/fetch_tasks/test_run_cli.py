"""`fetchbench run` and `fetchbench tolerance`: files, determinism, refusing to overwrite."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import pytest

from fetch_tasks.cli import main
from fetch_tasks.metrics import wilson_interval


def _records(path):
    out = []
    for line in path.read_text().splitlines():
        r = json.loads(line)
        r.pop("timings")
        out.append(r)
    return out


@pytest.mark.parametrize("n", range(1, 101))
def test_wilson_interval_is_scipys_and_exact_at_the_ends(n):
    from scipy.stats import binomtest

    for k in (0, n // 2, n):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-12)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert wilson_interval(0, n)[0] == 0.0
    assert wilson_interval(n, n)[1] == 1.0  # a hand-written formula gave 0.9999999999999999


def test_success_plot_draws_runs_that_never_failed_or_always_failed(tmp_path):
    from fetch_tasks.plots import compare_success
    from fetch_tasks.records import Outcome

    runs = {f"run {n}": [Outcome(s, 0, f"run {n}", ok, None if ok else "missed", "")
                         for s in ("a", "b") for ok in [s == "a"] * n] for n in (4, 10, 19, 33)}
    compare_success(runs, tmp_path / "s.png")  # matplotlib refused a -1e-16 error bar here
    assert (tmp_path / "s.png").stat().st_size > 1000


def test_a_plot_that_fails_loses_nothing_and_the_run_succeeds(tmp_path, capsys, monkeypatch):
    import fetch_tasks.plots

    def broken(*_a, **_k):
        raise RuntimeError("no plots today")

    monkeypatch.setattr(fetch_tasks.plots, "write_plots", broken)
    monkeypatch.setattr(fetch_tasks.plots, "compare_success", broken)
    first = tmp_path / "first"
    assert main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
                 "--out", str(first)]) == 0
    err = capsys.readouterr().err
    assert "warning: could not draw the plots (RuntimeError: no plots today)" in err
    for name in ("config.json", "results.jsonl", "summary.json", "summary.md"):
        assert (first / name).stat().st_size > 0
    assert main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
                 "--out", str(tmp_path / "second"), "--compare", str(first)]) == 0
    captured = capsys.readouterr()
    assert "warning: could not draw the comparison" in captured.err
    assert "| nominal | 1 |" in captured.out


def test_compare_and_rerun_are_checked_before_the_first_episode(tmp_path, capsys):
    out = tmp_path / "r"
    base = ["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
            "--out", str(out)]
    assert main([*base, "--compare", str(tmp_path / "nothing")]) == 2
    assert "--compare" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main([*base, "--rerun", str(tmp_path / "file" / "r.rrd")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert not out.exists()  # refused before the output folder was made


def test_run_writes_results_and_summary_and_is_deterministic(tmp_path, capsys):
    args = ["run", "--estimator", "oracle", "--scenario", "nominal", "--scenario", "multi_tube",
            "--episodes", "2",
            "--seed", "700"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    assert "| nominal | 2 |" in printed
    a, b = _records(tmp_path / "a" / "results.jsonl"), _records(tmp_path / "b" / "results.jsonl")
    assert a == b  # same seeds, same outcomes, same order: whatever the worker count
    assert [(r["scenario"], r["seed"]) for r in a] == [
        ("nominal", 700), ("nominal", 701), ("multi_tube", 700), ("multi_tube", 701)]
    for r in a:
        assert {"scenario", "seed", "success", "failure", "position_error_mm",
                "axis_error_deg"} <= set(r)
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())["scenarios"]
    for name in ("nominal", "multi_tube", "all"):
        s = summary[name]
        assert {"episodes", "successes", "success_rate", "ci95"} <= set(s)
        assert s["ci95"][0] <= s["success_rate"] <= s["ci95"][1]
    assert (tmp_path / "a" / "summary.md").read_text().startswith("# fetchbench run")


@pytest.mark.renderer
def test_learned_run_is_the_same_with_one_or_two_workers(tmp_path):
    """The default estimator on two workers, each loading its own weights and renderer,
    gives the records of one process: those test_one_loop_records stores and plays again
    in its own process (as ``--workers 1`` plays them), to the perception log's digits
    where this machine is the records' platform (:func:`mismatches`)."""
    from tests.fetch_tasks.test_one_loop_records import mismatches, stored_record, trim

    assert main(["run", "--scenario", "occluded", "--episodes", "2", "--seed", "1004",
                 "--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    lines = [json.loads(x) for x in (tmp_path / "b" / "results.jsonl").read_text().splitlines()]
    assert [mismatches(trim(r), stored_record({"kind": "learned"}, "occluded", seed))
            for r, seed in zip(lines, (1004, 1005), strict=True)] == [{}, {}]
    assert all(r["estimator"] == "learned" and r["perception"] for r in lines)
    # Scoring against the truth is timed apart from the estimator's stages and the pickup.
    for t in (r["timings"] for r in lines):
        parts = ("build_s", "reset_s", "estimate_s", "pickup_s", "scoring_s")
        assert 0 < t["scoring_s"] and sum(t[k] for k in parts) <= t["total_s"] + 0.01, t


def test_run_refuses_to_overwrite_and_checks_options(tmp_path, capsys):
    out = tmp_path / "r"
    once = ["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
            "--out", str(out)]
    assert main(once) == 0
    assert main(once) == 2
    assert "already holds results" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--oracle-noise", "five", "--out", str(tmp_path / "x")])
    assert "POS_MM,AXIS_DEG" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--episodes", "0"])


def test_tolerance_map_files_and_trend(tmp_path):
    out = tmp_path / "tol"
    assert main(["tolerance", "--scenario", "nominal", "--episodes", "2", "--seed", "800",
                 "--directions", "up,across", "--position-mm", "0,45", "--axis-deg", "10",
                 "--height-mm", "0,30", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "tolerance.csv")))
    # across: 2 position errors x 1 axis error; up: 2 height errors x axis 0 only
    cells = {(r["direction"], float(r["position_mm"]), float(r["axis_deg"])): r for r in rows}
    assert sorted(cells) == [("across", 0.0, 10.0), ("across", 45.0, 10.0),
                             ("up", 0.0, 0.0), ("up", 30.0, 0.0)]
    assert all(r["episodes"] == "2" for r in rows)
    rate = {k[:2]: float(r["success_rate"]) for k, r in cells.items()}
    assert rate[("across", 0.0)] == 1.0
    assert rate[("across", 45.0)] == 0.0  # beyond the open jaws
    assert rate[("up", 0.0)] == 1.0
    assert rate[("up", 30.0)] == 0.0  # the pads close above a 16 mm tube
    attempts = [json.loads(line) for line in open(out / "attempts.jsonl")]
    assert {(a["direction"], a["seed"]) for a in attempts if a["position_mm"] == 30.0} == \
        {("up", 800), ("up", 801)}
    plan = json.loads((out / "tolerance.json").read_text())
    assert plan["grid"]["directions"] == ["up", "across"]
    assert plan["grid"]["height_mm"] == [0.0, 30.0]
    assert len((out / "results.jsonl").read_text().splitlines()) == len(attempts) == 8
    assert (out / "tolerance.png").stat().st_size > 10_000


def test_tolerance_resumes_a_killed_map_to_the_same_cells(tmp_path):
    out = tmp_path / "tol"
    argv = ["tolerance", "--episodes", "2", "--seed", "800", "--directions", "along",
            "--position-mm", "0,45", "--axis-deg", "0", "--workers", "1"]
    assert main([*argv, "--out", str(out)]) == 0
    whole = (out / "tolerance.csv").read_text()
    lines = (out / "results.jsonl").read_text().splitlines()
    (out / "results.jsonl").write_text("\n".join(lines[:1]) + "\n")  # killed after one
    assert main(["tolerance", "--resume", str(out), "--episodes", "3"]) == 2  # its plan stands
    assert main(["tolerance", "--resume", str(out)]) == 0
    assert (out / "tolerance.csv").read_text() == whole
    assert _records(out / "results.jsonl") == [
        {k: v for k, v in json.loads(line).items() if k != "timings"} for line in lines]


def test_a_tolerance_attempt_that_raises_is_an_error_row_not_the_end(tmp_path, monkeypatch):
    import fetch_tasks.resources as resources
    from sim.scene import build_scene

    def build(scenario, seed):
        if seed == 801:
            raise RuntimeError("a scene that cannot be built")
        return build_scene(scenario, seed)

    monkeypatch.setattr(resources, "build_scene", build)
    out = tmp_path / "tol"
    assert main(["tolerance", "--episodes", "2", "--seed", "800", "--directions", "across",
                 "--position-mm", "0", "--axis-deg", "0", "--workers", "1",
                 "--out", str(out)]) == 0
    (row,) = csv.DictReader(open(out / "tolerance.csv"))
    assert (row["episodes"], row["successes"], row["errors"]) == ("1", "1", "1")
    failures = [json.loads(line)["failure"] for line in open(out / "attempts.jsonl")]
    assert sorted(map(str, failures)) == ["None", "error"]


@pytest.mark.renderer
def test_a_reused_world_plays_every_attempt_as_a_fresh_one(tmp_path):
    import sim
    from fetch_tasks.episode import EstimatorConfig
    from fetch_tasks.runner import EpisodeSpec, run_episodes

    scenario = sim.load_scenario("nominal")
    configs = [EstimatorConfig("oracle", 20.0, 0.0, "across"), EstimatorConfig("oracle"),
               EstimatorConfig("oracle", ground="perceived"), EstimatorConfig("oracle")]
    records = {}
    for reuse in (False, True):
        specs = [EpisodeSpec(scenario, 800, c, reuse_world=reuse) for c in configs]
        records[reuse] = [replace(r, timings={}) for r in
                          run_episodes(specs, tmp_path / str(reuse), progress=False)]
    assert records[True] == records[False]
    assert records[True][1] == records[True][3]  # the same attempt after others


def test_tolerance_z_row_alone_draws_its_figure(tmp_path):
    out = tmp_path / "tol"
    assert main(["tolerance", "--episodes", "1", "--seed", "800", "--directions", "down",
                 "--height-mm", "0", "--height-axis-deg", "0,10", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "tolerance.csv")))
    assert [(r["direction"], r["position_mm"], r["axis_deg"]) for r in rows] == \
        [("down", "0.0", "0.0"), ("down", "0.0", "10.0")]
    assert (out / "tolerance.png").stat().st_size > 5_000


def test_a_render_profile_is_kept_in_the_plan_and_resume_refuses_another(tmp_path, capsys):
    out = tmp_path / "fast"
    assert main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
                 "--seed", "800", "--render-profile", "fast", "--out", str(out)]) == 0
    (config,) = json.loads((out / "config.json").read_text())["scenario_configs"]
    assert config["render"] == {"profile": "fast", "shadow_size": 1024, "msaa_samples": 0}
    assert config["terrain"]["resolution_m"] == 0.06 and config["name"] == "nominal"
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--render-profile", "full"]) == 2
    assert "drop --render-profile" in capsys.readouterr().err
