"""Evaluating the pose estimator on a BOP folder (an export of ours, or anyone's images).

Two modes, as ``fetchbench eval pose --boxes`` names them:

- ``detector`` (the default): the shipped two-stage estimator end to end (detector,
  keypoint U-Net, PnP), on each image alone, or, where the folder names a NavCam pair
  (an export of ours), on the pair together as in an episode (stereo); then BOP's
  localisation protocol on every image: per image the ``n`` most confident estimates, ``n`` the
  targets at least 10 % visible (BOP's ``visib_gt_min``), matched greedily by score to
  the closest unmatched target under each threshold (``bop_toolkit_lib/pose_matching``).
  Recall is over those targets: ADD-S under 0.1 d, and the average recalls over BOP
  2019's MSSD thresholds (0.05-0.5 d) and MSPD thresholds (5-50 px at 640 px width).
  The errors reported (position, axis, flip, ADD-S, MSSD, MSPD) are each target's
  match at the loosest MSSD threshold.
- ``truth``: stage 2 and PnP on crops cut around each target's true visible box, the
  keypoint evaluation of :mod:`perception.keypoints.evaluate` (``fetchbench eval keypoints``) read
  from the folder instead of rendered; the NavCam pairs of an export are also solved by
  stereo. Targets are those at least 30 % visible with a 10 px box, as there.

Everything the estimator sees is an image and its ``cam_K``; the annotations only score.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from perception.bop import OBJ_ID, VISIB_GT_MIN, BopError, BopImage
from perception.cameras import CAMERA_CODES
from perception.crops import CROP_SIZE, cut, make_crop
from perception.estimate import Observation
from perception.figures import pyplot, save_figure
from perception.keypoints.data import CropSet
from perception.keypoints.evaluate import metrics_table
from perception.pose import (
    ADD_S_THRESHOLD,
    MSPD_THRESHOLDS_PX,
    MSSD_THRESHOLDS,
    canonical_T_cam_tube,
    model_diameter_m,
    model_points,
    pose_errors,
)
from perception.shards import MIN_BOX_PX, MIN_VISIBLE_FRACTION
from sim.camera import CameraModel, project_cam
from sim.render import Frame
from sim.transforms import invert_T, make_T, rotation_between
from sim.truth import KEYPOINT_MASK_RADIUS_PX, mask_distance
from sim.tube import SCHEMES, TubeGeometry

BOXES = ("detector", "truth")


# -- truth boxes: the keypoint evaluation read from a BOP folder -------------------------
def crops_from_bop(images: Sequence[BopImage], geometry: TubeGeometry | None = None, *,
                   obj_id: int = OBJ_ID, size: int = CROP_SIZE,
                   min_visible: float = MIN_VISIBLE_FRACTION) -> CropSet:
    """The crops :func:`perception.keypoints.data.render_scene_crops` (``jitter_boxes=False``) cuts,
    made from a BOP folder: one per target at least ``min_visible`` visible (fetchbench's
    fraction where the folder has it, else BOP's ``visib_fract``) with a box of at least
    ``MIN_BOX_PX``, around the box of its ``mask_visib``."""
    geometry = geometry or TubeGeometry()
    recs: list[dict] = []
    for im in images:
        rgb = None
        for gt_id, t in enumerate(im.targets):
            vis = t.visible_fraction if t.visible_fraction is not None else t.visib_fract
            if t.obj_id != obj_id or vis < min_visible:
                continue
            mask = im.mask_visib(gt_id)
            if mask is None or not mask.any():
                continue
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            box = (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))
            if max(box[2] - box[0], box[3] - box[1]) < MIN_BOX_PX:
                continue
            rgb = im.rgb() if rgb is None else rgb
            crop = make_crop(rgb, im.K, box, size)
            T_cam_tube = canonical_T_cam_tube(t.T_cam_obj)
            rec = {"rgb": crop.rgb, "mask": cut(mask.astype(np.uint8), crop.A, size,
                                                nearest=True) > 0,
                   "K": crop.K, "A": crop.A, "K_frame": im.K, "T_cam_tube": T_cam_tube,
                   "T_world_cam": im.T_world_cam, "visible_fraction": vis,
                   "camera": CAMERA_CODES[im.camera], "seed": -1 if im.seed is None else im.seed,
                   "scenario": im.scenario, "tube": gt_id, "view": im.view, "jitter": 0,
                   "box": np.array(box), "frame_width": rgb.shape[1]}
            for s in SCHEMES:
                p = geometry.keypoints(s).p_tube
                uv = project_cam(im.K, p @ T_cam_tube[:3, :3].T + T_cam_tube[:3, 3])
                kp = crop.from_frame(uv)
                inside = np.isfinite(kp).all(axis=1) & (kp >= -0.5).all(axis=1) & \
                    (kp <= size - 0.5).all(axis=1)
                rec[f"kp_{s}"] = kp
                rec[f"vis_{s}"] = (mask_distance(mask, uv) <= KEYPOINT_MASK_RADIUS_PX) & inside
            recs.append(rec)
    if not recs:
        raise BopError("no target in these images is visible enough to crop (30 % and 10 px)")
    arrays = {k: np.stack([np.asarray(r[k]) for r in recs]) for k in recs[0]}
    arrays["scenario"] = np.array([r["scenario"] for r in recs])
    return CropSet(arrays)


# -- detector boxes: the whole estimator, BOP's protocol ---------------------------------
def _T_cam_from_estimate(est, T_world_cam: np.ndarray) -> np.ndarray:
    """A 5-DoF estimate as a camera-frame pose (roll canonical; the symmetry makes it moot)."""
    T_cam_world = invert_T(T_world_cam)
    z = T_cam_world[:3, :3] @ est.axis_world
    R = rotation_between(np.array([0.0, 0.0, 1.0]), z)
    return canonical_T_cam_tube(make_T(R, T_cam_world[:3, :3] @ est.centre_world
                                       + T_cam_world[:3, 3]))


def _matrix(errs: list[list[dict]], key: str, n_targets: int) -> np.ndarray:
    """(estimates, targets) array of one error of :func:`pose_errors` dicts."""
    return np.array([[d[key] for d in row] for row in errs], float).reshape(-1, n_targets)


def _greedy(err: np.ndarray, th: float) -> np.ndarray:
    """BOP's matching: estimates (rows, best score first) each take the unmatched target
    (column) with the smallest error under ``th``. Returns, per target, the matched row or
    -1."""
    match = np.full(err.shape[1], -1)
    for i in range(err.shape[0]):
        e = np.where(match >= 0, np.inf, err[i])
        if e.size and np.isfinite(e).any():
            j = int(np.argmin(e))
            if e[j] < th:
                match[j] = i
    return match


def _observations(images: Sequence[BopImage], stereo: bool) -> list[list[BopImage]]:
    """Images grouped as the estimator is run on them: a NavCam pair of one scene and view
    together (``stereo``, where the folder names the cameras), every other image alone."""
    groups: list[list[BopImage]] = []
    pairs: dict[tuple, dict[str, BopImage]] = defaultdict(dict)
    for im in images:
        if stereo and im.camera in ("navcam_left", "navcam_right"):
            pairs[(str(im.scene_dir), im.view)][im.camera] = im
        else:
            groups.append([im])
    for pair in pairs.values():
        if len(pair) == 2:
            groups.append([pair["navcam_left"], pair["navcam_right"]])
        else:
            groups += [[im] for im in pair.values()]
    return groups


def evaluate_estimator(estimator, images: Sequence[BopImage], *, obj_id: int = OBJ_ID,
                       geometry: TubeGeometry | None = None, stereo: bool = True,
                       progress: bool = False) -> dict:
    """Runs ``estimator`` (a :class:`perception.estimate.TubeEstimator`) on every image, or
    on each NavCam pair together with ``stereo``, and scores every image by BOP's
    protocol (module docstring). Returns the JSON report.

    Camera groups: ``navcam_stereo`` (an image of a pair the estimator saw together; its
    estimates are the pair's, in that image's camera), ``navcam_mono``, ``wrist``,
    ``other`` (a camera the folder does not name).
    """
    geometry = geometry or TubeGeometry()
    pts = model_points(geometry)
    diameter = model_diameter_m(pts)
    rows: list[dict] = []  # one per valid target
    n_est = 0
    groups = _observations(images, stereo)
    for group in tqdm(groups, desc="estimating", unit="view", disable=not progress):
        valid = {id(im): [k for k, t in enumerate(im.targets)
                          if t.obj_id == obj_id and t.visib_fract >= VISIB_GT_MIN]
                 for im in group}
        if not any(valid.values()):
            continue
        frames, sizes = {}, {}
        for im in group:
            rgb = im.rgb()
            sizes[id(im)] = rgb.shape[1]
            frames[im.camera] = Frame(CameraModel(im.camera, im.K, im.T_world_cam,
                                                  rgb.shape[1], rgb.shape[0]), rgb=rgb)
        all_ests = sorted(estimator.estimate(Observation(frames)), key=lambda e: -e.confidence)
        for im in group:
            targets = valid[id(im)]
            if not targets:
                continue
            ests = all_ests[:len(targets)]
            n_est += len(ests)
            T_true = [canonical_T_cam_tube(im.targets[k].T_cam_obj) for k in targets]
            errs = [[pose_errors(_T_cam_from_estimate(e, im.T_world_cam), T, pts, K=im.K,
                                 image_width=sizes[id(im)], diameter_m=diameter)
                     for T in T_true] for e in ests]
            mssd, mspd, adds = (_matrix(errs, key, len(targets))
                                for key in ("mssd_d", "mspd_640px", "add_s_d"))
            hits_mssd = np.array([_greedy(mssd, t) >= 0 for t in MSSD_THRESHOLDS]).T
            hits_mspd = np.array([_greedy(mspd, t) >= 0 for t in MSPD_THRESHOLDS_PX]).T
            hits_adds = _greedy(adds, ADD_S_THRESHOLD) >= 0
            loose = _greedy(mssd, MSSD_THRESHOLDS[-1])
            camera = im.camera if not im.camera.startswith("navcam") else \
                ("navcam_stereo" if len(group) == 2 else "navcam_mono")
            for j, k in enumerate(targets):
                rows.append({"scenario": im.scenario, "camera": camera, "seed": im.seed,
                             "scene_id": im.scene_id, "im_id": im.im_id, "gt_id": k,
                             "visib_fract": im.targets[k].visib_fract,
                             "pose": errs[loose[j]][j] if loose[j] >= 0 else None,
                             "mssd_hits": hits_mssd[j], "mspd_hits": hits_mspd[j],
                             "add_s_hit": bool(hits_adds[j])})
    report: dict = {"boxes": "detector", "stereo": stereo, "n_images": len(images),
                    "n_targets": len(rows), "n_estimates": n_est,
                    "visib_gt_min": VISIB_GT_MIN, "diameter_mm": round(diameter * 1000, 3),
                    "thresholds": {"add_s_d": ADD_S_THRESHOLD, "mssd_d": list(MSSD_THRESHOLDS),
                                   "mspd_640px": list(MSPD_THRESHOLDS_PX)},
                    "all": _metrics(rows)}
    by_cam: dict[str, list] = defaultdict(list)
    by_scn: dict[str, list] = defaultdict(list)
    per: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        by_cam[r["camera"]].append(r)
        by_scn[r["scenario"]].append(r)
        per[r["scenario"]][r["camera"]].append(r)
    report["by_camera"] = {k: _metrics(v) for k, v in sorted(by_cam.items())}
    report["by_scenario"] = {}
    for k, v in sorted(by_scn.items()):
        m = _metrics(v)
        m["by_camera"] = {c: _metrics(x) for c, x in sorted(per[k].items())}
        report["by_scenario"][k] = m
    report["recall_curves"] = {"all": _curves(rows),
                               **{k: _curves(v) for k, v in sorted(by_cam.items())}}
    return report


def _q(x: list[float], q: float) -> float | None:
    return round(float(np.percentile(x, q)), 3) if len(x) else None


def _curves(rows: list[dict]) -> dict[str, list[float]]:
    if not rows:
        return {"mssd": [0.0] * len(MSSD_THRESHOLDS), "mspd": [0.0] * len(MSPD_THRESHOLDS_PX)}
    return {"mssd": np.round(np.mean([r["mssd_hits"] for r in rows], axis=0), 4).tolist(),
            "mspd": np.round(np.mean([r["mspd_hits"] for r in rows], axis=0), 4).tolist()}


def _metrics(rows: list[dict]) -> dict:
    poses = [r["pose"] for r in rows if r["pose"] is not None]
    m: dict = {"n": len(rows),
               "found_rate": round(len(poses) / len(rows), 4) if rows else None}
    for key in ("position_error_mm", "axis_error_deg", "add_s_mm", "mssd_mm", "mspd_px"):
        vals = [p[key] for p in poses]
        m[f"{key}_median"] = _q(vals, 50)
        m[f"{key}_p90"] = _q(vals, 90)
    m["flip_rate"] = round(float(np.mean([p["flipped"] for p in poses])), 4) if poses else None
    if rows:
        ar_mssd = float(np.mean([r["mssd_hits"] for r in rows]))
        ar_mspd = float(np.mean([r["mspd_hits"] for r in rows]))
        m.update({"add_s_recall": round(float(np.mean([r["add_s_hit"] for r in rows])), 4),
                  "ar_mssd": round(ar_mssd, 4), "ar_mspd": round(ar_mspd, 4),
                  "ar": round((ar_mssd + ar_mspd) / 2, 4)})
    else:
        m.update({"add_s_recall": None, "ar_mssd": None, "ar_mspd": None, "ar": None})
    return m


# -- reports -----------------------------------------------------------------------------
def format_table(report: dict) -> str:
    """A plain-text summary of a detector-mode report."""
    cols = ("n", "found_rate", "position_error_mm_median", "axis_error_deg_median",
            "flip_rate", "add_s_mm_median", "mssd_mm_median", "mspd_px_median",
            "add_s_recall", "ar_mssd", "ar_mspd", "ar")
    heads = ("targets", "found", "pos mm", "axis deg", "flip", "ADD-S mm", "MSSD mm",
             "MSPD px", "ADD-S<.1d", "AR MSSD", "AR MSPD", "AR")
    return metrics_table(report, cols, heads, digits=3, first=(("all", "all"),))


def plot_recalls(report: dict, path: Path, title: str = "") -> None:
    """BOP's recall curves: recall against the MSSD and the MSPD threshold, per camera."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    curves = report["recall_curves"]
    for ax, key, ths, label in ((axes[0], "mssd", MSSD_THRESHOLDS, "MSSD threshold (x diameter)"),
                                (axes[1], "mspd", MSPD_THRESHOLDS_PX,
                                 "MSPD threshold (px at 640 px width)")):
        for name, c in curves.items():
            group = report["all"] if name == "all" else report["by_camera"].get(name, {})
            ar = group.get(f"ar_{key}")
            ar = float(np.mean(c[key])) if ar is None else ar
            ax.plot(ths, c[key], marker="o", ms=3, lw=2 if name == "all" else 1,
                    label=f"{name} (AR {ar:.3f})")
        ax.set_xlabel(label)
        ax.set_ylabel("recall")
        ax.set_ylim(0, 1.01)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(title or "tube pose recall, BOP thresholds", fontsize=10)
    save_figure(fig, path, dpi=120)
