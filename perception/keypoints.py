"""Stage 2 at run time: a trained U-Net checkpoint, crops in, keypoints and masks out.

Checkpoints are plain ``torch.save`` dicts of tensors and JSON-like values,
loaded with ``weights_only=True`` (loading never executes code):
``{"format": "fetchbench-keypoints", "version": 1, "config": UNetConfig fields,
"state_dict": ..., "history": [...], "command": str}``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.encodings import decode, snap_to_outline
from perception.unet import KeypointUNet, UNetConfig
from sim.errors import FetchbenchError
from sim.tube import TubeGeometry

CHECKPOINT_FORMAT = "fetchbench-keypoints"
CHECKPOINT_VERSION = 1
WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "keypoints.pt"
MASK_THRESHOLD = 0.5


class WeightsError(FetchbenchError):
    """A weights file is missing, unreadable or of the wrong kind."""


class WeightsNotFoundError(WeightsError):
    """A weights file does not exist.

    Attributes:
        path: the file.
        what: which model's weights (``"keypoint"``, ``"detector"``).
    """

    def __init__(self, message: str, *, path=None, what: str = "") -> None:
        super().__init__(message)
        self.path, self.what = path, what


@dataclass(frozen=True)
class KeypointPrediction:
    """Decoded output for one crop.

    Attributes:
        keypoints_uv: (N, 2) crop pixels.
        confidence: (N,) in [0, 1].
        mask: (S, S) bool predicted tube mask.
        maps: (N*C, S, S) raw predicted maps (kept for figures).
    """

    keypoints_uv: np.ndarray
    confidence: np.ndarray
    mask: np.ndarray
    maps: np.ndarray


def load_checkpoint(path: str | Path, fmt: str = CHECKPOINT_FORMAT, what: str = "keypoint",
                    train_command: str = "`fetchbench train keypoints`") -> dict:
    """A fetchbench checkpoint of format ``fmt``, loaded without executing any code."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise WeightsNotFoundError(f"{what} weights {p} not found; train them with "
                                   f"{train_command}", path=p, what=what)
    if p.stat().st_size == 0:  # an interrupted copy or save
        raise WeightsError(f"{p} is not a readable fetchbench {what} checkpoint (the file is "
                           "empty)")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(f"{p} is not a readable fetchbench {what} checkpoint "
                           f"({first_line(exc)})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != fmt:
        raise WeightsError(f"{p} is not a fetchbench {what} checkpoint "
                           f"(expected format {fmt!r})")
    return ckpt


def first_line(exc: BaseException) -> str:
    """``Type: first line of the message`` (at most 200 characters; the type alone when
    the message is empty, as ``torch.load`` of an empty file gives)."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0][:200]}" if lines else type(exc).__name__


def checkpoint_train_seeds(ckpt: dict) -> list[list[int]]:
    """The scene seeds a checkpoint was trained on, as [start, stop) ranges: its
    ``train_seeds``, else (older checkpoints) those of the dataset folders its ``data``
    names, where they still exist; [] when unknown."""
    from perception.dataset import training_seeds

    if ckpt.get("train_seeds"):
        return [[int(a), int(b)] for a, b in ckpt["train_seeds"]]
    data = ckpt.get("data") or []
    return training_seeds([str(d) for d in (data if isinstance(data, list) else [data])])


class KeypointModel:
    """A loaded U-Net with its representation and scheme."""

    def __init__(self, net: KeypointUNet, geometry: TubeGeometry | None = None, *,
                 snap_outline: bool = False, path: Path | None = None,
                 train_data: str = "", train_seeds: list[list[int]] | None = None) -> None:
        self.net = net.eval()
        self.path = path  # the checkpoint it came from, if any
        self.train_data = train_data  # the dataset folder it was trained on, if recorded
        self.train_seeds = train_seeds or []  # its scene seeds, [start, stop) ranges
        self.config: UNetConfig = net.config
        self.geometry = geometry or TubeGeometry()
        kps = self.geometry.keypoints(self.config.scheme)
        self.p_tube = kps.p_tube
        # Every keypoint but the axis scheme's centre lies on the tube's silhouette.
        self.on_outline = np.array([n != "centre" for n in kps.names])
        self.snap_outline = snap_outline

    @classmethod
    def load(cls, path: str | Path = DEFAULT_WEIGHTS) -> KeypointModel:
        ckpt = load_checkpoint(path)
        try:
            config = UNetConfig(**ckpt["config"])
            net = KeypointUNet(config)
            net.load_state_dict(ckpt["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise WeightsError(f"{path}: weights do not fit the keypoint U-Net "
                               f"({first_line(exc)})") from None
        return cls(net, path=Path(path), train_data=str(ckpt.get("data", "")),
                   train_seeds=checkpoint_train_seeds(ckpt))

    def forward(self, rgb_uint8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, S, S, 3) uint8 -> mask probabilities (B, S, S), maps (B, N*C, S, S)."""
        import torch

        x = torch.from_numpy(np.ascontiguousarray(rgb_uint8)).permute(0, 3, 1, 2).float() / 255
        with torch.inference_mode():
            y = self.net(x)
        return torch.sigmoid(y[:, 0]).numpy(), y[:, 1:].numpy()

    def predict(self, rgb_uint8: np.ndarray) -> list[KeypointPrediction]:
        rgb = np.asarray(rgb_uint8)
        if rgb.ndim == 3:
            rgb = rgb[None]
        S = self.config.input_size
        if rgb.shape[1:] != (S, S, 3):
            raise ValueError(f"crops must be (B, {S}, {S}, 3) uint8, got {rgb.shape}")
        mask_p, maps = self.forward(rgb)
        out = []
        n = self.config.n_keypoints
        for b in range(len(rgb)):
            mask = mask_p[b] > MASK_THRESHOLD
            uv, conf = decode(self.config.representation, maps[b], n, mask)
            if self.snap_outline:
                uv = snap_to_outline(uv, mask, self.on_outline)
            out.append(KeypointPrediction(uv, conf, mask, maps[b]))
        return out
