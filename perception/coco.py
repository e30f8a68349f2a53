"""COCO: rendered frames exported as a COCO instances file for detectors, and COCO files
read back to evaluate the tube detector on them (ours, or anyone's annotated images).

:func:`export` writes::

    DIR/images/NAME.png              the frames (NavCam pair, wrist views, tube-free ones)
    DIR/annotations/instances.json   COCO "instances": images, annotations, categories
    DIR/dataset.json, shards/, manifest.jsonl   the resumable generation's book-keeping
                                     (:mod:`perception.keypoints.data`; ``"kind": "coco"``)

The frames are those of ``fetchbench dataset detector`` for the same seeds and options
(:func:`perception.detector.data.render_scene_frames`): the NavCam pair at its stow
pose, ``n_wrist`` wrist views and ``negatives`` frames with every tube moved away, at
``store_scale`` stored pixels per camera pixel (1, the default here: full resolution).
An annotation is a tube's visible part: ``bbox`` (x, y, w, h) around its visible mask,
``segmentation`` that mask as compressed RLE (``pycocotools.mask.encode``), ``area`` its
pixels. ``iscrowd`` 1 marks the tubes the detector is neither taught nor scored on
(under 30 % visible or a box under 10 camera pixels, as in the detector's data): COCO's
evaluation then counts a detection on one neither right nor wrong.

Extra fields under ``"fetchbench"`` (COCO readers ignore them): per image the scenario,
seed, camera, view, ``negative`` and ``scale``; per annotation ``visible_fraction`` and
``distance_m``. Reading a file without them (:func:`load_frames`) treats every image
as a positive frame of camera ``other`` at its own resolution.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from perception.cameras import CAMERA_CODES, CAMERA_GROUPS, INV_CAMERA_CODES
from perception.detector.data import FrameSet, ImageList, render_scene_frames
from perception.shards import (
    Chunk,
    DatasetError,
    WristPoser,
    as_ranges,
    generate_shards,
    write_shard,
)
from sim.errors import FetchbenchError

CATEGORY = {"id": 1, "name": "sample_tube", "supercategory": "tube"}
INDEX_ARRAYS = ("seed", "scenario", "camera", "view", "negative", "n_boxes")
ANNOTATIONS = Path("annotations") / "instances.json"


class CocoError(FetchbenchError):
    """A COCO file or its images cannot be used."""


class CocoImageError(CocoError):
    """An image a COCO file names is missing or unreadable.

    Attributes:
        path: the image file looked for.
        images_dir: the folder the file's image names were taken relative to.
    """

    def __init__(self, message: str, *, path=None, images_dir=None) -> None:
        super().__init__(message)
        self.path, self.images_dir = path, images_dir


class CocoCategoryError(CocoError):
    """A COCO file has no tube category of the name asked for, or several and none asked.

    Attributes:
        path: the annotations file.
        category: the category asked for (None: none was).
        names: the file's category names.
    """

    def __init__(self, message: str, *, path=None, category=None,
                 names: tuple = ()) -> None:
        super().__init__(message)
        self.path, self.category, self.names = path, category, tuple(names)


def image_name(scenario: str, seed: int, camera: str, view: int, negative: bool) -> str:
    return f"{scenario}-{seed:07d}-{camera}-{view}{'-empty' if negative else ''}.png"


def rle(mask: np.ndarray) -> dict:
    """COCO's compressed RLE of a (H, W) bool mask, JSON-ready."""
    from pycocotools import mask as mask_utils

    r = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(r["size"][0]), int(r["size"][1])], "counts": r["counts"].decode()}


