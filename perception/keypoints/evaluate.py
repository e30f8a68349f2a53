"""Held-out evaluation of stage 2 and the pose: keypoint errors, PnP, stereo, pose metrics.

Everything the estimator sees is a crop and its intrinsics (and, for stereo,
the two NavCam camera models); the truth stored with each crop is used only
to score. Keypoint errors are in crop pixels (128 px crops) and in frame
pixels (crop error over the crop's scale). Pose metrics follow DESIGN.md:
position error (mm), axis angle (deg, sign-free), end flip rate, ADD-S, and
BOP's MSSD and MSPD with the continuous symmetry about the axis declared, with
BOP's recalls over all crops (a crop without a pose is a miss): ADD-S under
0.1 d and the average recalls over BOP 2019's MSSD and MSPD thresholds.

``by_camera``: ``wrist`` (one view, PnP), ``navcam`` (the stereo pair: both
views' keypoints triangulated and refined together), ``navcam_pair`` (with
``pair_pose``: that stereo pose refined by the two views' predicted masks as the
estimator refines it, :func:`perception.two_stage.crop_pair_pose`, which ``fetchbench
eval keypoints`` passes), ``navcam_mono`` (each NavCam view alone), ``other`` (a camera
of an external data set, e.g. a BOP folder's). ``by_scenario`` holds the same per
scenario.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from perception.cameras import INV_CAMERA_CODES
from perception.keypoints.data import CropSet, in_crop
from perception.keypoints.model import KeypointModel
from perception.pose import (
    bop_recalls,
    model_diameter_m,
    model_points,
    pose_errors,
    recall_curves,
    solve_pnp,
    solve_stereo,
)
from sim.camera import CameraModel

PCK_THRESHOLDS_PX = (2.0, 5.0)


@dataclass
class CropResult:
    scenario: str
    seed: int
    camera: str
    tube: int
    view: int
    jitter: int
    kp_err_px: np.ndarray  # (N,) crop pixels
    kp_err_frame_px: np.ndarray  # (N,)
    pose: dict | None  # pose_errors() or None when PnP failed
    uv_frame: np.ndarray
    conf: np.ndarray
    mask_frame: np.ndarray | None = None  # (M, 2) predicted mask pixels, frame px
    visible: np.ndarray | None = None  # (N,) bool, the truth's keypoint visibility
    in_crop: np.ndarray | None = None  # (N,) bool, the true keypoint inside the crop


def predict_all(model: KeypointModel, crops: CropSet, batch: int = 32,
                progress: bool = False) -> list:
    from tqdm import tqdm

    preds = []
    for i in tqdm(range(0, len(crops), batch), desc="predicting", unit="batch",
                  disable=not progress):
        preds += model.predict(crops.arrays["rgb"][i:i + batch])
    return preds


PairPose = Callable[..., np.ndarray]
"""``pair_pose(T_stereo, info, left, right, cam_l, cam_r, model) -> T_world_tube``: a
NavCam pair's keypoint stereo pose (``info``: :func:`solve_stereo`'s) refined as an
estimator refines it; ``left`` / ``right`` are the views' :class:`CropResult`."""


