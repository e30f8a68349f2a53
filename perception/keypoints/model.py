"""Stage 2 at run time: a trained U-Net checkpoint, crops in, keypoints and masks out.

Checkpoints are :mod:`perception.checkpoint`'s format with ``"format":
"fetchbench-keypoints"`` and ``"config"`` the :class:`UNetConfig` fields.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.checkpoint import WeightsError, checkpoint_train_seeds, first_line, load_checkpoint
from perception.defaults import KEYPOINT_WEIGHTS
from perception.keypoints.encodings import decode, snap_to_outline
from perception.keypoints.unet import KeypointUNet, UNetConfig
from sim.tube import TubeGeometry

CHECKPOINT_FORMAT = "fetchbench-keypoints"
CHECKPOINT_VERSION = 1
TRAIN_COMMAND = "`fetchbench train keypoints`"
MASK_THRESHOLD = 0.5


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
    def load(cls, path: str | Path = KEYPOINT_WEIGHTS) -> KeypointModel:
        ckpt = load_checkpoint(path, CHECKPOINT_FORMAT, "keypoint", TRAIN_COMMAND)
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
