"""fetchbench compare: a leaderboard on the episodes runs share, with paired tests."""

from __future__ import annotations

import json

import pytest

from fetch_tasks.cli import main
from fetch_tasks.compare import CompareError, leaderboard, load_runs, mcnemar_p


def _record(scenario, seed, estimator, success, pos=2.0, axis=1.0, wrist=None):
    return {"scenario": scenario, "seed": seed, "estimator": estimator, "success": success,
            "failure": None if success else "missed", "detail": "", "position_error_mm": pos,
            "axis_error_deg": axis, "navcam_position_error_mm": pos + 1,
            "navcam_axis_error_deg": 179.0, "wrist_position_error_mm": wrist,
            "wrist_axis_error_deg": None, "wrist_looks": 1,
            "timings": {"navcam_perception_s": 0.5, "wrist_perception_s": 0.2,
                        "total_s": 5.0}}


def _write(folder, records):
    folder.mkdir(parents=True)
    (folder / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return folder


@pytest.fixture
def two_runs(tmp_path):
    seeds = range(100, 120)
    a = [_record("nominal", s, "learned", True) for s in seeds] + \
        [_record("dusty", s, "learned", s % 2 == 0) for s in seeds]
    b = [_record("nominal", s, "classical", s < 110, pos=9.0) for s in seeds] + \
        [_record("dusty", s, "classical", s % 2 == 0, pos=9.0) for s in seeds] + \
        [_record("dusty", 999, "classical", True)]  # played by b only: left out
    return _write(tmp_path / "a", a), _write(tmp_path / "b", b)


def test_the_leaderboard_counts_only_shared_episodes_and_pairs_them(two_runs):
    board = leaderboard(load_runs(list(two_runs)))
    assert board["shared_episodes"] == 40
    assert board["success"]["learned"]["nominal"]["successes"] == 20
    assert board["success"]["classical"]["nominal"]["successes"] == 10
    assert board["success"]["classical"]["all"]["episodes"] == 40
    pair = board["paired"][0]
    assert (pair["a_only"], pair["b_only"]) == (10, 0)
    assert pair["mcnemar_p"] == pytest.approx(2 * 0.5 ** 10, abs=1e-4)
    assert pair["difference_points"] == 25.0
    st = board["stages"]["classical"]
    assert st["grasped"]["position_mm"]["median"] == 9.0
    assert st["navcam"]["axis_deg"]["median"] == 1.0  # sign-free: 179 deg is a flip, 1 deg
    assert st["wrist"]["position_mm"]["n"] == 0
    assert board["time_s"]["learned"]["wrist_look"]["median"] == 0.2


def test_mcnemar_is_exact_and_symmetric():
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(7, 0) == pytest.approx(0.015625)
    assert mcnemar_p(3, 5) == mcnemar_p(5, 3)


def test_two_runs_of_one_estimator_go_by_their_folders(tmp_path):
    recs = [_record("nominal", 1, "oracle", True)]
    runs = load_runs([_write(tmp_path / "x", recs), _write(tmp_path / "y", recs)])
    assert [r.label for r in runs] == ["oracle (x)", "oracle (y)"]


def test_runs_that_cannot_be_compared_say_why(tmp_path):
    with pytest.raises(CompareError) as info:
        load_runs([tmp_path / "missing"])
    assert info.value.reason == "no_results"
    a = _write(tmp_path / "a", [_record("nominal", 1, "learned", True)])
    b = _write(tmp_path / "b", [_record("nominal", 2, "oracle", True)])
    with pytest.raises(CompareError) as info:
        leaderboard(load_runs([a, b]))
    assert info.value.reason == "no_shared"
    mixed = _write(tmp_path / "m", [_record("nominal", 1, "learned", True),
                                    _record("nominal", 1, "oracle", True)])
    with pytest.raises(CompareError) as info:
        load_runs([mixed])
    assert info.value.reason == "mixed"


def test_the_command_prints_and_writes_tables_and_a_plot(two_runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", *map(str, two_runs), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| learned | classical | 10 | 0 | +25 |" in text
    assert (out / "compare.md").read_text().startswith("40 shared episodes")
    assert json.loads((out / "compare.json").read_text())["shared_episodes"] == 40
    assert (out / "compare.png").stat().st_size > 10_000
    assert main(["compare", str(tmp_path / "nowhere")]) == 2
    assert "no results.jsonl" in capsys.readouterr().err