def evaluate(model: KeypointModel, crops: CropSet, *, progress: bool = False,
             preds: list | None = None, pair_pose: PairPose | None = None) -> dict:
    """Scores a model on held-out crops; returns the documented JSON object (with a
    ``navcam_pair`` row where ``pair_pose`` is given)."""
    scheme = model.config.scheme
    pts = model_points(model.geometry)
    preds = predict_all(model, crops, progress=progress) if preds is None else preds
    diameter = model_diameter_m(pts)
    a = crops.arrays
    results: list[CropResult] = []
    for i, pred in enumerate(preds):
        kp_true = a[f"kp_{scheme}"][i]
        err = np.linalg.norm(pred.keypoints_uv - kp_true, axis=1)
        scale = float(a["A"][i][0, 0])
        S = model.config.input_size
        est = solve_pnp(pred.keypoints_uv, a["K"][i], model.p_tube, pred.confidence,
                        image_size=(S, S))
        pose = pose_errors(est.T_cam_tube, a["T_cam_tube"][i], pts, K=a["K_frame"][i],
                           image_width=frame_width(crops, i), diameter_m=diameter) \
            if est is not None else None
        A = a["A"][i]
        uv_frame = (pred.keypoints_uv - A[:, 2]) / A[0, 0]
        ys, xs = np.nonzero(pred.mask)
        mask_frame = (np.column_stack([xs, ys]).astype(float) - A[:, 2]) / A[0, 0] \
            if len(xs) else None
        visible = np.asarray(a[f"vis_{scheme}"][i], bool) if f"vis_{scheme}" in a else None
        results.append(CropResult(str(a["scenario"][i]), int(a["seed"][i]),
                                  INV_CAMERA_CODES[int(a["camera"][i])], int(a["tube"][i]),
                                  int(a["view"][i]), int(a["jitter"][i]), err, err / scale,
                                  pose, uv_frame, pred.confidence, mask_frame, visible,
                                  in_crop(kp_true, S)))
    stereo = _stereo_results(results, crops, model, pts, diameter, pair_pose)
    groups: dict[str, dict[str, list]] = {"by_camera": defaultdict(list),
                                          "by_scenario": defaultdict(list)}
    per_scn_cam: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        cam = "navcam_mono" if r.camera.startswith("navcam") else r.camera
        row = (r.kp_err_px, r.kp_err_frame_px, r.pose, r.visible, r.in_crop)
        groups["by_camera"][cam].append(row)
        per_scn_cam[r.scenario][cam].append(row)
        groups["by_scenario"][r.scenario].append(row)
    for cam, scenario, *row in stereo:
        groups["by_camera"][cam].append(tuple(row))
        per_scn_cam[scenario][cam].append(tuple(row))
    out = {"model": model.config.to_json(),
           "by_camera": {k: _metrics(v) for k, v in sorted(groups["by_camera"].items())},
           "by_scenario": {}}
    for name, rows in sorted(groups["by_scenario"].items()):
        m = _metrics(rows)
        m["by_camera"] = {k: _metrics(v) for k, v in sorted(per_scn_cam[name].items())}
        out["by_scenario"][name] = m
    every = [x for v in groups["by_scenario"].values() for x in v]
    out["all"] = _metrics(every)
    out["recall_curves"] = {"all": recall_curves([r[2] for r in every]),
                            **{k: recall_curves([r[2] for r in v])
                               for k, v in sorted(groups["by_camera"].items())}}
    return out


def frame_width(crops: CropSet, i: int) -> int:
    """Width of crop ``i``'s frame: stored when known (``frame_width``), else the one a
    fetchbench camera has for its ``K`` (principal point at (W - 1) / 2)."""
    if "frame_width" in crops.arrays:
        return int(crops.arrays["frame_width"][i])
    return int(round(2 * float(crops.arrays["K_frame"][i][0, 2]) + 1))


def _stereo_results(results: list[CropResult], crops: CropSet, model: KeypointModel,
                    pts: np.ndarray, diameter: float, pair_pose: PairPose | None = None
                    ) -> list[tuple[str, str, np.ndarray, np.ndarray, dict | None,
                                    np.ndarray | None, np.ndarray | None]]:
    """Poses of the NavCam pairs, as (camera, scenario, keypoint errors crop / frame px,
    pose errors, keypoint visibility, keypoints inside the crops): ``navcam``, the
    keypoints' stereo pose; with ``pair_pose``, ``navcam_pair``, that pose refined by
    it. The MSPD is the left image's."""
    a = crops.arrays
    index = {}
    for i, r in enumerate(results):
        if r.camera != "wrist":
            index[(r.scenario, r.seed, r.tube, r.jitter, r.camera)] = i
    out = []
    for (scn, seed, tube, jit, cam), i in index.items():
        if cam != "navcam_left":
            continue
        j = index.get((scn, seed, tube, jit, "navcam_right"))
        if j is None:
            continue
        cams = []
        for k, name in ((i, "navcam_left"), (j, "navcam_right")):
            cams.append(CameraModel(name, a["K_frame"][k], a["T_world_cam"][k], 0, 0))
        sol = solve_stereo(results[i].uv_frame, results[j].uv_frame, cams[0], cams[1],
                           model.p_tube, results[i].conf, results[j].conf)
        T_true = a["T_world_cam"][i] @ a["T_cam_tube"][i]
        poses: list[np.ndarray | None] = [None, None]  # keypoint stereo, refined
        if sol is not None:
            poses = [sol[0], None if pair_pose is None else
                     pair_pose(sol[0], sol[1], results[i], results[j], *cams, model)]
        T_cam_world = cams[0].T_cam_world  # the left camera's frame, where MSPD is measured
        pose, pair = (None if P is None else
                      pose_errors(T_cam_world @ P, T_cam_world @ T_true, pts, K=a["K_frame"][i],
                                  image_width=frame_width(crops, i), diameter_m=diameter)
                      for P in poses)
        kp = np.concatenate([results[i].kp_err_px, results[j].kp_err_px])
        kp_f = np.concatenate([results[i].kp_err_frame_px, results[j].kp_err_frame_px])
        vis, inside = (None if getattr(results[i], k) is None or getattr(results[j], k) is None
                       else np.concatenate([getattr(results[i], k), getattr(results[j], k)])
                       for k in ("visible", "in_crop"))
        out.append(("navcam", scn, kp, kp_f, pose, vis, inside))
        if pair_pose is not None:
            out.append(("navcam_pair", scn, kp, kp_f, pair, vis, inside))
    return out


