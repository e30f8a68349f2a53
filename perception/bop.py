"""BOP: rendered scenes exported in the BOP-scenewise format, and BOP folders read back.

The format is the BOP toolkit's (``docs/bop_datasets_format.md``, read by its
``bop_toolkit_lib/inout.py``). :func:`export` writes::

    DIR/models/obj_000001.ply        the tube in millimetres (ASCII PLY, vertex normals)
    DIR/models/models_info.json      diameter, min_x/y/z, size_x/y/z, symmetries_continuous
    DIR/models_eval/                 the same two files (BOP's evaluation scripts read these)
    DIR/test_targets_bop19.json      per image, how many tubes are at least 10 % visible
    DIR/scenes.json                  scene_id -> scenario and seed
    DIR/SPLIT/SCENE_ID/              one scene per (scenario, seed), SCENE_ID as 000000
        rgb/IMID.png                 8-bit RGB; IMID 000000, 000001 ... (see below)
        depth/IMID.png               16-bit: depth in mm = value * depth_scale; 0 = none
        mask/IMID_GTID.png           each tube's whole silhouette, drawn alone (255)
        mask_visib/IMID_GTID.png     the part of it the camera sees (255)
        scene_camera.json            cam_K (row-major), depth_scale, cam_R_w2c (row-major),
                                     cam_t_w2c (mm)
        scene_gt.json                every tube in every image: cam_R_m2c (row-major),
                                     cam_t_m2c (mm), obj_id 1
        scene_gt_info.json           bbox_obj, bbox_visib, px_count_all, px_count_valid,
                                     px_count_visib, visib_fract
        scene_fetchbench.json        what BOP has no field for: scenario, seed, each image's
                                     camera and view, fetchbench's visible fraction
    DIR/dataset.json, shards/, manifest.jsonl   the resumable generation's book-keeping
                                     (:mod:`perception.keypoints.data`; ``"kind": "bop"``)

Images of a scene: the NavCam pair at its stow pose (0 left, 1 right), then the wrist
camera at the look poses ``dataset keypoints`` renders for the same seed (drawn with
the same random stream), so that an export and the internal keypoint evaluation of
the same seeds see the same frames.

Conventions (BOP's, checked against its toolkit): the model frame is the tube frame
(origin at the centre of its 3D box, +Z toward the seal end); the camera frame is
OpenCV's; rotations are written row-major, translations and the model in
millimetres; boxes are (x, y, w, h) of pixel indices with w = x_max - x_min
(``misc.calc_2d_bbox``), (-1, -1, -1, -1) when nothing is visible; ``visib_fract``
= ``px_count_visib / px_count_all`` where ``px_count_all`` counts the silhouette
beyond the image border too. The image renders that border share exactly only
inside the image, so for a tube the border cuts ``px_count_all`` is the in-image
silhouette over its in-view share (:func:`sim.truth.in_view_fraction`) and
``bbox_obj`` the box of its projected mesh. Depth is the renderer's, 0 where the
sky is or past 6.5535 m (the 16-bit range at ``depth_scale`` 0.1 mm).

Symmetry: the tube's body is a surface of revolution, so ``symmetries_continuous``
declares the rotation about +Z through the origin. Its two ends differ (a wider,
flat, bare-titanium seal cap against a white domed closed end), so no discrete
symmetry is declared: a tube turned end for end is a wrong pose. The dust a scene
settles on the upward side breaks the revolution symmetry of the looks, not of the
model; the estimator gives a centre and an axis only (5 DoF), so roll never counts.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from perception.cameras import CAMERA_CODES, CAMERA_GROUPS, INV_CAMERA_CODES
from perception.shards import (
    Chunk,
    DatasetError,
    WristPoser,
    as_ranges,
    generate_shards,
    write_shard,
)
from sim.camera import project_cam
from sim.errors import FetchbenchError
from sim.scenario import load_scenario
from sim.scene import LABEL_SKY, build_scene
from sim.transforms import invert_T
from sim.truth import in_view_fraction, silhouettes_alone, tube_views
from sim.tube import TubeGeometry

FORMAT_VERSION = 1
OBJ_ID = 1
DEPTH_SCALE_MM = 0.1
"""Stored depth value x this = depth in mm (0.1 mm steps up to 6.5535 m)."""
VISIB_GT_MIN = 0.1
"""BOP's smallest visible fraction of a target (test_targets_bop19, its evaluation)."""
SYMMETRIES_CONTINUOUS = ({"axis": [0, 0, 1], "offset": [0, 0, 0]},)
INDEX_ARRAYS = ("scene_id", "im_id", "seed", "scenario", "camera", "view")


