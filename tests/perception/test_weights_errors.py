"""Weight files that are missing, truncated, foreign or of another architecture are explained."""

from __future__ import annotations

import pytest
import torch

from fetch_tasks.cli import main
from perception.checkpoint import WeightsError
from perception.detector.model import TubeDetector
from perception.keypoints.model import CHECKPOINT_FORMAT, KeypointModel
from perception.keypoints.unet import KeypointUNet, UNetConfig


def _ckpt(config: UNetConfig, state=None) -> dict:
    return {"format": CHECKPOINT_FORMAT, "version": 1, "config": config.to_json(),
            "state_dict": state if state is not None else KeypointUNet(config).state_dict(),
            "history": []}


def test_round_trip(tmp_path):
    cfg = UNetConfig.for_scheme("heatmap", "paper8", width=0.5)
    torch.save(_ckpt(cfg), tmp_path / "k.pt")
    m = KeypointModel.load(tmp_path / "k.pt")
    assert m.config == cfg and len(m.p_tube) == 8


@pytest.mark.parametrize("case,message", [
    ("missing", "not found"),
    ("truncated", "not a readable"),
    ("empty", "not a readable"),
    ("foreign", "not a fetchbench keypoint checkpoint"),
    ("architecture", "do not fit the keypoint U-Net"),
    ("pickle", "not a readable"),
])
def test_bad_weights(tmp_path, case, message, capsys):
    p = tmp_path / "w.pt"
    if case == "truncated":
        torch.save(_ckpt(UNetConfig.for_scheme("color", "axis")), p)
        p.write_bytes(p.read_bytes()[:5000])
    elif case == "empty":
        p.write_bytes(b"")
    elif case == "foreign":
        torch.save({"state_dict": {}}, p)
    elif case == "architecture":
        other = KeypointUNet(UNetConfig.for_scheme("color", "axis", width=0.5)).state_dict()
        torch.save(_ckpt(UNetConfig.for_scheme("color", "axis"), other), p)
    elif case == "pickle":
        import pickle

        class Evil:
            def __reduce__(self):
                return (print, ("code ran",))

        p.write_bytes(pickle.dumps(Evil()))
    with pytest.raises(WeightsError, match=message):
        KeypointModel.load(p)
    assert "code ran" not in capsys.readouterr().out  # loading never executes code
    assert main(["eval", "keypoints", "--weights", str(p), "--data", str(tmp_path / "d")]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["eval", "detector", "--weights", "EMPTY"],
                                  ["eval", "keypoints", "--weights", "EMPTY"],
                                  ["run", "--keypoint-weights", "EMPTY"],
                                  ["run", "--detector-weights", "EMPTY"]])
def test_an_empty_weights_file_is_one_line_not_a_traceback(tmp_path, capsys, argv):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(WeightsError, match=f"{empty} is not a readable fetchbench detector "
                                           "checkpoint"):
        TubeDetector.load(empty)
    argv = [str(empty) if a == "EMPTY" else a for a in argv]
    if argv[0] == "run":
        argv += ["--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{empty} is not a readable fetchbench" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_train_refuses_to_overwrite(tmp_path, capsys):
    (tmp_path / "k.pt").write_bytes(b"x")
    assert main(["train", "keypoints", "--data", str(tmp_path), "--out",
                 str(tmp_path / "k.pt")]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["dataset", "keypoints", "--help"],
                                  ["train", "keypoints", "--help"],
                                  ["eval", "keypoints", "--help"],
                                  ["eval", "compare", "--help"]])
def test_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0 and "usage" in capsys.readouterr().out


def test_train_reads_its_data_folders_seeds_and_warns_of_report_seeds(tmp_path, capsys):
    import json

    data = tmp_path / "crops"
    data.mkdir()
    (data / "dataset.json").write_text(json.dumps(
        {"kind": "keypoints", "seed_ranges": [[1_000_000, 1_000_010]]}))
    assert main(["train", "keypoints", "--data", str(data), "--out",
                 str(tmp_path / "k.pt")]) == 2  # the folder has no shards yet
    err = capsys.readouterr().err
    assert "report" in err and "1000000" in err.replace(",", ""), err
    assert "Traceback" not in err and "no shards" in err, err
