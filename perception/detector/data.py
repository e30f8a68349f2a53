"""Rendered full frames with tube boxes for the stage-1 detector (resumable, parallel).

The folder layout is :mod:`perception.shards`' (``dataset.json``, ``shards/``,
``manifest.jsonl``) with ``"kind": "detector"``. Each record is one camera frame:

- ``image``: the frame resized (area filter) to ``STORE_SIZE`` (416 x 312 for
  the 4:3 cameras), uint8 RGB; the network's letterbox is applied at load time.
- ``boxes``: ``(MAX_TUBES, 4)`` visible-part boxes x0, y0, x1, y1 in *stored*
  pixels (nan-padded); ``scale`` = stored / full-resolution pixels.
- ``ignore``: tubes too little visible to teach or penalise (visible fraction
  below ``MIN_VISIBLE_FRACTION`` or a box under ``MIN_BOX_PX`` full-resolution
  pixels): the trainer gives them no loss either way and the evaluator treats
  them as COCO "crowd" regions (neither a miss nor a false positive).
- ``visible_fraction``, ``distance_m`` (camera centre to tube centre) per box,
  for recall by visibility and distance.
- ``negative``: frames rendered with every tube moved out of the scene: rocks
  and terrain only, for false positives per image.

Frames: the NavCam pair at its stow pose, ``n_wrist`` wrist views at look poses
(nominal and varied, from the sampler that :mod:`fetch_tasks.views` hands in),
and per scene ``negatives`` tube-free frames (NavCam left, then the first wrist view).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from perception.cameras import CAMERA_CODES, CAMERA_GROUPS, INV_CAMERA_CODES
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

STORE_SIZE = (416, 312)
MAX_TUBES = 8
FRAME_ARRAYS = ("image", "boxes", "ignore", "visible_fraction", "distance_m", "n_boxes",
                "scale", "camera", "seed", "scenario", "view", "negative")


def _hide_tubes(world) -> None:
    """Moves every tube 50 m below the terrain (kinematically, for rendering only)."""
    import mujoco

    for tube in world.tubes:
        adr = world.model.jnt_qposadr[world.model.body_jntadr[tube.body_id]]
        world.data.qpos[adr:adr + 3] = (0.0, 0.0, -50.0)
    mujoco.mj_forward(world.model, world.data)


def render_scene_frames(scenario_name: str, seed: int, renderer, *,
                        wrist_poser: WristPoser | None, n_wrist: int = 4,
                        negatives: int = 2, cameras: str = "all",
                        store_scale: float = 0.0, with_masks: bool = False) -> list[dict]:
    """Frames of one scene: NavCam pair, wrist views, tube-free negatives.

    Args:
        cameras: 'all', 'navcam' (the pair and its negative only) or 'wrist'.
        store_scale: stored pixels per frame pixel (0: every frame 416 px wide).
        with_masks: also return ``masks``, each box's visible mask at the stored size
            (area-resampled, then half-covered pixels kept): what a COCO export needs.
    """
    world = build_scene(load_scenario(scenario_name), seed)
    renderer.bind(world)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 4242]))
    qs = wrist_poser(world, rng, n_wrist) if wrist_poser is not None and n_wrist > 0 else []
    views: list[tuple[str, int, np.ndarray | None, bool]] = [
        ("navcam_left", 0, None, False), ("navcam_right", 0, None, False),
        *[("wrist", v, q, False) for v, q in enumerate(qs)]]
    neg_views = [("navcam_left", 0, None, True)] + ([("wrist", 0, qs[0], True)] if qs else [])
    views += neg_views[:negatives]
    if cameras != "all":
        views = [v for v in views if v[0].startswith(cameras)]
    records = []
    for camera, view, q, negative in views:
        world.reset("stow")
        if q is not None:
            world.set_arm_q(q)
        if negative:
            _hide_tubes(world)
        cam = world.camera_model(camera)
        labels = renderer.segmentation(camera)
        rgb = renderer.rgb(camera)
        scale = store_scale or STORE_SIZE[0] / cam.width
        size = (int(round(cam.width * scale)), int(round(cam.height * scale)))
        image = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        boxes = np.full((MAX_TUBES, 4), np.nan, np.float32)
        ignore = np.zeros(MAX_TUBES, bool)
        fractions = np.zeros(MAX_TUBES, np.float32)
        distances = np.zeros(MAX_TUBES, np.float32)
        masks = []
        n = 0
        if not negative:
            for tv in tube_views(world, renderer, camera, labels=labels):
                if tv.bbox_xyxy is None:
                    continue
                x0, y0, x1, y1 = tv.bbox_xyxy
                boxes[n] = np.array(tv.bbox_xyxy, np.float32) * scale
                ignore[n] = (tv.visible_fraction < MIN_VISIBLE_FRACTION
                             or max(x1 - x0, y1 - y0) < MIN_BOX_PX)
                fractions[n] = tv.visible_fraction
                distances[n] = np.linalg.norm(tv.T_world_tube[:3, 3] - cam.centre_world)
                if with_masks:
                    small = cv2.resize(tv.mask.astype(np.float32), size,
                                       interpolation=cv2.INTER_AREA)
                    masks.append(small >= 0.5)
                n += 1
        rec = {"image": image, "boxes": boxes, "ignore": ignore,
               "visible_fraction": fractions, "distance_m": distances, "n_boxes": n,
               "scale": scale, "camera": CAMERA_CODES[camera], "seed": seed,
               "scenario": scenario_name, "view": view, "negative": negative}
        if with_masks:
            rec["masks"] = masks
        records.append(rec)
    world.reset("stow")
    return records


def _frame_line(i: int, r: dict) -> dict:
    n = int(r["n_boxes"])
    return {"scenario": r["scenario"], "seed": int(r["seed"]),
            "camera": INV_CAMERA_CODES[int(r["camera"])], "view": int(r["view"]),
            "negative": bool(r["negative"]), "scale": round(float(r["scale"]), 6),
            "boxes": np.round(r["boxes"][:n], 2).tolist(), "ignore": r["ignore"][:n].tolist(),
            "visible_fraction": np.round(r["visible_fraction"][:n], 4).tolist(),
            "distance_m": np.round(r["distance_m"][:n], 3).tolist()}


def _write_frames(out: Path, chunk: Chunk, records: list[dict]) -> int:
    return write_shard(out, chunk.name, records, FRAME_ARRAYS, _frame_line)


def generate(scenarios, seeds, out_dir: str | Path, *, workers: int = 1,
             wrist_poser: WristPoser | None = None, n_wrist: int = 4, negatives: int = 2,
             cameras: str = "all", store_scale: float = 0.0, progress: bool = True,
             command: str = "") -> dict:
    """Renders (or resumes rendering) a detector dataset; returns ``dataset.json`` plus
    ``n_frames``.

    Every frame of one dataset must store at one size (shards stack them): mix
    cameras of different resolutions only with ``store_scale`` 0 (416 px wide),
    or render them into separate datasets (``cameras``) and train on both.
    """
    if cameras not in CAMERA_GROUPS:
        raise ValueError(f"cameras must be one of {', '.join(CAMERA_GROUPS)}, got {cameras!r}")
    meta = generate_shards(
        "detector", scenarios, seeds, out_dir, render=render_scene_frames, write=_write_frames,
        options={"wrist_poser": wrist_poser, "n_wrist": n_wrist, "negatives": negatives,
                 "cameras": cameras, "store_scale": store_scale},
        settings={"store_size": list(STORE_SIZE), "n_wrist": n_wrist, "negatives": negatives,
                  "cameras": cameras, "store_scale": store_scale},
        workers=workers, progress=progress, command=command, unit="frames")
    meta["n_frames"] = meta.pop("n_records")
    return meta


class ImageList:
    """Frames of several sizes, indexable like an array (an int, or an index array)."""

    def __init__(self, images: list[np.ndarray]) -> None:
        self.images = images

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, idx):
        if isinstance(idx, (int, np.integer)):
            return self.images[int(idx)]
        idx = np.asarray(idx)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        return ImageList([self.images[int(i)] for i in idx])


@dataclass
class FrameSet:
    """All frames of one or more detector datasets in memory (arrays as in
    :data:`FRAME_ARRAYS`; ``image`` is an :class:`ImageList` when sizes differ)."""

    arrays: dict

    def __len__(self) -> int:
        return len(self.arrays["image"])

    def subset(self, idx: np.ndarray) -> FrameSet:
        return FrameSet({k: v[idx] for k, v in self.arrays.items()})

    def boxes(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i``'s boxes (n, 4) in stored pixels and their ignore flags (n,)."""
        n = int(self.arrays["n_boxes"][i])
        return self.arrays["boxes"][i, :n], self.arrays["ignore"][i, :n]

    def network_scales(self, frame_scale: float, ids: list[int]) -> list[float] | None:
        """Per stored frame, the resize that brings it to a detector's ``frame_scale``
        (None when the detector letterboxes every frame to its input size)."""
        return [frame_scale / float(self.arrays["scale"][i]) for i in ids] if frame_scale else None


def load(data_dirs, *, scenarios=None) -> FrameSet:
    """Loads every complete shard of one dataset folder or a list of them; corrupt shards
    are skipped with a warning."""
    dirs = [data_dirs] if isinstance(data_dirs, (str, Path)) else list(data_dirs)
    parts = [load_shards(d, "detector", FRAME_ARRAYS, "image") for d in dirs]
    arrays: dict = {k: np.concatenate([p[k] for p in parts]) for k in FRAME_ARRAYS
                    if k != "image"}
    if len(parts) == 1:
        arrays["image"] = parts[0]["image"]
    else:
        arrays["image"] = ImageList([im for p in parts for im in p["image"]])
    fs = FrameSet(arrays)
    if scenarios:
        fs = fs.subset(np.isin(fs.arrays["scenario"], list(scenarios)))
    return fs
