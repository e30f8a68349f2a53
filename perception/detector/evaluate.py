"""Evaluating the detector: COCO AP (pycocotools), precision-recall, recall by
visibility and distance, false positives on rock-only frames.

AP is COCO's: 101-point interpolated precision, AP@0.5 and the mean over IoU
0.50:0.05:0.95, computed by ``pycocotools.cocoeval.COCOeval``. Ignored tubes
(too little visible) are COCO "crowd" regions: a detection on one is neither a
true nor a false positive, and missing one costs nothing.

At the operating threshold (the detector's ``score_threshold``) a tube counts
as found when a detection overlaps it by IoU >= 0.5 (greedy, best score first).
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from perception.cameras import INV_CAMERA_CODES
from perception.detector.boxes import Detection, box_iou
from perception.detector.data import FrameSet
from perception.figures import pyplot, save_figure

if TYPE_CHECKING:  # the detector's users pass it in; scoring alone needs no PyTorch
    from perception.detector.model import TubeDetector

VISIBLE_BINS = ((0.3, 0.5), (0.5, 0.8), (0.8, 1.01))
DISTANCE_BINS_M = ((0.0, 0.6), (0.6, 1.7), (1.7, 2.2), (2.2, 9.9))
MATCH_IOU = 0.5
LOOSE_IOU = 0.25  # "found at all": a box that overlaps the labelled one by a quarter


def coco_ap(gts: Sequence[tuple[np.ndarray, np.ndarray]],
            preds: Sequence[Sequence[Detection]]) -> dict:
    """COCO AP of ``preds`` (per image, detections) against ``gts`` (per image,
    boxes (n, 4) xyxy and ignore flags (n,)).

    Returns ``ap50``, ``ap50_95``, ``n_images``, ``n_tubes`` (not ignored) and
    ``pr50``: (recall, precision) lists of the 101-point curve at IoU 0.5.
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, anns, dets = [], [], []
    n_tubes = 0
    for i, ((boxes, ignore), ds) in enumerate(zip(gts, preds, strict=True)):
        images.append({"id": i + 1, "width": 1, "height": 1})
        for b, ign in zip(np.asarray(boxes, float).reshape(-1, 4), ignore, strict=True):
            w, h = b[2] - b[0], b[3] - b[1]
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1,
                         "bbox": [float(b[0]), float(b[1]), float(w), float(h)],
                         "area": float(w * h), "iscrowd": int(bool(ign))})
            n_tubes += not ign
        for d in ds:
            b = d.box_xyxy
            dets.append({"image_id": i + 1, "category_id": 1, "score": float(d.score),
                         "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]),
                                  float(b[3] - b[1])]})
    recall = np.linspace(0, 1, 101)
    empty = {"ap50": 0.0, "ap50_95": 0.0, "n_images": len(images), "n_tubes": n_tubes,
             "pr50": [recall.tolist(), np.zeros(101).tolist()]}
    if n_tubes == 0:
        return {**empty, "ap50": float("nan"), "ap50_95": float("nan")}
    if not dets:
        return empty
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints as it goes
        gt = COCO()
        gt.dataset = {"images": images, "annotations": anns,
                      "categories": [{"id": 1, "name": "tube"}]}
        gt.createIndex()
        dt = gt.loadRes(dets)
        ev = COCOeval(gt, dt, "bbox")
        ev.params.maxDets = [1, 10, 100]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    prec = ev.eval["precision"][0, :, 0, 0, 2]  # IoU 0.5, all recall thresholds, class, all areas
    prec = np.where(prec < 0, 0.0, prec)
    return {"ap50": float(ev.stats[1]), "ap50_95": float(ev.stats[0]), "n_images": len(images),
            "n_tubes": n_tubes, "pr50": [recall.tolist(), prec.tolist()]}


def match(boxes: np.ndarray, dets: Sequence[Detection], iou: float = MATCH_IOU) -> np.ndarray:
    """For each box, whether a detection (greedy, best score first) overlaps it by ``iou``."""
    found = np.zeros(len(boxes), bool)
    if len(boxes) == 0 or not dets:
        return found
    ious = box_iou(np.array([d.box_xyxy for d in dets]), boxes)
    for d in np.argsort([-d.score for d in dets], kind="stable"):
        free = np.where(found, -1.0, ious[d])
        g = int(np.argmax(free))
        if free[g] >= iou:
            found[g] = True
    return found


