"""Rendered keypoint crops: the stage-2 data set, its shard arrays and loading.

The folder is :mod:`perception.shards`' (``dataset.json``, ``shards/``,
``manifest.jsonl``) with ``"kind": "keypoints"``; each record is one crop
(:data:`SHARD_ARRAYS`), and each shard's ``.jsonl`` line gives its scenario,
seed, camera, K, T_cam_tube, keypoints and visibility.

Crops are cut around the tube's true visible box jittered the way a detector
errs (:func:`perception.crops.jitter_box`), from the NavCam pair at its stow
pose and from the wrist camera at several look poses per scene.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.cameras import CAMERA_CODES, INV_CAMERA_CODES
from perception.crops import CROP_SIZE, cut, jitter_box, make_crop
from perception.shards import (
    MIN_BOX_PX,
    MIN_VISIBLE_FRACTION,
    Chunk,
    WristPoser,
    generate_shards,
    load_shards,
    write_shard,
)
from sim.scenario import load_scenario
from sim.scene import build_scene
from sim.truth import tube_views
from sim.tube import SCHEMES

SHARD_ARRAYS = ("rgb", "mask", "K", "A", "K_frame", "T_cam_tube", "T_world_cam",
                "kp_paper8", "vis_paper8", "kp_axis", "vis_axis", "visible_fraction",
                "camera", "seed", "scenario", "tube", "view", "jitter", "box")


def render_scene_crops(scenario_name: str, seed: int, renderer, *, wrist_poser: WristPoser | None,
                       n_wrist: int = 4, jitters: int = 2, size: int = CROP_SIZE,
                       min_visible: float = MIN_VISIBLE_FRACTION,
                       jitter_boxes: bool = True) -> list[dict]:
    """Crops of every sufficiently visible tube in the NavCam pair and ``n_wrist`` wrist views.

    ``jitter_boxes=False`` cuts one crop per tube and view around its true visible box
    (``jitter`` 0), as :func:`perception.bop.crops_from_bop` does from a BOP folder.
    """
    scenario = load_scenario(scenario_name)
    world = build_scene(scenario, seed)
    renderer.bind(world)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7331]))
    views: list[tuple[str, int, np.ndarray | None]] = [("navcam_left", 0, None),
                                                       ("navcam_right", 0, None)]
    if wrist_poser is not None and n_wrist > 0:
        for v, q in enumerate(wrist_poser(world, rng, n_wrist)):
            views.append(("wrist", v, q))
    records = []
    for camera, view, q in views:
        if q is None:
            world.reset("stow")
        else:
            world.set_arm_q(q)
        cam = world.camera_model(camera)
        labels = renderer.segmentation(camera)
        rgb = renderer.rgb(camera)
        for tv_index, tv in enumerate(tube_views(world, renderer, camera, labels=labels)):
            if tv.bbox_xyxy is None or tv.visible_fraction < min_visible:
                continue
            x0, y0, x1, y1 = tv.bbox_xyxy
            if max(x1 - x0, y1 - y0) < MIN_BOX_PX:
                continue
            T_cam_tube = cam.T_cam_world @ tv.T_world_tube_canonical
            for j in range(jitters if jitter_boxes else 1):
                box = jitter_box(tv.bbox_xyxy, rng) if jitter_boxes else \
                    tuple(float(v) for v in tv.bbox_xyxy)
                crop = make_crop(rgb, cam.K, box, size)
                mask = cut(tv.mask.astype(np.uint8), crop.A, size, nearest=True) > 0
                rec = {"rgb": crop.rgb, "mask": mask, "K": crop.K, "A": crop.A,
                       "K_frame": cam.K, "T_cam_tube": T_cam_tube, "T_world_cam": cam.T_world_cam,
                       "visible_fraction": tv.visible_fraction,
                       "camera": CAMERA_CODES[camera], "seed": seed, "scenario": scenario_name,
                       "tube": tv_index, "view": view, "jitter": j, "box": np.array(box)}
                for s in SCHEMES:
                    kp = crop.from_frame(tv.keypoints_uv[s])
                    rec[f"kp_{s}"] = kp
                    rec[f"vis_{s}"] = tv.keypoints_visible[s] & in_crop(kp, size)
                records.append(rec)
    world.reset("stow")
    return records


def in_crop(kp: np.ndarray, size: int) -> np.ndarray:
    """(N,) bool: which of the (N, 2) crop-pixel keypoints lie inside a ``size`` crop."""
    return np.isfinite(kp).all(axis=1) & (kp >= -0.5).all(axis=1) & \
        (kp <= size - 0.5).all(axis=1)


def _crop_line(i: int, r: dict) -> dict:
    return {
        "scenario": r["scenario"], "seed": int(r["seed"]),
        "camera": INV_CAMERA_CODES[int(r["camera"])], "view": int(r["view"]),
        "tube": int(r["tube"]), "jitter": int(r["jitter"]), "K": np.round(r["K"], 4).tolist(),
        "T_cam_tube": np.round(r["T_cam_tube"], 6).tolist(),
        "visible_fraction": round(float(r["visible_fraction"]), 4),
        **{f"keypoints_{s}": np.round(r[f"kp_{s}"], 3).tolist() for s in SCHEMES},
        **{f"visible_{s}": r[f"vis_{s}"].tolist() for s in SCHEMES}}


def write_crop_shard(out: Path, chunk: Chunk, records: list[dict]) -> int:
    """Stores one chunk's crops (:data:`SHARD_ARRAYS`) as a shard of a keypoint data set."""
    return write_shard(out, chunk.name, records, SHARD_ARRAYS, _crop_line)


def generate(scenarios: Sequence[str], seeds: Sequence[int], out_dir: str | Path, *,
             workers: int = 1, wrist_poser: WristPoser | None = None, n_wrist: int = 4,
             jitters: int = 2, size: int = CROP_SIZE, progress: bool = True,
             command: str = "") -> dict:
    """Renders (or resumes rendering) a keypoint dataset.

    Returns ``dataset.json``'s content plus ``n_crops``, the crops in the manifest.
    """
    meta = generate_shards(
        "keypoints", scenarios, seeds, out_dir, render=render_scene_crops, write=write_crop_shard,
        options={"wrist_poser": wrist_poser, "n_wrist": n_wrist, "jitters": jitters,
                 "size": size},
        settings={"crop_size": size, "n_wrist": n_wrist, "jitters": jitters},
        workers=workers, progress=progress, command=command, unit="crops")
    meta["n_crops"] = meta.pop("n_records")
    return meta


# -- loading ----------------------------------------------------------------------------
@dataclass
class CropSet:
    """All crops of a dataset in memory (arrays as in :data:`SHARD_ARRAYS`)."""

    arrays: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.arrays["rgb"])

    def subset(self, idx: np.ndarray) -> CropSet:
        return CropSet({k: v[idx] for k, v in self.arrays.items()})

    def keypoints(self, scheme: str) -> tuple[np.ndarray, np.ndarray]:
        return self.arrays[f"kp_{scheme}"], self.arrays[f"vis_{scheme}"]


def load(data_dir: str | Path, *, scenarios: Sequence[str] | None = None) -> CropSet:
    """Loads every complete shard; corrupt shards are skipped with a warning."""
    cs = CropSet(load_shards(data_dir, "keypoints", SHARD_ARRAYS, "rgb"))
    if scenarios:
        cs = cs.subset(np.isin(cs.arrays["scenario"], list(scenarios)))
    return cs


