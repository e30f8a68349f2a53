"""One scene's three camera views with depth, segmentation and truth, written to a folder.

The NavCams image the scene with the arm stowed (as a rover does before it
unstows the arm); the wrist camera images it with the arm at ``home``, over
the workspace. Both states share the tubes' rest poses: the arm is moved
kinematically, without stepping physics.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sim.camera import CameraModel
from sim.errors import FetchbenchError, OutDirError
from sim.render import Renderer
from sim.rover import CAMERAS
from sim.scene import LABEL_ROCK, LABEL_ROVER, LABEL_TERRAIN, LABEL_TUBE0, World
from sim.truth import TubeView, truth_json, tube_views

ARM_POSE_FOR_CAMERA = {"navcam_left": "stow", "navcam_right": "stow", "wrist": "home"}


@dataclass(frozen=True)
class CameraShot:
    camera: CameraModel
    rgb: np.ndarray
    depth_m: np.ndarray
    labels: np.ndarray
    tubes: list[TubeView]


def capture(world: World, renderer: Renderer) -> dict[str, CameraShot]:
    """RGB, depth, segmentation and tube truth of the three cameras."""
    renderer.bind(world)
    shots = {}
    for pose in ("stow", "home"):
        world.set_arm_pose(pose)
        for name in CAMERAS:
            if ARM_POSE_FOR_CAMERA[name] != pose:
                continue
            labels = renderer.segmentation(name)
            shots[name] = CameraShot(
                camera=world.camera_model(name), rgb=renderer.rgb(name),
                depth_m=renderer.depth(name), labels=labels,
                tubes=tube_views(world, renderer, name, labels=labels))
    world.reset("stow")
    return shots


def snapshot_files() -> list[str]:
    """Names of the files :func:`write_snapshot` writes (all of them, every time)."""
    per_camera = ("{}.png", "{}_depth.npy", "{}_depth.png", "{}_seg.png",
                  "{}_seg_preview.png", "{}_truth.png")
    return [*(f.format(c) for c in CAMERAS for f in per_camera), "montage.png", "truth.json"]


_TMP_PREFIX = ".fetchbench-render-"


def _foreign_entries(out_dir: Path) -> list[str]:
    """Entries of ``out_dir`` that are not a snapshot's own files (sorted names)."""
    ours = set(snapshot_files())
    foreign = []
    for entry in out_dir.iterdir():
        mine = (entry.name in ours and entry.is_file() and not entry.is_symlink()) or (
            entry.name.startswith(_TMP_PREFIX) and entry.is_dir() and not entry.is_symlink())
        if not mine:
            foreign.append(entry.name)
    return sorted(foreign)