def evaluate(detector: TubeDetector, frames: FrameSet, *, batch: int = 8,
             progress: bool = False) -> dict:
    """The full report on ``frames`` (detections on the stored frames, brought to the
    detector's frame scale when it has one)."""
    from tqdm import tqdm

    n = len(frames)
    all_dets: list[list[Detection]] = []
    low = min(0.001, detector.score_threshold)
    for k in tqdm(range(0, n, batch), desc="detecting", unit="batch", disable=not progress):
        ids = list(range(k, min(n, k + batch)))
        all_dets += detector.detect([frames.arrays["image"][i] for i in ids],
                                    score_threshold=low,
                                    scales=frames.network_scales(detector.config.frame_scale, ids))
    op = detector.score_threshold
    op_dets = [[d for d in ds if d.score >= op] for ds in all_dets]
    a = frames.arrays
    gts = [frames.boxes(i) for i in range(n)]
    positive = ~a["negative"].astype(bool)
    report: dict = {"score_threshold": op, "n_frames": int(n)}
    pos_idx = np.flatnonzero(positive)
    overall = coco_ap([gts[i] for i in pos_idx], [all_dets[i] for i in pos_idx])
    report.update({k: overall[k] for k in ("ap50", "ap50_95", "n_images", "n_tubes")})
    report["pr50"] = overall["pr50"]

    pr_by: dict[str, list] = {}

    def sub(mask: np.ndarray, name: str = "") -> dict:
        idx = np.flatnonzero(mask & positive)
        r = coco_ap([gts[i] for i in idx], [all_dets[i] for i in idx])
        if name:
            pr_by[name] = r["pr50"]
        return {"ap50": r["ap50"], "ap50_95": r["ap50_95"], "n": r["n_tubes"],
                "n_images": r["n_images"]}

    report["by_scenario"] = {s: sub(a["scenario"] == s, s) for s in sorted(set(a["scenario"]))}
    report["pr50_by_scenario"] = pr_by
    cams = {"navcam": np.isin(a["camera"], [0, 1]), "wrist": a["camera"] == 2}
    report["by_camera"] = {c: sub(m) for c, m in cams.items() if (m & positive).any()}
    # Recall at the operating threshold, by visible fraction and distance (not ignored tubes).
    rows, row_scenarios = [], []
    for i in pos_idx:
        boxes, ignore = gts[i]
        found = match(boxes, op_dets[i])
        loose = match(boxes, op_dets[i], iou=LOOSE_IOU)
        nb = len(boxes)
        for g in range(nb):
            rows.append((bool(ignore[g]), float(a["visible_fraction"][i, g]),
                         float(a["distance_m"][i, g]), bool(found[g]), int(a["camera"][i]),
                         bool(loose[g])))
            row_scenarios.append(str(a["scenario"][i]))
    rows_a = np.array(rows, dtype=float).reshape(-1, 6)
    taught = rows_a[:, 0] == 0
    row_scenarios_a = np.array(row_scenarios)

    def recall(m: np.ndarray, column: int = 3) -> dict:  # column 5: found at LOOSE_IOU
        k = int(m.sum())
        return {"recall": round(float(rows_a[m, column].mean()), 4) if k else None, "n": k}

    report["recall_at_threshold"] = recall(taught)
    report["recall_by_visible_fraction"] = {
        f"{lo:.1f}-{min(hi, 1.0):.1f}": recall(taught & (rows_a[:, 1] >= lo) & (rows_a[:, 1] < hi))
        for lo, hi in VISIBLE_BINS}
    report["recall_ignored_tubes"] = recall(~taught)
    # Found at all, or found with a box that matches: a tube found at IoU >= LOOSE_IOU but
    # not at MATCH_IOU was seen, with a box short of the labelled one (a dust film hides
    # the part of the tube under it, which the label counts).
    by_scenario = {s: taught & (row_scenarios_a == s) for s in sorted(set(row_scenarios))}
    report["recall_by_scenario"] = {
        s: {**recall(m), f"recall_iou{LOOSE_IOU:g}": recall(m, 5)["recall"]}
        for s, m in by_scenario.items()}
    report["recall_by_distance_m"] = {
        f"{lo:.1f}-{hi:.1f}": recall(taught & (rows_a[:, 2] >= lo) & (rows_a[:, 2] < hi))
        for lo, hi in DISTANCE_BINS_M}
    # Precision at the threshold, and false positives on rock-only frames.
    n_det = sum(len(op_dets[i]) for i in pos_idx)
    tp = int(rows_a[taught, 3].sum())
    report["precision_at_threshold"] = round(tp / n_det, 4) if n_det else None
    neg_idx = np.flatnonzero(~positive)
    fp = [len(op_dets[i]) for i in neg_idx]
    report["rock_only"] = {
        "frames": int(len(neg_idx)),
        "false_positives_per_image": round(float(np.mean(fp)), 4) if fp else None,
        "frames_with_a_false_positive": round(float(np.mean(np.array(fp) > 0)), 4) if fp else None,
        "by_camera": {INV_CAMERA_CODES[c].split("_")[0]: round(float(np.mean(
            [f for f, i in zip(fp, neg_idx, strict=True) if a["camera"][i] == c])), 4)
            for c in sorted(set(a["camera"][neg_idx].tolist()))}}
    return report


