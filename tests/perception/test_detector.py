"""Stage 1: the detector's layers, box coding, NMS, letterbox, anchors, AP, weights, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.checkpoint import WeightsError
from perception.detector.boxes import Detection
from perception.detector.evaluate import coco_ap, match
from perception.detector.model import (
    CHECKPOINT_FORMAT,
    DetectorConfig,
    TinyYolo,
    TubeDetector,
    decode_outputs,
    encode_box,
    kmeans_anchors,
    letterbox,
    nms,
)
from sim.errors import ParameterError

# The paper's table at 416 x 416: (filters, output side) after each module.
PAPER_SHAPES = [(16, 208), (32, 104), (64, 52), (128, 26), (256, 13), (512, 13), (1024, 13),
                (256, 13), (512, 13)]


def test_layer_shapes_match_the_paper():
    net = TinyYolo(DetectorConfig(width=1.0, input_size=416))
    shapes = []
    x = torch.zeros(1, 3, 416, 416)
    mods = list(net.features)
    for k, m in enumerate(mods):
        x = m(x)
        ends_ckbm = isinstance(m, torch.nn.MaxPool2d)
        ends_ckb = isinstance(m, torch.nn.LeakyReLU) and (
            k + 1 == len(mods) or not isinstance(mods[k + 1], (torch.nn.MaxPool2d,
                                                              torch.nn.ZeroPad2d)))
        if ends_ckbm or ends_ckb:
            shapes.append((x.shape[1], x.shape[2]))
    assert shapes == PAPER_SHAPES
    assert [m.kernel_size for m in mods if isinstance(m, torch.nn.Conv2d)] == \
        [(3, 3)] * 7 + [(1, 1), (3, 3)]
    assert [m.stride for m in mods if isinstance(m, torch.nn.MaxPool2d)] == [2] * 5 + [1]
    assert net.head.kernel_size == (1, 1) and net.head.out_channels == 36
    out = net(torch.zeros(2, 3, 416, 416))
    assert out.shape == (2, 6, 13, 13, 6)
    # The width multiplier scales every layer but the 36-channel head.
    half = TinyYolo(DetectorConfig(width=0.5, input_size=320))
    assert half.config.filters() == tuple(f // 2 for f, _ in PAPER_SHAPES)
    assert half(torch.zeros(1, 3, 320, 320)).shape == (1, 6, 10, 10, 6)


def test_config_rejects_bad_sizes():
    with pytest.raises(ValueError, match="multiple of 32"):
        DetectorConfig(input_size=400)
    with pytest.raises(ValueError, match="6 anchors"):
        DetectorConfig(anchors=((1, 1),))


@pytest.mark.parametrize("box,anchor", [((37.0, 50.5, 61.0, 58.0), 3),
                                        ((300.2, 10.0, 412.0, 200.0), 5),
                                        ((0.5, 0.5, 4.0, 9.0), 0)])
def test_box_encode_decode_round_trip(box, anchor):
    anchors = torch.tensor(DetectorConfig().anchors)
    i, j, t = encode_box(np.array(box), tuple(anchors[anchor].tolist()))
    raw = torch.zeros(1, 6, 13, 13, 6)
    raw[0, anchor, i, j, :4] = torch.from_numpy(t).float()
    boxes, _ = decode_outputs(raw, anchors)
    np.testing.assert_allclose(boxes[0, anchor, i, j].numpy(), box, atol=1e-3)


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = np.array([[10, 10, 50, 30], [12, 11, 52, 31], [11, 9, 49, 29], [100, 100, 120, 140.]])
    scores = np.array([0.6, 0.9, 0.7, 0.5])
    keep = nms(boxes, scores, score_threshold=0.1, iou_threshold=0.45)
    assert keep.tolist() == [1, 3]
    assert nms(boxes, scores, score_threshold=0.8).tolist() == [1]
    assert nms(np.zeros((0, 4)), np.zeros(0)).tolist() == []


def test_letterbox_maps_boxes_back_to_the_frame():
    frame = np.zeros((960, 1280, 3), np.uint8)
    frame[400:440, 600:700] = 255
    img, scale, (px, py) = letterbox(frame, 416)
    assert img.shape == (416, 416, 3) and px == 0 and py == 52
    ys, xs = np.nonzero(img[..., 0] > 127)
    back = (np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]) - [px, py, px, py]) / scale
    np.testing.assert_allclose(back, [600, 400, 700, 440], atol=1 / scale)


def test_kmeans_anchors_find_the_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[5, 8], [12, 6], [10, 30], [40, 15], [30, 70], [90, 60.]])
    wh = np.concatenate([c * rng.uniform(0.95, 1.05, (50, 2)) for c in centres])
    found = kmeans_anchors(wh, seed=1)
    np.testing.assert_allclose(found, centres[np.argsort(centres.prod(1))], rtol=0.06)


def test_ap_on_a_hand_made_fixture():
    # Image 1: one tube, found (0.9), plus a false positive (0.8). Image 2: one tube found at
    # 0.7 and an ignored tube with a confident detection on it (neither TP nor FP).
    gts = [(np.array([[10, 10, 50, 30.]]), np.array([False])),
           (np.array([[100, 100, 140, 120.], [0, 0, 20, 20.]]), np.array([False, True]))]
    preds = [[Detection(np.array([10, 10, 50, 30.]), 0.9),
              Detection(np.array([200, 200, 240, 220.]), 0.8)],
             [Detection(np.array([101, 100, 140, 121.]), 0.7),
              Detection(np.array([2, 2, 12, 12.]), 0.95)]]
    r = coco_ap(gts, preds)
    # Ranked: TP, FP, TP -> precision 1 up to recall 0.5, 2/3 at recall 1 (101 points).
    assert r["ap50"] == pytest.approx((51 + 50 * 2 / 3) / 101, abs=1e-6)
    assert r["n_tubes"] == 2
    # At IoU 0.9 and above the shifted second box (IoU 0.905) fails from 0.95: AP@[.5:.95] lower.
    assert r["ap50_95"] < r["ap50"]
    # Perfect detections give 1; none give 0.
    perfect = [[Detection(g[0][0], 0.9)] for g in gts]
    assert coco_ap(gts, perfect)["ap50"] == pytest.approx(1.0)
    assert coco_ap(gts, [[], []])["ap50"] == 0.0
    found = match(gts[0][0], preds[0])
    assert found.tolist() == [True]


def test_bad_detector_weights(tmp_path):
    with pytest.raises(WeightsError, match="not found"):
        TubeDetector.load(tmp_path / "none.pt")
    torch.save({"format": "fetchbench-keypoints", "state_dict": {}}, tmp_path / "k.pt")
    with pytest.raises(WeightsError, match="not a fetchbench detector checkpoint"):
        TubeDetector.load(tmp_path / "k.pt")
    cfg = DetectorConfig(width=0.25)
    other = TinyYolo(DetectorConfig(width=0.5)).state_dict()
    torch.save({"format": CHECKPOINT_FORMAT, "config": cfg.to_json(), "state_dict": other},
               tmp_path / "w.pt")
    with pytest.raises(WeightsError, match="do not fit the tube detector"):
        TubeDetector.load(tmp_path / "w.pt")
    torch.save({"format": CHECKPOINT_FORMAT, "config": cfg.to_json(),
                "state_dict": TinyYolo(cfg).state_dict()}, tmp_path / "ok.pt")
    det = TubeDetector.load(tmp_path / "ok.pt")
    out = det.detect(np.zeros((480, 640, 3), np.uint8))
    assert isinstance(out, list) and all(isinstance(d, Detection) for d in out)


@pytest.mark.renderer
def test_tiny_training_on_rendered_frames_lowers_the_loss(tmp_path):
    from fetch_tasks.views import wrist_look_qs
    from perception.detector.data import generate, load
    from perception.detector.train import DetectorTrainOptions, train

    meta = generate(["nominal"], [11], tmp_path / "d", wrist_poser=wrist_look_qs, n_wrist=2,
                    negatives=1, progress=False)
    assert meta["n_frames"] == 5
    frames = load(tmp_path / "d")
    assert frames.arrays["negative"].sum() == 1 and frames.arrays["n_boxes"].max() == 1
    opts = DetectorTrainOptions(width=0.125, input_size=224, epochs=6, batch_size=5, lr=3e-3,
                                val_fraction=0.0, augment=False, threads=1)
    with pytest.warns(UserWarning, match="default anchors"):
        hist = train(tmp_path / "d", tmp_path / "det.pt", opts, progress=False)
    assert hist[-1]["train_loss"] < 0.7 * hist[0]["train_loss"]
    assert (tmp_path / "det.png").exists()
    # Resuming with more epochs continues the history.
    opts2 = DetectorTrainOptions(**{**opts.__dict__, "epochs": 7})
    hist2 = train(tmp_path / "d", tmp_path / "det.pt", opts2, resume=True, progress=False)
    assert [h["epoch"] for h in hist2] == list(range(1, 8))
    assert TubeDetector.load(tmp_path / "det.pt").train_seeds == [[11, 12]]  # for overlaps
    # Fine-tuning (--init) starts from the checkpoint: its anchors, its weights (so the
    # first epoch's loss is the trained one's, not a fresh network's), its seeds recorded.
    start = TubeDetector.load(tmp_path / "det.pt")
    tuned_opts = DetectorTrainOptions(**{**opts.__dict__, "epochs": 1, "lr": 1e-9,
                                         "init": str(tmp_path / "det.pt")})
    tuned = train(tmp_path / "d", tmp_path / "tuned.pt", tuned_opts, progress=False)
    assert tuned[0]["train_loss"] < 0.7 * hist[0]["train_loss"]
    after = TubeDetector.load(tmp_path / "tuned.pt")
    assert torch.equal(after.net.anchors, start.net.anchors)
    assert after.train_seeds == [[11, 12]]
    with pytest.raises(ParameterError, match="width"):
        train(tmp_path / "d", tmp_path / "bad.pt",
              DetectorTrainOptions(**{**tuned_opts.__dict__, "width": 0.25}), progress=False)


def test_frame_scale_runs_frames_at_their_own_size():
    from perception.detector.model import resize_pad

    frame = np.zeros((960, 1280, 3), np.uint8)
    canvas, scale, (px, py) = resize_pad(frame, 0.65)
    assert canvas.shape == (640, 832, 3) and scale == pytest.approx(0.65) and py == 8
    # A non-square input gives a non-square grid; decoding places cells correctly.
    net = TinyYolo(DetectorConfig(width=0.125, frame_scale=0.65))
    raw = net(torch.zeros(1, 3, 640, 832))
    assert raw.shape == (1, 6, 20, 26, 6)
    anchors = torch.tensor(DetectorConfig().anchors)
    box = (700.0, 500.0, 760.0, 530.0)
    i, j, t = encode_box(np.array(box), tuple(anchors[3].tolist()))
    raw = torch.zeros(1, 6, 20, 26, 6)
    raw[0, 3, i, j, :4] = torch.from_numpy(t).float()
    np.testing.assert_allclose(decode_outputs(raw, anchors)[0][0, 3, i, j].numpy(), box,
                               atol=1e-3)
    det = TubeDetector(net)
    assert det.network_input(frame)[0].shape == (640, 832, 3)
    assert det.network_input(np.zeros((480, 640, 3), np.uint8))[0].shape == (320, 416, 3)
    assert det.network_input(frame, 1.0)[0].shape == (960, 1280, 3)


def test_training_windows_keep_boxes_in_place():
    from perception.detector.train import window

    img = np.zeros((624, 832, 3), np.uint8)
    img[300:320, 600:660] = 255
    boxes = np.array([[600, 300, 660, 320.], [0, 0, 30, 30.]])
    ignore = np.array([False, False])
    rng = np.random.default_rng(0)
    for _ in range(20):
        w, b, ign = window(img, boxes, ignore, 416, rng)
        assert w.shape == (416, 416, 3)
        for box, ig in zip(b, ign, strict=True):
            x0, y0, x1, y1 = box.astype(int)
            if not ig and (x1 - x0) == 60:  # the bright box, whole in the window
                assert w[y0:y1, x0:x1].min() == 255
    # Without a random stream the window is centred on the first box, which stays whole.
    w, b, ign = window(img, np.array([[400, 100, 420, 120.]]), np.array([False]), 416, None)
    assert len(b) == 1 and not ign[0] and (b[0, 2:] - b[0, :2]).tolist() == [20, 20]
    # A box cut to a sliver by the window's edge is ignored; one outside is dropped.
    from perception.detector.train import _clip_boxes

    kept, ign = _clip_boxes(np.array([[410, 0, 440, 20.], [500, 0, 540, 20.]]),
                            np.array([False, False]), 416)
    assert len(kept) == 1 and ign.tolist() == [True]


def test_recall_by_scenario_tells_a_short_box_from_a_miss():
    from types import SimpleNamespace

    from perception.detector.data import FrameSet, ImageList
    from perception.detector.evaluate import evaluate, format_table

    label = np.array([[100.0, 100.0, 200.0, 140.0]])
    n = 3
    arrays = {"image": ImageList([np.zeros((312, 416, 3), np.uint8)] * n),
              "boxes": np.stack([label] * n), "ignore": np.zeros((n, 1), bool),
              "visible_fraction": np.ones((n, 1)), "distance_m": np.full((n, 1), 0.4),
              "n_boxes": np.ones(n, int), "scale": np.full(n, 0.65), "camera": np.full(n, 2),
              "seed": np.arange(n), "scenario": np.array(["dusty", "dusty", "nominal"]),
              "view": np.zeros(n, int), "negative": np.zeros(n, bool)}
    found = {0: [100, 100, 140, 140],  # IoU 0.4: seen, the box short of the label
             1: [300, 10, 330, 30],    # elsewhere: missed
             2: [100, 100, 200, 140]}  # the label's box
    calls = iter(range(n))

    def detect(images, score_threshold, scales):
        return [[Detection(np.array(found[next(calls)], float), 0.9)] for _ in images]

    det = SimpleNamespace(score_threshold=0.25, config=SimpleNamespace(frame_scale=0.65),
                          detect=detect)
    report = evaluate(det, FrameSet(arrays), batch=1)
    assert report["recall_by_scenario"] == {
        "dusty": {"recall": 0.0, "n": 2, "recall_iou0.25": 0.5},
        "nominal": {"recall": 1.0, "n": 1, "recall_iou0.25": 1.0}}
    assert "| dusty | 2 | 0.0 | 0.5 |" in format_table(report)