class BopError(FetchbenchError):
    """A folder is not (or not enough of) a BOP data set."""


class BopSplitError(BopError):
    """A BOP folder has no split of the name asked for.

    Attributes:
        root: the BOP folder.
        split: the split asked for.
        folders: the folders ``root`` holds (its splits among them).
    """

    def __init__(self, message: str, *, root=None, split: str = "",
                 folders: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.root, self.split, self.folders = root, split, tuple(folders)


# -- the model ---------------------------------------------------------------------------
def model_ply(geometry: TubeGeometry, n_theta: int = 48) -> str:
    """The tube's closed mesh as an ASCII PLY in millimetres with vertex normals."""
    mesh = geometry.trimesh(n_theta)
    v = np.asarray(mesh.vertices) * 1000.0
    n = np.asarray(mesh.vertex_normals)
    f = np.asarray(mesh.faces)
    head = ["ply", "format ascii 1.0", "comment fetchbench sample tube, millimetres",
            f"element vertex {len(v)}", "property float x", "property float y",
            "property float z", "property float nx", "property float ny", "property float nz",
            f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    rows = [f"{a:.6f} {b:.6f} {c:.6f} {d:.6f} {e:.6f} {g:.6f}"
            for (a, b, c), (d, e, g) in zip(v, n, strict=True)]
    faces = [f"3 {i} {j} {k}" for i, j, k in f]
    return "\n".join(head + rows + faces) + "\n"


def read_ply_vertices(path: str | Path) -> np.ndarray:
    """(V, 3) vertex positions of an ASCII PLY (the units it was written in)."""
    lines = Path(path).read_text().splitlines()
    end = lines.index("end_header")
    n = next(int(ln.split()[2]) for ln in lines[:end] if ln.startswith("element vertex"))
    return np.array([[float(x) for x in ln.split()[:3]] for ln in lines[end + 1:end + 1 + n]])


def models_info(geometry: TubeGeometry) -> dict:
    """``models_info.json``'s entry for the tube (millimetres, as BOP's calc_model_info)."""
    from scipy.spatial.distance import pdist

    v = np.asarray(geometry.trimesh().vertices) * 1000.0
    lo, hi = v.min(axis=0), v.max(axis=0)
    return {"diameter": float(pdist(v).max()),
            "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]),
            "size_z": float(hi[2] - lo[2]),
            "symmetries_continuous": [dict(s) for s in SYMMETRIES_CONTINUOUS]}


def write_models(root: Path, geometry: TubeGeometry) -> None:
    for folder in ("models", "models_eval"):
        d = root / folder
        d.mkdir(parents=True, exist_ok=True)
        _write_text(d / f"obj_{OBJ_ID:06d}.ply", model_ply(geometry))
        _write_json(d / "models_info.json", {str(OBJ_ID): models_info(geometry)})


# -- writing a scene ---------------------------------------------------------------------
def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _write_json(path: Path, obj) -> None:
    """One entry per line for dicts keyed by image id (as the BOP toolkit writes them)."""
    if isinstance(obj, dict) and obj and all(isinstance(v, list | dict) for v in obj.values()):
        body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(v)}" for k, v in obj.items())
        text = "{\n" + body + "\n}\n"
    else:
        text = json.dumps(obj, indent=1) + "\n"
    _write_text(path, text)


def _write_png(path: Path, image: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.tmp.png")
    im = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(tmp), im):
        raise OSError(f"could not write {path}")
    os.replace(tmp, path)


def bbox_xywh(mask: np.ndarray) -> list[int]:
    """BOP's box of a mask's pixels: x_min, y_min, x_max - x_min, y_max - y_min."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _projected_bbox(geometry: TubeGeometry, T_cam_tube: np.ndarray,
                    K: np.ndarray) -> list[int] | None:
    """Pixel-index box of the tube's projected mesh (extends beyond the image), or None."""
    v = np.concatenate([geometry.body_mesh().vertices, geometry.cap_mesh().vertices])
    p = v @ T_cam_tube[:3, :3].T + T_cam_tube[:3, 3]
    if (p[:, 2] <= 1e-3).any():
        return None
    uv = project_cam(K, p)
    x0, y0 = np.ceil(uv.min(axis=0)).astype(int)
    x1, y1 = np.floor(uv.max(axis=0)).astype(int)
    return [int(x0), int(y0), int(x1 - x0), int(y1 - y0)]


def render_scene(scenario_name: str, seed: int, renderer, *, out: str, split: str,
                 scene_ids: dict[str, int], wrist_poser: WristPoser | None, n_wrist: int = 4,
                 cameras: str = "all") -> list[dict]:
    """Renders one scene into ``out/split/SCENE_ID/`` and returns one index record per image."""
    world = build_scene(load_scenario(scenario_name), seed)
    renderer.bind(world)
    scene_id = scene_ids[f"{scenario_name}:{seed}"]
    # The same stream and draws as perception.keypoints.data.render_scene_crops: the same views.
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7331]))
    views: list[tuple[str, int, np.ndarray | None]] = [("navcam_left", 0, None),
                                                       ("navcam_right", 0, None)]
    if wrist_poser is not None and n_wrist > 0 and cameras != "navcam":
        views += [("wrist", v, q) for v, q in enumerate(wrist_poser(world, rng, n_wrist))]
    if cameras != "all":
        views = [v for v in views if v[0].startswith(cameras)]
    d = Path(out) / split / f"{scene_id:06d}"
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt, scene_gt_info, images, records = {}, {}, {}, {}, []
    g = world.geometry
    for im_id, (camera, view, q) in enumerate(views):
        world.reset("stow")
        if q is not None:
            world.set_arm_q(q)
        cam = world.camera_model(camera)
        labels = renderer.segmentation(camera)
        rgb = renderer.rgb(camera)
        depth_m = renderer.depth(camera)
        tvs = tube_views(world, renderer, camera, labels=labels)
        alone = silhouettes_alone(world, renderer, camera)
        depth_u = np.round(depth_m.astype(np.float64) * 1000.0 / DEPTH_SCALE_MM)
        valid = (labels != LABEL_SKY) & (depth_u > 0) & (depth_u <= 65535)
        _write_png(d / "rgb" / f"{im_id:06d}.png", rgb)
        _write_png(d / "depth" / f"{im_id:06d}.png", np.where(valid, depth_u, 0).astype(np.uint16))
        T_cam_world = cam.T_cam_world
        scene_camera[im_id] = {"cam_K": cam.K.reshape(-1).tolist(), "depth_scale": DEPTH_SCALE_MM,
                               "cam_R_w2c": T_cam_world[:3, :3].reshape(-1).tolist(),
                               "cam_t_w2c": (T_cam_world[:3, 3] * 1000.0).tolist()}
        gts, infos, tubes = [], [], []
        for gt_id, (tv, sil) in enumerate(zip(tvs, alone, strict=True)):
            T_cam_tube = T_cam_world @ tv.T_world_tube
            gts.append({"cam_R_m2c": T_cam_tube[:3, :3].reshape(-1).tolist(),
                        "cam_t_m2c": (T_cam_tube[:3, 3] * 1000.0).tolist(), "obj_id": OBJ_ID})
            n_sil, n_vis = int(sil.sum()), int(tv.mask.sum())
            in_view = in_view_fraction(g, tv.T_world_tube, cam) if n_sil else 0.0
            truncated = in_view < 0.999
            n_all = int(round(n_sil / in_view)) if truncated and in_view > 0 else n_sil
            n_all = max(n_all, n_vis)
            bbox_obj = [-1, -1, -1, -1]
            if n_vis:
                bbox_obj = (_projected_bbox(g, T_cam_tube, cam.K) if truncated else None) \
                    or bbox_xywh(sil)
            infos.append({"bbox_obj": bbox_obj, "bbox_visib": bbox_xywh(tv.mask),
                          "px_count_all": n_all, "px_count_valid": int((sil & valid).sum()),
                          "px_count_visib": n_vis,
                          "visib_fract": float(n_vis / n_all) if n_all else 0.0})
            _write_png(d / "mask" / f"{im_id:06d}_{gt_id:06d}.png", sil.astype(np.uint8) * 255)
            _write_png(d / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png",
                       tv.mask.astype(np.uint8) * 255)
            tubes.append({"name": world.tubes[gt_id].name,
                          "visible_fraction": round(float(tv.visible_fraction), 6),
                          "distance_m": round(float(np.linalg.norm(
                              tv.T_world_tube[:3, 3] - cam.centre_world)), 4)})
        scene_gt[im_id], scene_gt_info[im_id] = gts, infos
        images[im_id] = {"camera": camera, "view": view, "width": cam.width,
                         "height": cam.height, "tubes": tubes}
        records.append({"scene_id": scene_id, "im_id": im_id, "seed": seed,
                        "scenario": scenario_name, "camera": CAMERA_CODES[camera], "view": view,
                        "visib_fract": [i["visib_fract"] for i in infos]})
    world.reset("stow")
    _write_json(d / "scene_camera.json", scene_camera)
    _write_json(d / "scene_gt.json", scene_gt)
    _write_json(d / "scene_gt_info.json", scene_gt_info)
    _write_json(d / "scene_fetchbench.json", {
        "format_version": FORMAT_VERSION, "scenario": scenario_name, "seed": seed,
        "scene_id": scene_id, "tube_geometry": _geometry_json(g),
        "images": {str(k): v for k, v in images.items()}})
    return records