def format_table(report: dict) -> str:
    """Markdown tables: AP per scenario and camera, recall by visibility and distance."""
    lines = ["| set | tubes | AP@0.5 | AP@[.5:.95] |", "|---|---:|---:|---:|",
             f"| **all** | {report['n_tubes']} | {report['ap50']:.3f} | "
             f"{report['ap50_95']:.3f} |"]
    for group in ("by_scenario", "by_camera"):
        for name, r in report[group].items():
            lines.append(f"| {name} | {r['n']} | {r['ap50']:.3f} | {r['ap50_95']:.3f} |")
    thr = report["score_threshold"]
    lines += ["", f"At score >= {thr}: recall {report['recall_at_threshold']['recall']}, "
              f"precision {report['precision_at_threshold']}; rock-only frames: "
              f"{report['rock_only']['false_positives_per_image']} false positives per image "
              f"({report['rock_only']['frames']} frames).", "",
              "| visible fraction | tubes | recall |", "|---|---:|---:|"]
    for k, r in report["recall_by_visible_fraction"].items():
        lines.append(f"| {k} | {r['n']} | {r['recall']} |")
    r = report["recall_ignored_tubes"]
    lines.append(f"| ignored (< 0.3 or < 10 px) | {r['n']} | {r['recall']} |")
    if "recall_by_scenario" in report:
        lines += ["", f"| scenario | tubes | recall (IoU >= {MATCH_IOU:g}) | found (IoU >= "
                  f"{LOOSE_IOU:g}) |", "|---|---:|---:|---:|"]
        for k, r in report["recall_by_scenario"].items():
            lines.append(f"| {k} | {r['n']} | {r['recall']} | {r[f'recall_iou{LOOSE_IOU:g}']} |")
    lines += ["", "| distance (m) | tubes | recall |", "|---|---:|---:|"]
    for k, r in report["recall_by_distance_m"].items():
        lines.append(f"| {k} | {r['n']} | {r['recall']} |")
    return "\n".join(lines)


def plot_pr(report: dict, path: Path) -> None:
    """Precision-recall curve at IoU 0.5 (the paper's figure), one line per scenario set."""
    plt = pyplot()

    rec, prec = report["pr50"]
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(rec, prec, lw=2, label=f"all scenarios (AP@0.5 = {report['ap50']:.3f})")
    for name, r in report.get("pr50_by_scenario", {}).items():
        ax.plot(r[0], r[1], lw=1, alpha=0.8, label=name)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.01)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("tube detector, held-out seeds, IoU 0.5")
    save_figure(fig, path, dpi=120)


def write_json(report: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1) + "\n")


def pick_examples(frames: FrameSet, n: int = 6, seed: int = 0) -> list[int]:
    """Positive frames for a picture: alternately NavCam and wrist, across scenarios."""
    a = frames.arrays
    rng = np.random.default_rng(seed)
    out: list[int] = []
    pos = ~a["negative"].astype(bool)
    for k in range(n):
        cams = [0, 1] if k % 2 == 0 else [2]
        scen = sorted(set(a["scenario"]))[k % len(set(a["scenario"]))]
        idx = np.flatnonzero(pos & np.isin(a["camera"], cams) & (a["scenario"] == scen))
        idx = np.setdiff1d(idx, out)
        if not len(idx):  # an external data set's cameras: any positive frame
            idx = np.setdiff1d(np.flatnonzero(pos), out)
        if len(idx):
            out.append(int(rng.choice(idx)))
    return out


def plot_examples(detector: TubeDetector, frames: FrameSet, idx: Sequence[int],
                  path: Path) -> None:
    """Frames with the true boxes (green; ignored: grey) and the detections (red, score)."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    cols = 3
    rows = max(1, int(np.ceil(len(idx) / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows))
    for ax in np.atleast_1d(axes).ravel():
        ax.axis("off")
    a = frames.arrays
    for ax, i in zip(np.atleast_1d(axes).ravel(), idx, strict=False):
        ax.imshow(a["image"][i])
        boxes, ignore = frames.boxes(i)
        for b, ign in zip(boxes, ignore, strict=True):
            ax.add_patch(Rectangle(b[:2], *(b[2:] - b[:2]), fill=False, lw=1.2,
                                   ec="0.6" if ign else "lime"))
        for d in detector.detect(a["image"][i], scales=frames.network_scales(
                detector.config.frame_scale, [i])):
            b = d.box_xyxy
            ax.add_patch(Rectangle(b[:2], *(b[2:] - b[:2]), fill=False, lw=1.0, ec="red",
                                   ls="--"))
            ax.text(b[0], b[1] - 2, f"{d.score:.2f}", color="red", fontsize=7)
        ax.set_title(f"{a['scenario'][i]} seed {int(a['seed'][i])} "
                     f"{INV_CAMERA_CODES[int(a['camera'][i])]}", fontsize=8)
    fig.suptitle("held-out frames: truth (green; grey = ignored) and detections (red)",
                 fontsize=9)
    save_figure(fig, path)
