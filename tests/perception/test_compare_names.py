"""``fetchbench eval compare``'s report names: no report overwrites another's."""

from __future__ import annotations

from pathlib import Path

from perception.keypoints.compare import report_names


def test_models_of_one_kind_get_their_checkpoint_s_name():
    assert report_names([("heatmap", "axis", Path("runs/a/heatmap-axis.pt")),
                         ("color", "axis", Path("runs/a/color-axis.pt")),
                         ("heatmap", "axis", Path("perception/weights/keypoints.pt"))]) == \
        ["heatmap-axis-heatmap-axis", "color-axis", "heatmap-axis-keypoints"]


def test_one_stem_twice_is_numbered():
    names = report_names([("heatmap", "axis", Path("a/k.pt")), ("heatmap", "axis", Path("b/k.pt"))])
    assert len(set(names)) == 2


def test_a_model_without_a_checkpoint_is_written_as_null(tmp_path, monkeypatch):
    import json
    from types import SimpleNamespace

    from perception.keypoints import compare as cmp

    report = {"model": {"representation": "heatmap", "scheme": "axis"}}
    monkeypatch.setattr(cmp, "evaluate", lambda model, crops, progress: dict(report))
    monkeypatch.setattr(cmp, "figure", lambda *a, **k: None)
    monkeypatch.setattr(cmp, "table_markdown", lambda reports: "")
    model = SimpleNamespace(config=SimpleNamespace(representation="heatmap", scheme="axis"),
                            path=None)
    cmp.compare([model], crops=None, out_dir=tmp_path, progress=False, figure_samples=(0,))
    assert json.loads((tmp_path / "eval_heatmap-axis.json").read_text())["weights"] is None
