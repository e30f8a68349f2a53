"""The shipped keypoint weights work on scenes the training never saw (test seeds 290,000+)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.defaults import KEYPOINT_WEIGHTS
from perception.keypoints.model import KeypointModel
from perception.pose import model_points, pose_errors, solve_pnp

# Held-out nominal reached 5.3 px and 5.8 mm (docs/keypoints.md); these bounds leave room
# for 3 scenes' noise and still fail on a broken or untrained model (~50 px, metres).
KP_MEDIAN_MAX_PX = 10.0
WRIST_POS_MEDIAN_MAX_MM = 15.0


@pytest.fixture(scope="module")
def crops(renderer):
    from fetch_tasks.views import wrist_look_qs
    from perception.keypoints.data import render_scene_crops

    recs = []
    for seed in (290001, 290002, 290003):
        recs += render_scene_crops("nominal", seed, renderer, wrist_poser=wrist_look_qs,
                                   n_wrist=3, jitters=1)
    return recs


def test_default_weights_load_and_are_small():
    assert KEYPOINT_WEIGHTS.is_file()
    assert KEYPOINT_WEIGHTS.stat().st_size < 5e6
    m = KeypointModel.load()
    assert (m.config.representation, m.config.scheme) == ("heatmap", "axis")


def test_shipped_model_finds_keypoints_and_poses_on_held_out_nominal(crops):
    m = KeypointModel.load()
    preds = m.predict(np.stack([r["rgb"] for r in crops]))
    kp_err = np.concatenate([np.linalg.norm(p.keypoints_uv - r["kp_axis"], axis=1)
                             for p, r in zip(preds, crops, strict=True)])
    mask_iou = [np.logical_and(p.mask, r["mask"]).sum()
                / max(np.logical_or(p.mask, r["mask"]).sum(), 1)
                for p, r in zip(preds, crops, strict=True)]
    assert np.median(mask_iou) > 0.8
    assert np.median(kp_err) < KP_MEDIAN_MAX_PX, np.median(kp_err)
    pts = model_points(m.geometry)
    pos = []
    for p, r in zip(preds, crops, strict=True):
        if r["camera"] != 2:
            continue
        est = solve_pnp(p.keypoints_uv, r["K"], m.p_tube, p.confidence, image_size=(128, 128))
        if est is not None:
            pos.append(pose_errors(est.T_cam_tube, r["T_cam_tube"], pts)["position_error_mm"])
    assert len(pos) >= 0.4 * sum(r["camera"] == 2 for r in crops)
    assert np.median(pos) < WRIST_POS_MEDIAN_MAX_MM, np.median(pos)