def check_out_dir(out_dir: str | Path, force: bool) -> None:
    """Refuses an output folder :func:`write_snapshot` may not write to.

    ``force`` lets a new snapshot replace an old one; it never deletes anything else.

    Raises:
        OutDirError: ``out_dir`` is not a folder (reason ``"not_a_folder"``), or holds
            files and ``force`` is False (``"not_empty"``), or holds anything but a
            snapshot's own files (``"foreign"``, with their names in ``entries``).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OutDirError(f"{out_dir} exists and is not a folder", path=out_dir,
                          reason="not_a_folder")
    if not out_dir.is_dir() or not any(out_dir.iterdir()):
        return
    where = out_dir.resolve()
    foreign = _foreign_entries(out_dir)
    if foreign:
        named = ", ".join(repr(n[:60]) for n in foreign[:2])
        more = f" and {len(foreign) - 2} more" if len(foreign) > 2 else ""
        raise OutDirError(
            f"{where} is not empty and holds entries fetchbench did not write ({named}{more})",
            path=where, reason="foreign", entries=tuple(foreign))
    if not force:
        raise OutDirError(f"{where} is not empty", path=where, reason="not_empty")


def write_snapshot(world: World, renderer: Renderer, out_dir: str | Path, *,
                   force: bool = False) -> list[Path]:
    """Renders the three cameras and writes images, depth, segmentation and ``truth.json``.

    Files appear only when all of them were written: they are rendered into a
    temporary folder (inside ``out_dir`` when it exists, else beside it) and moved
    into place at the end. ``force`` replaces an earlier snapshot's files; a folder
    holding anything else is refused (see :func:`check_out_dir`).

    Raises:
        OutDirError: ``out_dir`` holds files and ``force`` is False, or holds
            files a snapshot does not write.
    """
    out_dir = Path(out_dir)
    check_out_dir(out_dir, force)
    shots = capture(world, renderer)
    existed = out_dir.is_dir()
    if existed:  # `--out .` included: the folder itself stays, only its files are replaced
        tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=out_dir))
    else:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        for name, shot in shots.items():
            _imwrite(tmp / f"{name}.png", shot.rgb)
            np.save(tmp / f"{name}_depth.npy", shot.depth_m)
            _imwrite(tmp / f"{name}_depth.png", depth_preview(shot.depth_m))
            if not cv2.imwrite(str(tmp / f"{name}_seg.png"), shot.labels.astype(np.uint16)):
                raise FetchbenchError(f"could not write {tmp / f'{name}_seg.png'}")
            _imwrite(tmp / f"{name}_seg_preview.png", label_preview(shot.labels))
            _imwrite(tmp / f"{name}_truth.png", truth_overlay(shot))
        _imwrite(tmp / "montage.png", montage([shots[c].rgb for c in CAMERAS], list(CAMERAS)))
        truth = truth_json(world, {n: s.camera for n, s in shots.items()},
                           {n: s.tubes for n, s in shots.items()}, ARM_POSE_FOR_CAMERA)
        (tmp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
        if not existed:
            os.replace(tmp, out_dir)
            return sorted(out_dir.iterdir())
        for name in snapshot_files():
            os.replace(tmp / name, out_dir / name)
        for entry in out_dir.iterdir():  # earlier runs' leftovers (a killed render)
            if entry.name.startswith(_TMP_PREFIX) and entry != tmp:
                shutil.rmtree(entry, ignore_errors=True)
        tmp.rmdir()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return sorted(out_dir / name for name in snapshot_files())


def _imwrite(path: Path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise FetchbenchError(f"could not write {path}")


def depth_preview(depth_m: np.ndarray, near: float = 0.2, far: float = 6.0) -> np.ndarray:
    """Depth as a colour image (near = warm, far = cool), log-scaled between near and far."""
    d = np.clip(depth_m, near, far)
    t = (np.log(d) - np.log(near)) / (np.log(far) - np.log(near))
    img = cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


_LABEL_COLOURS = {0: (30, 30, 40), LABEL_TERRAIN: (150, 105, 75), LABEL_ROCK: (80, 80, 90),
                  LABEL_ROVER: (70, 110, 170)}


def label_preview(labels: np.ndarray) -> np.ndarray:
    """Segmentation labels as colours (tubes in bright distinct hues)."""
    out = np.zeros((*labels.shape, 3), np.uint8)
    for label in np.unique(labels):
        if label >= LABEL_TUBE0:
            hue = (37 * (label - LABEL_TUBE0)) % 180
            hsv = np.uint8([[[hue, 255, 255]]])
            colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
        else:
            colour = _LABEL_COLOURS.get(int(label), (255, 0, 255))
        out[labels == label] = colour
    return out


def truth_overlay(shot: CameraShot) -> np.ndarray:
    """RGB with each tube's box and both keypoint schemes drawn (visible filled)."""
    img = shot.rgb.copy()
    for tv in shot.tubes:
        if tv.bbox_xyxy is not None:
            x0, y0, x1, y1 = tv.bbox_xyxy
            cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), (0, 255, 0), 1)
            cv2.putText(img, f"{tv.visible_fraction:.2f}", (x0, max(12, y0 - 4)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 0), 1, cv2.LINE_AA)
        for scheme, colour in (("paper8", (255, 60, 60)), ("axis", (60, 160, 255))):
            for (u, v), vis in zip(tv.keypoints_uv[scheme], tv.keypoints_visible[scheme],
                                   strict=True):
                if not (np.isfinite(u) and np.isfinite(v)):
                    continue
                cv2.circle(img, (int(round(u)), int(round(v))), 2, colour, -1 if vis else 1,
                           cv2.LINE_AA)
    return img


def montage(images: list[np.ndarray], titles: list[str], height: int = 480) -> np.ndarray:
    """Images side by side at a common height, each titled."""
    tiles = []
    for img, title in zip(images, titles, strict=True):
        h, w = img.shape[:2]
        tile = cv2.resize(img, (int(round(w * height / h)), height), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, title, (10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2,
                    cv2.LINE_AA)
        tiles.append(tile)
        tiles.append(np.zeros((height, 4, 3), np.uint8))
    return np.concatenate(tiles[:-1], axis=1)