def scenario_geometry(scenario) -> TubeGeometry:
    """The tube geometry a scenario builds (its overrides of the defaults)."""
    return TubeGeometry(**{k: v for k, v in scenario.tubes.geometry.model_dump().items()
                           if v is not None})


def _geometry_json(g: TubeGeometry) -> dict:
    from dataclasses import asdict

    return asdict(g)


def _index_line(i: int, r: dict) -> dict:
    return {"scene_id": int(r["scene_id"]), "im_id": int(r["im_id"]),
            "scenario": r["scenario"], "seed": int(r["seed"]),
            "camera": INV_CAMERA_CODES[int(r["camera"])], "view": int(r["view"]),
            "visib_fract": [round(v, 6) for v in r["visib_fract"]]}


def _write_index(out: Path, chunk: Chunk, records: list[dict]) -> int:
    return write_shard(out, chunk.name, records, INDEX_ARRAYS, _index_line)


def _assign_scene_ids(out: Path, chunks: list[Chunk]) -> dict:
    """Scene ids of every (scenario, seed) asked for: kept from ``scenes.json``, new ones
    numbered on from the largest, in the order asked."""
    path = out / "scenes.json"
    scenes = json.loads(path.read_text())["scenes"] if path.exists() else []
    ids = {f"{s['scenario']}:{s['seed']}": int(s["scene_id"]) for s in scenes}
    nxt = max(ids.values(), default=-1) + 1
    for c in chunks:
        for seed in c.seeds:
            key = f"{c.scenario}:{seed}"
            if key not in ids:
                ids[key] = nxt
                scenes.append({"scene_id": nxt, "scenario": c.scenario, "seed": seed})
                nxt += 1
    _write_json(path, {"scenes": scenes})
    return {"scene_ids": ids}


