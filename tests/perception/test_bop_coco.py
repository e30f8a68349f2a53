"""BOP and COCO: the exports follow the published formats, and evaluating an export gives
the figures of the internal evaluations on the same seeds."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from fetch_tasks.cli import main
from fetch_tasks.views import wrist_look_qs
from perception import bop, bop_eval, cameras, coco, shards
from perception.detector import data as detector_data
from perception.detector import evaluate as detector_eval
from perception.detector.model import TubeDetector
from perception.keypoints import data as dataset
from perception.keypoints import evaluate
from perception.keypoints.data import CropSet
from perception.keypoints.model import KeypointModel
from perception.two_stage import crop_pair_pose

BOP_SCENES = (("multi_tube", 41),)  # train seeds: tests of mechanics; 3-5 tubes
COCO_SEED = 42


@pytest.fixture(scope="module")
def bop_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("bop")
    bop.export([s for s, _ in BOP_SCENES], [41], out, wrist_poser=wrist_look_qs, n_wrist=1,
               progress=False)
    return out


@pytest.fixture(scope="module")
def keypoint_model():
    return KeypointModel.load()


def _scene_dirs(root):
    scenes = json.loads((root / "scenes.json").read_text())["scenes"]
    return {(s["scenario"], s["seed"]): root / "test" / f"{s['scene_id']:06d}" for s in scenes}


def test_bop_files_follow_the_published_format(bop_dir):
    dirs = _scene_dirs(bop_dir)
    assert set(dirs) == set(BOP_SCENES)
    verts_mm = bop.read_ply_vertices(bop_dir / "models" / "obj_000001.ply")
    info = json.loads((bop_dir / "models" / "models_info.json").read_text())["1"]
    # The model is in millimetres, its origin the centre of its 3D box, symmetric about z.
    assert verts_mm[:, 2].min() == pytest.approx(-75.0) and verts_mm[:, 2].max() == \
        pytest.approx(75.0)
    assert info["size_z"] == pytest.approx(150.0) and info["min_z"] == pytest.approx(-75.0)
    assert 150.0 < info["diameter"] < 151.0
    assert info["symmetries_continuous"] == [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    assert "symmetries_discrete" not in info  # the two ends differ
    assert (bop_dir / "models_eval" / "obj_000001.ply").exists()
    targets = json.loads((bop_dir / "test_targets_bop19.json").read_text())
    assert targets and {"im_id", "inst_count", "obj_id", "scene_id"} == set(targets[0])
    for d in dirs.values():
        assert re.fullmatch(r"\d{6}", d.name)
        cams = json.loads((d / "scene_camera.json").read_text())
        gts = json.loads((d / "scene_gt.json").read_text())
        infos = json.loads((d / "scene_gt_info.json").read_text())
        fb = json.loads((d / "scene_fetchbench.json").read_text())
        assert [fb["images"][k]["camera"] for k in sorted(fb["images"], key=int)] == \
            ["navcam_left", "navcam_right", "wrist"]
        assert sorted(cams, key=int) == ["0", "1", "2"] == sorted(gts, key=int)
        assert {p.name for p in (d / "rgb").iterdir()} == {"000000.png", "000001.png",
                                                           "000002.png"}
        for im_id, cam in cams.items():
            K = np.array(cam["cam_K"]).reshape(3, 3)  # row-major
            assert K[0, 1] == 0 and K[2, 2] == 1 and K[0, 2] > 100
            assert cam["depth_scale"] == bop.DEPTH_SCALE_MM
            depth = cv2.imread(str(d / "depth" / f"{int(im_id):06d}.png"), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16
            R_w2c = np.array(cam["cam_R_w2c"]).reshape(3, 3)
            assert np.allclose(R_w2c @ R_w2c.T, np.eye(3), atol=1e-9)
            for gt_id, (gt, gi) in enumerate(zip(gts[im_id], infos[im_id], strict=True)):
                assert gt["obj_id"] == 1
                R = np.array(gt["cam_R_m2c"]).reshape(3, 3)
                t_mm = np.array(gt["cam_t_m2c"])
                assert 100 < np.linalg.norm(t_mm) < 4000  # millimetres
                name = f"{int(im_id):06d}_{gt_id:06d}.png"
                sil = cv2.imread(str(d / "mask" / name), cv2.IMREAD_GRAYSCALE) > 0
                vis = cv2.imread(str(d / "mask_visib" / name), cv2.IMREAD_GRAYSCALE) > 0
                assert not (vis & ~sil).any()
                if gi["px_count_visib"] == 0:
                    assert gi["bbox_visib"] == [-1, -1, -1, -1]
                    continue
                # K [R | t] takes the model's (mm) vertices onto its silhouette.
                p = verts_mm @ R.T + t_mm
                uv = np.round((p[:, :2] / p[:, 2:]) @ K[:2, :2].T + K[:2, 2]).astype(int)
                h, w = sil.shape
                ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
                near = cv2.dilate(sil.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                assert near[uv[ok, 1], uv[ok, 0]].mean() > 0.97
                # bbox as BOP's calc_2d_bbox: x_min, y_min, x_max - x_min, y_max - y_min.
                ys, xs = np.nonzero(vis)
                assert gi["bbox_visib"] == [xs.min(), ys.min(), xs.max() - xs.min(),
                                            ys.max() - ys.min()]
                assert gi["px_count_visib"] == int(vis.sum())
                assert gi["visib_fract"] == pytest.approx(gi["px_count_visib"]
                                                          / gi["px_count_all"])
                # Scaled 16-bit depth: the tube's pixels read back at its distance (mm).
                z_mm = depth[vis].astype(float) * cam["depth_scale"]
                assert abs(np.median(z_mm) - t_mm[2]) < 60
                assert gi["px_count_valid"] == int((sil & (depth > 0)).sum())
        assert len(gts["0"]) >= 3  # every tube in every image, seen or not


def test_bop_export_resumes_and_refuses_other_options(bop_dir, monkeypatch):
    calls = []
    real = shards._do_chunk
    monkeypatch.setattr(shards, "_do_chunk", lambda job: calls.append(job) or real(job))
    meta = bop.export([s for s, _ in BOP_SCENES], [41], bop_dir, wrist_poser=wrist_look_qs,
                      n_wrist=1, progress=False)
    assert calls == [] and meta["n_images"] == 3
    with pytest.raises(shards.DatasetError, match="other options"):
        bop.export(["nominal"], [41], bop_dir, wrist_poser=wrist_look_qs, n_wrist=2,
                   progress=False)


def _crop_set(records: list[dict]) -> CropSet:
    arrays = {k: np.stack([np.asarray(r[k]) for r in records]) for k in records[0]}
    arrays["scenario"] = np.array([r["scenario"] for r in records])
    return CropSet(arrays)


def test_bop_truth_boxes_give_the_internal_keypoint_evaluation(bop_dir, keypoint_model,
                                                                renderer):
    recs = []
    for scenario, seed in BOP_SCENES:
        recs += dataset.render_scene_crops(scenario, seed, renderer, wrist_poser=wrist_look_qs,
                                           n_wrist=1, jitter_boxes=False)
    internal = evaluate.evaluate(keypoint_model, _crop_set(recs), pair_pose=crop_pair_pose)
    crops = bop_eval.crops_from_bop(bop.read_split(bop_dir), keypoint_model.geometry)
    assert len(crops) == len(recs)
    exported = evaluate.evaluate(keypoint_model, crops, pair_pose=crop_pair_pose)
    assert set(exported["by_camera"]) == {"navcam", "navcam_pair", "navcam_mono", "wrist"}
    assert exported["by_camera"]["navcam"]["n"] >= 2  # the pairs were solved by stereo
    # Each pair is scored twice: its keypoint stereo pose, and refined by its masks.
    assert exported["by_camera"]["navcam_pair"]["n"] == exported["by_camera"]["navcam"]["n"]

    def close(a, b, path=""):
        if isinstance(a, dict):
            assert set(a) == set(b), path
            for k in a:
                close(a[k], b[k], f"{path}/{k}")
        elif isinstance(a, list):
            assert len(a) == len(b), path
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                close(x, y, f"{path}[{i}]")
        elif isinstance(a, float):
            assert b == pytest.approx(a, abs=2e-3), path  # the mm round trip, 1e-13 m
        else:
            assert a == b, path

    close(internal, exported)


def test_eval_pose_runs_the_estimator_on_a_bop_folder(bop_dir, tmp_path, capsys):
    out = tmp_path / "pose.json"
    assert main(["eval", "pose", "--bop", str(bop_dir), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert out.with_suffix(".png").stat().st_size > 0
    assert "AR MSSD" in capsys.readouterr().out
    assert report["boxes"] == "detector" and report["n_images"] == 3
    assert set(report["by_camera"]) <= {"navcam_stereo", "wrist"}
    assert len(report["recall_curves"]["all"]["mssd"]) == 10
    # On a clean multi-tube scene the stereo NavCam finds most tubes well.
    stereo = report["by_camera"]["navcam_stereo"]
    assert stereo["n"] >= 6 and stereo["ar_mssd"] > 0.5 and stereo["flip_rate"] == 0.0
    # Each NavCam image alone (a single-view method): depth is far worse at 1.5-2.5 m.
    mono = bop_eval.evaluate_estimator(_Estimator.get(), bop.read_split(bop_dir), stereo=False)
    assert set(mono["by_camera"]) <= {"navcam_mono", "wrist"}
    assert mono["by_camera"]["navcam_mono"]["ar_mssd"] < stereo["ar_mssd"]


class _Estimator:
    _est = None

    @classmethod
    def get(cls):
        if cls._est is None:
            from perception.two_stage import TwoStageEstimator

            cls._est = TwoStageEstimator.from_config()
        return cls._est


def test_bop_matching_is_greedy_by_score():
    # Two estimates (best score first) against two targets: the first takes its closest
    # target, though the second was closer to it; the second gets target 1 only when the
    # threshold lets it.
    err = np.array([[0.02, 0.03], [0.01, 0.5]])
    assert bop_eval._greedy(err, 0.05).tolist() == [0, -1]
    assert bop_eval._greedy(err, 0.6).tolist() == [0, 1]
    assert bop_eval._greedy(np.zeros((0, 2)), 0.1).tolist() == [-1, -1]


def test_coco_export_loads_in_pycocotools_and_gives_the_internal_figures(tmp_path, renderer):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    out = tmp_path / "coco"
    assert main(["dataset", "export", "--format", "coco", "--scenarios", "nominal", "--seeds",
                 str(COCO_SEED), "--wrist-views", "1", "--negatives", "2", "--store-scale",
                 "0.65", "--workers", "1", "--out", str(out)]) == 0
    ann = out / "annotations" / "instances.json"
    gt = COCO(str(ann))
    assert len(gt.getImgIds()) == 5 and gt.getCatIds() == [1]  # NavCam pair, wrist, 2 empty
    a = gt.loadAnns(gt.getAnnIds())[0]
    m = gt.annToMask(a)
    assert m.sum() == a["area"] and m.shape == (gt.imgs[a["image_id"]]["height"],
                                                gt.imgs[a["image_id"]]["width"])
    ys, xs = np.nonzero(m)  # the box holds the mask (COCO's x, y, w, h)
    x, y, w, h = a["bbox"]
    assert x - 1 <= xs.min() and xs.max() <= x + w and y - 1 <= ys.min() and ys.max() <= y + h
    report_json = tmp_path / "det.json"
    assert main(["eval", "detector", "--coco", str(ann), "--json", str(report_json)]) == 0
    exported = json.loads(report_json.read_text())
    # The internal evaluation of the same seed: the frames `eval detector` renders for the
    # shipped detector (NavCam and wrist at frame scale 0.65), as its dataset's shards hold
    # them.
    detector = TubeDetector.load()
    recs = detector_data.render_scene_frames("nominal", COCO_SEED, renderer,
                                             wrist_poser=wrist_look_qs, n_wrist=1,
                                             store_scale=0.65)
    arrays = {k: np.stack([np.asarray(r[k]) for r in recs]) for k in detector_data.FRAME_ARRAYS
              if k != "image"}
    arrays["image"] = detector_data.ImageList([r["image"] for r in recs])
    internal = detector_eval.evaluate(detector, detector_data.FrameSet(arrays))
    internal = json.loads(json.dumps(internal))
    assert {k: exported[k] for k in internal} == internal
    assert set(internal["by_camera"]) == {"navcam", "wrist"}
    # COCOeval straight on the exported file agrees with the report's AP.
    frames = coco.load_frames(ann, out / "images")
    dets = []
    for img in gt.dataset["images"]:
        scale = detector.config.frame_scale / img["fetchbench"]["scale"]
        for d in detector.detect(frames.arrays["image"][img["id"] - 1], score_threshold=0.001,
                                 scales=[scale]):
            b = d.box_xyxy
            dets.append({"image_id": img["id"], "category_id": 1, "score": d.score,
                         "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]),
                                  float(b[3] - b[1])]})
    ev = COCOeval(gt, gt.loadRes(dets), "bbox")
    ev.params.imgIds = [i["id"] for i in gt.dataset["images"] if not i["fetchbench"]["negative"]]
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert ev.stats[1] == pytest.approx(exported["ap50"])


def test_coco_files_without_fetchbench_fields_still_load(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "a.png"), np.zeros((40, 60, 3), np.uint8))
    ann = tmp_path / "instances.json"
    ann.write_text(json.dumps({
        "images": [{"id": 7, "file_name": "a.png", "width": 60, "height": 40}],
        "annotations": [{"id": 1, "image_id": 7, "category_id": 3, "bbox": [1, 2, 10, 5],
                         "area": 50, "iscrowd": 0}],
        "categories": [{"id": 3, "name": "tube"}]}))
    frames = coco.load_frames(ann, images)
    assert frames.boxes(0)[0].tolist() == [[1, 2, 11, 7]]
    assert frames.arrays["camera"][0] == cameras.CAMERA_CODES["other"]
    assert np.isnan(frames.arrays["visible_fraction"][0, 0])
    with pytest.raises(coco.CocoError, match="no category"):
        coco.load_frames(ann, images, category="rock")
    with pytest.raises(coco.CocoError, match="missing or not an image"):
        coco.load_frames(ann, tmp_path)


def test_bad_bop_folders_are_explained(tmp_path):
    with pytest.raises(bop.BopError, match="no split 'test'"):
        bop.read_split(tmp_path)
    (tmp_path / "test" / "000000").mkdir(parents=True)
    with pytest.raises(bop.BopError, match="scene_camera.json"):
        bop.read_split(tmp_path)


def test_each_tube_alone_leaves_the_world_as_it_was(world_factory, renderer):
    from sim.truth import silhouettes_alone

    world = world_factory("multi_tube", 41)
    qpos = world.data.qpos.copy()
    renderer.bind(world)
    together = renderer.segmentation("navcam_left", tubes_only=True)
    alone = silhouettes_alone(world, renderer, "navcam_left")
    assert np.array_equal(world.data.qpos, qpos)
    assert len(alone) == len(world.tubes) >= 3
    for tube, sil in zip(world.tubes, alone, strict=True):
        assert (sil | ~(together == tube.label)).all()  # alone it is never smaller
        assert sil.any()