def _q(x: list[float] | np.ndarray, q: float) -> float | None:
    x = np.asarray(x, float)
    return round(float(np.percentile(x, q)), 3) if len(x) else None


def _metrics(rows: list[tuple]) -> dict:
    """The metrics of rows (keypoint errors in crop and frame pixels, pose errors or None,
    and optionally the keypoints' visibility in the truth and whether each true keypoint
    lies inside the crop, or None). The keypoint errors are over every keypoint, hidden
    ones included (where the truth has the keypoint: under dust or a rock, or behind the
    tube, or outside the crop, which is cut around the tube's *visible* box);
    ``keypoint_error_visible_px_*`` over the visible ones alone and
    ``keypoint_error_in_crop_px_*`` over those inside the crop, where every row has
    them. A network that sees the crop alone cannot place a keypoint outside it."""
    kp = np.concatenate([r[0] for r in rows]) if rows else np.zeros(0)
    kpf = np.concatenate([r[1] for r in rows]) if rows else np.zeros(0)
    poses = [r[2] for r in rows if r[2] is not None]
    m = {"n": len(rows),
         "keypoint_error_px_median": _q(kp, 50), "keypoint_error_px_p90": _q(kp, 90),
         "keypoint_error_frame_px_median": _q(kpf, 50),
         "keypoint_error_frame_px_p90": _q(kpf, 90)}
    if rows and all(len(r) > 3 and r[3] is not None for r in rows):
        vis = np.concatenate([r[3] for r in rows])
        m["keypoint_visible_share"] = round(float(vis.mean()), 4)
        m["keypoint_error_visible_px_median"] = _q(kp[vis], 50)
        m["keypoint_error_visible_px_p90"] = _q(kp[vis], 90)
    if rows and all(len(r) > 4 and r[4] is not None for r in rows):
        inside = np.concatenate([r[4] for r in rows])
        m["keypoint_in_crop_share"] = round(float(inside.mean()), 4)
        m["keypoint_error_in_crop_px_median"] = _q(kp[inside], 50)
        m["keypoint_error_in_crop_px_p90"] = _q(kp[inside], 90)
    for t in PCK_THRESHOLDS_PX:
        m[f"pck_{t:g}px"] = round(float(np.mean(kp <= t)), 4) if len(kp) else None
    m["pose_failure_rate"] = round(1 - len(poses) / len(rows), 4) if rows else None
    for key in ("position_error_mm", "axis_error_deg", "add_s_mm", "mssd_mm", "mspd_px"):
        vals = [p[key] for p in poses if key in p]
        m[f"{key}_median"] = _q(vals, 50)
        m[f"{key}_p90"] = _q(vals, 90)
    m["flip_rate"] = round(float(np.mean([p["flipped"] for p in poses])), 4) if poses else None
    m.update(bop_recalls([r[2] for r in rows]))
    return m


def format_table(report: dict) -> str:
    """A plain-text summary of an evaluation report."""
    cols = ("n", "keypoint_error_px_median", "keypoint_error_visible_px_median",
            "keypoint_error_in_crop_px_median", "pck_2px",
            "position_error_mm_median", "axis_error_deg_median", "flip_rate",
            "add_s_mm_median", "mssd_mm_median", "mspd_px_median", "add_s_recall", "ar_mssd",
            "ar_mspd")
    heads = ("n", "kp px", "visible px", "in crop px", "PCK@2", "pos mm", "axis deg", "flip",
             "ADD-S mm", "MSSD mm", "MSPD px", "ADD-S<.1d", "AR MSSD", "AR MSPD")
    return metrics_table(report, cols, heads, digits=2)


def metrics_table(report: dict, cols: tuple[str, ...], heads: tuple[str, ...], *,
                  digits: int, first: tuple[tuple[str, str], ...] = ()) -> str:
    """Rows of ``report``'s metrics ``cols`` under ``heads``: the ``first`` (label, key)
    rows, then per camera, then per scenario and camera ('-' where a metric is None)."""
    lines = [f"{'':24s}" + "".join(f"{h:>10s}" for h in heads)]

    def row(name: str, m: dict) -> str:
        cells = []
        for c in cols:
            v = m.get(c)
            cells.append(f"{'-':>10s}" if v is None else (f"{v:>10d}" if c == "n" else
                                                          f"{v:>10.{digits}f}"))
        return f"{name:24s}" + "".join(cells)

    lines += [row(label, report[key]) for label, key in first]
    for cam, m in report["by_camera"].items():
        lines.append(row(f"camera {cam}", m))
    for scn, m in report["by_scenario"].items():
        for cam, mc in m.get("by_camera", {}).items():
            lines.append(row(f"{scn}/{cam}", mc))
    return "\n".join(lines)