def export(scenarios: Sequence[str], seeds: Sequence[int], out_dir: str | Path, *,
           split: str = "test", cameras: str = "all", wrist_poser: WristPoser | None = None,
           n_wrist: int = 4, workers: int = 1, progress: bool = True,
           command: str = "") -> dict:
    """Renders (or resumes) a BOP export; returns ``dataset.json`` plus ``n_images``.

    One folder holds one split; its scenarios must share one tube geometry (one model).
    """
    if cameras not in CAMERA_GROUPS:
        raise ValueError(f"cameras must be one of {', '.join(CAMERA_GROUPS)}, got {cameras!r}")
    if not split or "/" in split or split.startswith("."):
        raise ValueError(f"split must be a plain folder name such as test, got {split!r}")
    geometries = {scenario_geometry(load_scenario(s)) for s in scenarios}
    if len(geometries) > 1:
        raise DatasetError(f"scenarios {', '.join(scenarios)} have {len(geometries)} tube "
                           "geometries; a BOP folder has one model: export them separately")
    out = Path(out_dir)
    meta = generate_shards(
        "bop", scenarios, seeds, out, render=render_scene, write=_write_index,
        options={"out": str(out), "split": split, "wrist_poser": wrist_poser,
                 "n_wrist": n_wrist, "cameras": cameras},
        settings={"split": split, "n_wrist": n_wrist, "cameras": cameras},
        workers=workers, progress=progress, command=command, unit="images",
        prepare=_assign_scene_ids)
    write_models(out, geometries.pop())
    _write_targets(out)
    meta["n_images"] = meta.pop("n_records")
    return meta


