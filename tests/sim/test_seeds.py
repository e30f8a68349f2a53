"""The seed protocol: one table in code and in docs/seeds.md, and the warnings it drives."""

from __future__ import annotations

from pathlib import Path

from fetch_tasks.cli import main
from sim.seeds import REPORT_SEED, SEED_RANGES, purpose_of, report_seed_warning, table_markdown

ROOT = Path(__file__).resolve().parents[2]


def test_the_ranges_do_not_overlap_and_the_doc_holds_the_table():
    ranges = sorted(SEED_RANGES.values(), key=lambda r: r.start)
    for a, b in zip(ranges, ranges[1:], strict=False):
        assert a.stop <= b.start, (a, b)
    assert table_markdown() in (ROOT / "docs" / "seeds.md").read_text()
    assert purpose_of(0) == "train" and purpose_of(REPORT_SEED) == "report"
    assert purpose_of(150_000) == "dev" and purpose_of(500_000) is None


def test_report_seeds_are_flagged_and_others_are_not():
    assert report_seed_warning([(0, 96), (100_000, 100_040)], "x") is None
    text = report_seed_warning([(0, 10), (999_990, 1_000_005)], "this dataset")
    assert "this dataset uses seeds 999990:1000005" in text and "docs/seeds.md" in text


def test_dataset_commands_warn_on_report_seeds(tmp_path, capsys):
    out = tmp_path / "d"
    main(["dataset", "keypoints", "--seeds", f"{REPORT_SEED}:{REPORT_SEED + 1}", "--scenarios",
          "nominal", "--wrist-views", "1", "--jitters", "1", "--workers", "1", "--out",
          str(out)])
    err = capsys.readouterr().err
    assert "include report seeds" in err
    main(["dataset", "keypoints", "--seeds", "3:4", "--scenarios", "nominal", "--wrist-views",
          "1", "--jitters", "1", "--workers", "1", "--out", str(tmp_path / "e")])
    assert "report seeds" not in capsys.readouterr().err


def test_fetchbench_seeds_prints_the_table(capsys):
    assert main(["seeds"]) == 0
    assert table_markdown() in capsys.readouterr().out
