"""fetchbench sweep: a grid of paired conditions on the run's runner."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sim
from fetch_tasks.cli import main
from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.records import Outcome
from fetch_tasks.sweep import SweepPlan, parse_vary, summarise
from sim.errors import ScenarioError
from sim.scene import build_scene


@pytest.fixture(scope="module")
def nominal():
    return sim.load_scenario("nominal")


def test_vary_takes_short_keys_ranges_and_fixes_range_keys(nominal):
    f = parse_vary("sun=10,30", nominal)
    assert f.key == "sun.elevation_deg" and f.values == ([10, 10], [30, 30])
    assert f.label(f.values[0]) == "10"
    g = parse_vary("tubes.region_x_m=1.0:1.2,1.5:1.7", nominal)
    assert g.values == ([1.0, 1.2], [1.5, 1.7]) and g.label(g.values[1]) == "1.5:1.7"


@pytest.mark.parametrize("text, words", [
    ("sun", "expected KEY=V1,V2"),
    ("sun.nope=1", "has no key 'sun.nope'"),
    ("sun=1,1", "given twice"),
    ("tubes=1", "is a group of keys"),
    ("dust=7", "tubes.dust"),
])
def test_a_bad_vary_names_the_key(nominal, text, words):
    with pytest.raises(ScenarioError, match=words):
        parse_vary(text, nominal)


def test_cells_are_every_combination_on_the_same_scenes(nominal):
    plan = SweepPlan(nominal, (parse_vary("sun=10,60", nominal),
                               parse_vary("dust=0,0.5", nominal)), 2, 100000,
                     EstimatorConfig("oracle"))
    cells = plan.cells()
    assert [c.name for c in cells][:2] == ["nominal[sun.elevation_deg=10,tubes.dust=0]",
                                          "nominal[sun.elevation_deg=10,tubes.dust=0.5]"]
    assert len(cells) == 4 and len(plan.specs()) == 8
    a, b = (build_scene(c.scenario, 100003) for c in (cells[0], cells[3]))
    assert np.allclose(a.tubes[0].T_world_tube_rest, b.tubes[0].T_world_tube_rest)
    assert a.scenario.sun.elevation_deg != b.scenario.sun.elevation_deg
    with pytest.raises(ScenarioError, match="more than 200"):
        SweepPlan(nominal, (parse_vary("sun=" + ",".join(map(str, range(5, 20))), nominal),
                            parse_vary("dust=" + ",".join(f"0.{i:02d}" for i in range(15)),
                                       nominal)), 1, 0, EstimatorConfig("oracle"))


def test_summary_pools_each_factor_over_the_others(nominal):
    plan = SweepPlan(nominal, (parse_vary("sun=10,60", nominal),
                               parse_vary("dust=0,0.5", nominal)), 1, 0,
                     EstimatorConfig("oracle"))
    records = [Outcome(c.name, 0, "oracle", i != 3, None if i != 3 else "missed", "",
                       position_error_mm=float(i)) for i, c in enumerate(plan.cells())]
    s = summarise(plan, records)
    assert [r["successes"] for r in s["by_factor"]["sun.elevation_deg"]] == [2, 1]
    assert [r["successes"] for r in s["by_factor"]["tubes.dust"]] == [2, 1]
    assert s["cells"][3]["failures"] == {"missed": 1}


def test_the_command_runs_writes_and_resumes(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "--estimator", "oracle", "--vary", "sun=15,60", "--episodes", "1",
                 "--seed", "100000", "--workers", "1", "--out", str(out)]) == 0
    records = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert [r["scenario"] for r in records] == ["nominal[sun.elevation_deg=15]",
                                                "nominal[sun.elevation_deg=60]"]
    summary = json.loads((out / "sweep_summary.json").read_text())
    assert summary["by_factor"]["sun.elevation_deg"][0]["episodes"] == 1
    assert (out / "sweep_sun_elevation_deg.png").is_file() and (out / "sweep.md").is_file()
    capsys.readouterr()
    assert main(["sweep", "--resume", str(out)]) == 0
    assert "2 of 2 episodes finished" in capsys.readouterr().out
    assert main(["sweep", "--resume", str(out), "--episodes", "3"]) == 2
    assert main(["sweep", "--vary", "sun=10", "--estimator", "nope",
                 "--out", str(tmp_path / "x")]) == 2
    assert "--estimator nope" in capsys.readouterr().err and not (tmp_path / "x").exists()