def _write_targets(out: Path) -> None:
    """``test_targets_bop19.json``: per image, the tubes at least :data:`VISIB_GT_MIN` visible."""
    targets = []
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        n = sum(v >= VISIB_GT_MIN for v in r["visib_fract"])
        if n:
            targets.append({"im_id": r["im_id"], "inst_count": n, "obj_id": OBJ_ID,
                            "scene_id": r["scene_id"]})
    targets.sort(key=lambda t: (t["scene_id"], t["im_id"]))
    _write_text(out / "test_targets_bop19.json",
                "[\n" + ",\n".join("  " + json.dumps(t) for t in targets) + "\n]\n")


# -- reading -----------------------------------------------------------------------------
@dataclass(frozen=True)
class BopTarget:
    """One annotated object in one image.

    Attributes:
        obj_id: BOP object id.
        T_cam_obj: (4, 4) model-to-camera pose in metres.
        visib_fract: BOP's visible fraction (``scene_gt_info.json``).
        visible_fraction: fetchbench's own (``scene_fetchbench.json``), or None.
        distance_m: camera centre to the object's origin.
    """

    obj_id: int
    T_cam_obj: np.ndarray
    visib_fract: float
    visible_fraction: float | None

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.T_cam_obj[:3, 3]))


@dataclass(frozen=True)
class BopImage:
    """One image of a BOP split with its camera and annotations (images load lazily).

    ``camera`` is fetchbench's camera name where the folder says it, else 'other';
    ``scenario`` the fetchbench scenario, else the split's name.
    """

    scene_dir: Path
    scene_id: int
    im_id: int
    K: np.ndarray
    T_world_cam: np.ndarray
    targets: tuple[BopTarget, ...]
    camera: str
    view: int
    scenario: str
    seed: int | None

    def rgb(self) -> np.ndarray:
        for sub, ext in (("rgb", "png"), ("rgb", "jpg"), ("gray", "png"), ("gray", "tif")):
            p = self.scene_dir / sub / f"{self.im_id:06d}.{ext}"
            if p.exists():
                im = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if im is None:
                    raise BopError(f"{p}: not a readable image")
                return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)
        raise BopError(f"{self.scene_dir}: no rgb/{self.im_id:06d}.png (or .jpg, gray/)")

    def mask_visib(self, gt_id: int) -> np.ndarray | None:
        p = self.scene_dir / "mask_visib" / f"{self.im_id:06d}_{gt_id:06d}.png"
        if not p.exists():
            return None
        m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise BopError(f"{p}: not a readable mask")
        return m > 0


