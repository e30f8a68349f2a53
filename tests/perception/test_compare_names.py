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
