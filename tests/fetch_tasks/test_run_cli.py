"""`fetchbench run` and `fetchbench tolerance`: files, determinism, refusing to overwrite."""

from __future__ import annotations

import csv
import json

import pytest

from fetch_tasks.cli import main
from fetch_tasks.runner import wilson_interval


def _records(path):
    out = []
    for line in path.read_text().splitlines():
        r = json.loads(line)
        r.pop("timings")
        out.append(r)
    return out


@pytest.mark.parametrize(("k", "n"), [(10, 10), (5, 10), (0, 7), (19, 20), (47, 50)])
def test_wilson_interval_matches_scipy(k, n):
    from scipy.stats import binomtest

    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-7)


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


def test_learned_run_is_the_same_with_one_or_two_workers(tmp_path):
    # The default estimator: each worker loads its own weights and renderer.
    args = ["run", "--scenario", "occluded", "--episodes", "2", "--seed", "1005"]
    assert main([*args, "--out", str(tmp_path / "a"), "--workers", "1"]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    a, b = _records(tmp_path / "a" / "results.jsonl"), _records(tmp_path / "b" / "results.jsonl")
    assert a == b
    assert all(r["estimator"] == "learned" and r["perception"] for r in a)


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
                 "--position-mm", "0,45", "--axis-deg", "0", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "tolerance.csv")))
    assert len(rows) == 4  # 2 directions x 2 position errors x 1 axis error
    rate = {(r["direction"], float(r["position_mm"])): float(r["success_rate"]) for r in rows}
    assert rate[("across", 0.0)] == 1.0
    assert rate[("across", 45.0)] == 0.0  # beyond the open jaws
    assert (out / "tolerance.png").stat().st_size > 10_000