def _load_json(path: Path, what: str) -> dict:
    if not path.exists():
        raise BopError(f"{path.parent}: no {path.name} ({what})")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise BopError(f"{path}: not readable JSON ({exc})") from None


def _T(R_rowmajor, t_mm) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R_rowmajor, float).reshape(3, 3)
    T[:3, 3] = np.asarray(t_mm, float).reshape(3) / 1000.0
    return T


def read_split(root: str | Path, split: str = "test") -> list[BopImage]:
    """Every image of ``root/split`` with its camera and targets, scene by scene."""
    d = Path(root) / split
    if not d.is_dir():
        found = sorted(p.name for p in Path(root).iterdir() if p.is_dir()) \
            if Path(root).is_dir() else []
        raise BopSplitError(f"{root} has no split {split!r} (folders: "
                            f"{', '.join(found) or 'none'})", root=root, split=split,
                            folders=tuple(found))
    scene_dirs = sorted(p for p in d.iterdir() if p.is_dir() and p.name.isdigit())
    if not scene_dirs:
        raise BopError(f"{d} holds no scene folders (000000, ...)")
    out: list[BopImage] = []
    for sd in scene_dirs:
        cams = _load_json(sd / "scene_camera.json", "cam_K per image")
        gt = _load_json(sd / "scene_gt.json", "the annotated poses")
        info = _load_json(sd / "scene_gt_info.json",
                          "visib_fract per pose: BOP's calc_gt_info.py writes it")
        fb_path = sd / "scene_fetchbench.json"
        fb = json.loads(fb_path.read_text()) if fb_path.exists() else {}
        fb_images = fb.get("images", {})
        for key in sorted(cams, key=int):
            c = cams[key]
            T_world_cam = np.eye(4)
            if "cam_R_w2c" in c and "cam_t_w2c" in c:
                T_world_cam = invert_T(_T(c["cam_R_w2c"], c["cam_t_w2c"]))
            fbi = fb_images.get(key, {})
            fb_tubes = fbi.get("tubes", [])
            targets = []
            if len(gt.get(key, [])) != len(info.get(key, [])):
                raise BopError(f"{sd}: image {key} has {len(gt.get(key, []))} poses in "
                               f"scene_gt.json but {len(info.get(key, []))} entries in "
                               "scene_gt_info.json")
            for k, (g, inf) in enumerate(zip(gt.get(key, []), info.get(key, []), strict=True)):
                targets.append(BopTarget(
                    int(g["obj_id"]), _T(g["cam_R_m2c"], g["cam_t_m2c"]),
                    float(inf["visib_fract"]),
                    float(fb_tubes[k]["visible_fraction"]) if k < len(fb_tubes) else None))
            camera = fbi.get("camera", "other")
            out.append(BopImage(sd, int(sd.name), int(key), np.asarray(c["cam_K"], float)
                                .reshape(3, 3), T_world_cam, tuple(targets),
                                camera if camera in CAMERA_CODES else "other",
                                int(fbi.get("view", key)), str(fb.get("scenario", split)),
                                fb.get("seed")))
    return out


def read_model_info(root: str | Path, obj_id: int = OBJ_ID) -> dict:
    """``models_info.json``'s entry of ``obj_id`` (millimetres)."""
    info = _load_json(Path(root) / "models" / "models_info.json", "the object models' sizes")
    if str(obj_id) not in info:
        raise BopError(f"{root}/models/models_info.json has no object {obj_id} "
                       f"(objects: {', '.join(info)})")
    return info[str(obj_id)]


def seed_ranges(images: Sequence[BopImage]) -> list[list[int]]:
    """The fetchbench scene seeds of these images as [start, stop) ranges ([] if none)."""
    return as_ranges(im.seed for im in images if im.seed is not None)
