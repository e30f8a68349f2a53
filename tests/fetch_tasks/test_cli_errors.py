"""The library's errors carry fields; the CLI says them in the command's flags."""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import pytest

from fetch_tasks.cli import build_parser
from fetch_tasks.cli.errors import explain
from fetch_tasks.runner import RunIncompleteError
from perception.checkpoint import WeightsNotFoundError
from perception.shards import DatasetIncompleteError, DatasetOptionsError
from sim.errors import OutDirError, ParameterError, ResumeError
from sim.workers import WorkerDiedError


def _args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(list(argv))


@pytest.mark.parametrize("exc", [
    OutDirError("m", path=Path("o"), reason="in_use"),
    ParameterError("m", key="detector_threshold", value=2.0, allowed=(0.0, 1.0)),
    ResumeError("m", path=Path("o"), reason="damaged"),
    RunIncompleteError("m", out_dir=Path("o"), worker_died=True),
    DatasetOptionsError("m", path=Path("d"), found={"n_wrist": 2}, asked={"n_wrist": 4}),
    DatasetIncompleteError("m", path=Path("d"), unfinished=["nominal-0000031-0000034"]),
    WorkerDiedError("m", unfinished=[3, 5]),
    WeightsNotFoundError("m", path=Path("w.pt"), what="detector"),
])
def test_fields_survive_a_worker_process(exc):
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is type(exc) and vars(back) == vars(exc) and str(back) == "m"


def test_a_parameter_error_is_a_value_error_named_by_its_flag():
    exc = ParameterError("min_pose_confidence must be in [0, 1], got 2", key="min_pose_confidence")
    assert isinstance(exc, ValueError)
    assert explain(exc, _args("run")) == f"--min-pose-confidence: {exc}"


def test_missing_weights_name_the_flag_that_gave_them():
    exc = WeightsNotFoundError("detector weights w.pt not found", path=Path("w.pt"),
                               what="detector")
    assert explain(exc, _args("run")).endswith("omit --detector-weights for the shipped ones")
    pose = _args("eval", "pose", "--bop", "b")
    assert explain(exc, pose).endswith("omit --detector-weights for the shipped ones")
    assert explain(exc, _args("eval", "detector")).endswith("omit --weights for the shipped ones")


def test_a_dataset_made_otherwise_names_the_flags_that_differ():
    exc = DatasetOptionsError("m", path=Path("d"), found={"kind": "keypoints", "n_wrist": 2,
                                                          "jitters": 2},
                              asked={"kind": "keypoints", "n_wrist": 4, "jitters": 2})
    text = explain(exc, _args("dataset", "keypoints", "--seeds", "0:1", "--out", "d"))
    assert "with the same --wrist-views, or choose another --out" in text
    other_kind = DatasetOptionsError("m", path=Path("d"), found={"kind": "keypoints"},
                                     asked={"kind": "detector"})
    text = explain(other_kind, _args("dataset", "detector", "--seeds", "0:1", "--out", "d"))
    assert text.endswith("({'kind': 'keypoints'}); choose another --out")


def test_a_dataset_whose_worker_died_says_how_to_go_on():
    exc = DatasetIncompleteError("a worker process died; ...", path=Path("d"),
                                 unfinished=["nominal-0000031-0000034"])
    text = explain(exc, _args("dataset", "detector", "--seeds", "0:1", "--out", "d"))
    assert text == ("a worker process died; ...: run the same command again (with "
                    "--workers 1 to see which scene crashes)")


def test_a_busy_out_folder_says_what_force_and_resume_do():
    exc = OutDirError("o holds results", path=Path("o"), reason="not_empty")
    assert explain(exc, _args("render")).endswith("pass --force to overwrite it")
    assert explain(exc, _args("dataset", "keypoints", "--seeds", "0:1", "--out", "o")).endswith(
        "pass --force to replace its results")
    assert explain(exc, _args("tolerance")).endswith("`--resume o` finishes it")
    assert explain(exc, _args("sweep")).endswith("`--resume o` finishes it")
    assert explain(exc, _args("run")).endswith("`--resume o` finishes it")
    stopped = RunIncompleteError("cannot write o/results.jsonl", out_dir=Path("o"))
    for command in ("run", "sweep", "tolerance"):  # each names its own --resume
        assert explain(stopped, _args(command)).endswith(
            f": once fixed, `fetchbench {command} --resume o` runs the rest")
    died = RunIncompleteError("a worker process died", out_dir=Path("o"), worker_died=True)
    assert "`fetchbench tolerance --resume o` to run the rest" in explain(died,
                                                                         _args("tolerance"))