def render_scene(scenario_name: str, seed: int, renderer, *, out: str,
                 wrist_poser: WristPoser | None, n_wrist: int = 4, negatives: int = 2,
                 cameras: str = "all", store_scale: float = 1.0) -> list[dict]:
    """Renders one scene's frames into ``out/images/`` and returns one record per frame
    with its COCO image and annotation entries (ids are given when the file is written)."""
    frames = render_scene_frames(scenario_name, seed, renderer, wrist_poser=wrist_poser,
                                 n_wrist=n_wrist, negatives=negatives, cameras=cameras,
                                 store_scale=store_scale, with_masks=True)
    images = Path(out) / "images"
    images.mkdir(parents=True, exist_ok=True)
    records = []
    for f in frames:
        camera = INV_CAMERA_CODES[int(f["camera"])]
        name = image_name(scenario_name, seed, camera, int(f["view"]), bool(f["negative"]))
        tmp = images / f".{name}.tmp.png"
        if not cv2.imwrite(str(tmp), cv2.cvtColor(f["image"], cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {images / name}")
        os.replace(tmp, images / name)
        h, w = f["image"].shape[:2]
        anns = []
        for k in range(int(f["n_boxes"])):
            x0, y0, x1, y1 = (float(v) for v in f["boxes"][k])
            m = f["masks"][k]
            anns.append({"category_id": CATEGORY["id"], "bbox": [x0, y0, x1 - x0, y1 - y0],
                         "area": float(m.sum()), "segmentation": rle(m),
                         "iscrowd": int(bool(f["ignore"][k])),
                         "fetchbench": {"visible_fraction": float(f["visible_fraction"][k]),
                                        "distance_m": float(f["distance_m"][k])}})
        records.append({
            "seed": seed, "scenario": scenario_name, "camera": int(f["camera"]),
            "view": int(f["view"]), "negative": bool(f["negative"]), "n_boxes": len(anns),
            "coco_image": {"file_name": name, "width": w, "height": h,
                           "fetchbench": {"scenario": scenario_name, "seed": seed,
                                          "camera": camera, "view": int(f["view"]),
                                          "negative": bool(f["negative"]),
                                          "scale": float(f["scale"])}},
            "coco_annotations": anns})
    return records


def _index_line(i: int, r: dict) -> dict:
    return {"image": r["coco_image"], "annotations": r["coco_annotations"]}


def _write_index(out: Path, chunk: Chunk, records: list[dict]) -> int:
    return write_shard(out, chunk.name, records, INDEX_ARRAYS, _index_line)


def write_annotations(out: Path) -> dict:
    """Assembles ``annotations/instances.json`` from the manifest (ids in manifest order)."""
    images, anns = [], []
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        image_id = len(images) + 1
        images.append({"id": image_id, **r["image"]})
        for a in r["annotations"]:
            anns.append({"id": len(anns) + 1, "image_id": image_id, **a})
    coco = {"info": {"description": "fetchbench rendered frames (perception/coco.py)",
                     "version": "1"},
            "licenses": [], "images": images, "annotations": anns, "categories": [CATEGORY]}
    path = out / ANNOTATIONS
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(coco))
    os.replace(tmp, path)
    return coco


def export(scenarios: Sequence[str], seeds: Sequence[int], out_dir: str | Path, *,
           cameras: str = "all", wrist_poser: WristPoser | None = None, n_wrist: int = 4,
           negatives: int = 2, store_scale: float = 1.0, workers: int = 1,
           progress: bool = True, command: str = "") -> dict:
    """Renders (or resumes) a COCO export; returns ``dataset.json`` plus ``n_images`` and
    ``n_annotations``."""
    if cameras not in CAMERA_GROUPS:
        raise ValueError(f"cameras must be one of {', '.join(CAMERA_GROUPS)}, got {cameras!r}")
    if not 0 < store_scale <= 1:
        raise ValueError(f"store_scale must be in (0, 1], got {store_scale}")
    out = Path(out_dir)
    meta = generate_shards(
        "coco", scenarios, seeds, out, render=render_scene, write=_write_index,
        options={"out": str(out), "wrist_poser": wrist_poser, "n_wrist": n_wrist,
                 "negatives": negatives, "cameras": cameras, "store_scale": store_scale},
        settings={"n_wrist": n_wrist, "negatives": negatives, "cameras": cameras,
                  "store_scale": store_scale},
        workers=workers, progress=progress, command=command, unit="frames")
    coco = write_annotations(out)
    meta.pop("n_records")
    return {**meta, "n_images": len(coco["images"]), "n_annotations": len(coco["annotations"])}


# -- reading -----------------------------------------------------------------------------
def load_frames(annotations: str | Path, images_dir: str | Path, *,
                category: str | int | None = None) -> FrameSet:
    """The images and boxes of a COCO instances file as the detector's evaluation takes them.

    Args:
        annotations: the instances JSON.
        images_dir: the folder its ``file_name`` entries are relative to.
        category: the tubes' category id or name; by default ``sample_tube``, or the
            file's only category.
    """
    path = Path(annotations)
    try:
        coco = json.loads(path.read_text())
    except FileNotFoundError:
        raise CocoError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise CocoError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(coco, dict) or "images" not in coco or "annotations" not in coco:
        raise CocoError(f"{path} is not a COCO instances file (needs images and annotations)")
    cat_id = _category_id(coco.get("categories", []), category, path)
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        if a.get("category_id") == cat_id:
            by_image.setdefault(a["image_id"], []).append(a)
    entries = sorted(coco["images"], key=lambda im: im["id"])
    if not entries:
        raise CocoError(f"{path} lists no images")
    n_max = max([len(v) for v in by_image.values()] + [1])
    n = len(entries)
    arrays: dict = {"boxes": np.full((n, n_max, 4), np.nan, np.float32),
                    "ignore": np.zeros((n, n_max), bool),
                    "visible_fraction": np.full((n, n_max), np.nan, np.float32),
                    "distance_m": np.full((n, n_max), np.nan, np.float32),
                    "n_boxes": np.zeros(n, int), "scale": np.ones(n),
                    "camera": np.full(n, CAMERA_CODES["other"]), "seed": np.full(n, -1),
                    "scenario": np.full(n, path.stem, dtype=object), "view": np.zeros(n, int),
                    "negative": np.zeros(n, bool)}
    images = []
    root = Path(images_dir)
    for i, im in enumerate(entries):
        p = root / im["file_name"]
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CocoImageError(f"{p}: missing or not an image (the file names are "
                                 f"relative to {root})", path=p, images_dir=root)
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        fb = im.get("fetchbench", {})
        if fb:
            arrays["scale"][i] = float(fb.get("scale", 1.0))
            arrays["camera"][i] = CAMERA_CODES.get(fb.get("camera"), CAMERA_CODES["other"])
            arrays["seed"][i] = int(fb.get("seed", -1))
            arrays["scenario"][i] = str(fb.get("scenario", path.stem))
            arrays["view"][i] = int(fb.get("view", 0))
            arrays["negative"][i] = bool(fb.get("negative", False))
        anns = by_image.get(im["id"], [])
        arrays["n_boxes"][i] = len(anns)
        for k, a in enumerate(anns):
            x, y, w, h = (float(v) for v in a["bbox"])
            arrays["boxes"][i, k] = (x, y, x + w, y + h)
            arrays["ignore"][i, k] = bool(a.get("iscrowd", 0) or a.get("ignore", 0))
            afb = a.get("fetchbench", {})
            arrays["visible_fraction"][i, k] = afb.get("visible_fraction", np.nan)
            arrays["distance_m"][i, k] = afb.get("distance_m", np.nan)
    arrays["scenario"] = arrays["scenario"].astype(str)
    shapes = {im.shape for im in images}
    arrays["image"] = np.stack(images) if len(shapes) == 1 else ImageList(images)
    return FrameSet(arrays)


def _category_id(categories: list[dict], category, path: Path) -> int:
    names = {c.get("name"): c["id"] for c in categories}
    if category is None:
        if CATEGORY["name"] in names:
            return names[CATEGORY["name"]]
        if len(categories) == 1:
            return categories[0]["id"]
        raise CocoCategoryError(f"{path} has {len(categories)} categories "
                                f"({', '.join(map(str, names))}); name the tubes' one",
                                path=path, names=tuple(names))
    if isinstance(category, str) and not category.isdigit():
        if category not in names:
            raise CocoCategoryError(f"{path} has no category {category!r} "
                                    f"({', '.join(map(str, names))})", path=path,
                                    category=category, names=tuple(names))
        return names[category]
    return int(category)


def seed_ranges(frames: FrameSet) -> list[list[int]]:
    """The fetchbench scene seeds of a file's images as [start, stop) ranges ([] if none)."""
    return as_ranges(int(s) for s in frames.arrays["seed"] if s >= 0)


__all__ = ["export", "load_frames", "write_annotations", "CocoError", "DatasetError"]
