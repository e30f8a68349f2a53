"""The typed record of an episode: a ``results.jsonl`` line read back is the same record,
and written again it is the same line; older lines read with the defaults."""

from __future__ import annotations

import json

import numpy as np

from fetch_tasks.records import CameraDetections, NavcamLog, Outcome, PerceptionLog, WristLook
from perception.estimate import TubeEstimate

ESTIMATE = TubeEstimate(np.array([1.3, 0.1, 0.02]), np.array([1.0, 0.2, 0.0]), 0.8,
                        "navcam_stereo", {}, np.diag([1e-6, 2e-6, 4e-6]),
                        np.diag([0.0, 1e-3, 1e-3])).to_json()
USED = {"camera": "navcam_left", "box_xyxy": [1.0, 2.0, 30.0, 9.0], "score": 0.9,
        "keypoints_uv": [[1.5, 2.5]], "keypoint_confidence": [0.9], "pnp": True,
        "pose_confidence": 0.7}


def _record() -> Outcome:
    nav = {"navcam_left": CameraDetections(2, ("tube_0", "tube_1"), ("tube_0",), USED),
           "navcam_right": CameraDetections(0, ("tube_0",), ())}
    wrist = (WristLook(ESTIMATE, 3, {"wrist": CameraDetections(1, ("tube_0",), ("tube_0",))}),
             WristLook(None, 0, {"wrist": CameraDetections(0, (), ())}))
    return Outcome("nominal", 5, "learned", True, None, "lifted", ground="perceived",
                   n_tubes=2, true_centre=[1.3, 0.1, 0.02], position_error_mm=1.25,
                   timings={"total_s": 3.5}, navcam_detected=True, wrist_looks=2,
                   wrist_detected=True, estimate_source="wrist",
                   perception=PerceptionLog(NavcamLog((ESTIMATE,), nav), wrist))


def test_a_record_read_back_writes_the_same_line():
    record = _record()
    line = json.dumps(record.to_json())
    back = Outcome.from_json(json.loads(line))
    assert back == record
    assert json.dumps(back.to_json()) == line
    assert back.perception.wrist[0].detections["wrist"].tubes_found == ("tube_0",)
    assert back.perception.navcam.tube_estimates()[0].source == "navcam_stereo"
    assert back.perception.wrist[1].tube_estimate() is None


def test_the_perception_log_is_written_as_the_plain_dicts_were():
    p = _record().to_json()["perception"]
    assert list(p) == ["navcam", "wrist"]
    assert list(p["navcam"]) == ["estimates", "detections"]
    assert p["navcam"]["detections"]["navcam_left"] == {
        "n_detections": 2, "tubes_in_view": ["tube_0", "tube_1"], "tubes_found": ["tube_0"],
        "used": USED}
    assert p["wrist"][1] == {"estimate": None, "n_estimates": 0, "detections": {
        "wrist": {"n_detections": 0, "tubes_in_view": [], "tubes_found": [], "used": None}}}
    # No NavCam stage scored (and no detections): as the scorer's empty dict was.
    assert PerceptionLog().to_json() == {"navcam": {}, "wrist": []}
    assert PerceptionLog.from_json({"navcam": {}, "wrist": []}) == PerceptionLog()


def test_an_older_line_takes_the_defaults_and_unknown_keys_are_dropped():
    old = {"scenario": "nominal", "seed": 3, "estimator": "oracle", "success": False,
           "failure": "missed", "detail": "slipped", "retired_field": 1}
    record = Outcome.from_json(old)
    assert record.ground is None and record.timings == {} and record.perception is None
    assert "retired_field" not in record.to_json()
    assert list(record.to_json()) == list(_record().to_json())
