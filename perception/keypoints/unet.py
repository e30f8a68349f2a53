"""The paper's keypoint U-Net (§3.3, §4.2, Fig. 6).

E: C16-C32-C64-C128, D: CD64-CD32-CD16, every (de)convolution 4x4 with
stride 2. Ck = Conv-BatchNorm-LeakyReLU(0.2); CDk = DeConv-BatchNorm-Dropout(0.5)-
ReLU. Skips concatenate the encoder's activations onto the decoder's, and a
last 4x4 stride-2 deconvolution returns to the input size with one mask logit
plus the representation's channels (pix2pix's generator layout, which the
paper's figure follows). As in pix2pix, the outermost encoder layer has no
BatchNorm. Weights are drawn from N(0, 0.02) (BatchNorm scales from N(1, 0.02)).

``width`` multiplies every layer's filters (1.0 is the paper's size).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from perception.keypoints.encodings import channels_per_keypoint, check_representation
from sim.tube import SCHEMES, TubeGeometry

INPUT_SIZE = 128
ENCODER_FILTERS = (16, 32, 64, 128)
DECODER_FILTERS = (64, 32, 16)


@dataclass(frozen=True)
class UNetConfig:
    """What a checkpoint must agree on to be loaded.

    Attributes:
        representation: 'heatmap', 'color' or 'masked_color'.
        scheme: 'paper8' or 'axis'.
        n_keypoints: keypoints of the scheme.
        width: filter multiplier (1.0 = the paper).
        input_size: crop side (128 in the paper).
    """

    representation: str = "color"
    scheme: str = "axis"
    n_keypoints: int = 7
    width: float = 1.0
    input_size: int = INPUT_SIZE

    def __post_init__(self) -> None:
        check_representation(self.representation)
        if self.scheme not in SCHEMES:
            raise ValueError(f"unknown keypoint scheme {self.scheme!r}; allowed: "
                             f"{', '.join(SCHEMES)}")
        if not 0.125 <= self.width <= 4.0:
            raise ValueError(f"width must be in [0.125, 4], got {self.width}")
        if self.input_size % 16:
            raise ValueError(f"input_size must be a multiple of 16, got {self.input_size}")

    @property
    def out_channels(self) -> int:
        return 1 + self.n_keypoints * channels_per_keypoint(self.representation)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def for_scheme(cls, representation: str, scheme: str, width: float = 1.0) -> UNetConfig:
        n = len(TubeGeometry().keypoints(scheme).names) if scheme in SCHEMES else 0
        return cls(representation, scheme, n, width)


def _down(c_in: int, c_out: int, norm: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(c_in, c_out, 4, 2, 1, bias=not norm)]
    if norm:
        layers.append(nn.BatchNorm2d(c_out))
    layers.append(nn.LeakyReLU(0.2, inplace=True))
    return nn.Sequential(*layers)


def _up(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(c_in, c_out, 4, 2, 1, bias=False),
                         nn.BatchNorm2d(c_out), nn.Dropout(0.5), nn.ReLU(inplace=True))


class KeypointUNet(nn.Module):
    """(B, 3, S, S) RGB in [0, 1] -> (B, 1 + N*C, S, S): mask logit, then the maps."""

    def __init__(self, config: UNetConfig) -> None:
        super().__init__()
        self.config = config
        e = [max(4, round(f * config.width)) for f in ENCODER_FILTERS]
        d = [max(4, round(f * config.width)) for f in DECODER_FILTERS]
        self.e1 = _down(3, e[0], norm=False)  # S/2
        self.e2 = _down(e[0], e[1])  # S/4
        self.e3 = _down(e[1], e[2])  # S/8
        self.e4 = _down(e[2], e[3])  # S/16 (bottleneck)
        self.d1 = _up(e[3], d[0])  # S/8, concat e3
        self.d2 = _up(d[0] + e[2], d[1])  # S/4, concat e2
        self.d3 = _up(d[1] + e[1], d[2])  # S/2, concat e1
        self.out = nn.ConvTranspose2d(d[2] + e[0], config.out_channels, 4, 2, 1)
        # Inputs are normalised in the model so checkpoints carry their preprocessing.
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
        self.apply(_init_weights)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        x = (rgb - self.mean) / 0.5
        e1 = self.e1(x)
        e2 = self.e2(e1)
        e3 = self.e3(e2)
        e4 = self.e4(e3)
        y = self.d1(e4)
        y = self.d2(torch.cat([y, e3], 1))
        y = self.d3(torch.cat([y, e2], 1))
        return self.out(torch.cat([y, e1], 1))


def _init_weights(m: nn.Module) -> None:
    if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.normal_(m.weight, 0.0, 0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.BatchNorm2d):
        nn.init.normal_(m.weight, 1.0, 0.02)
        nn.init.zeros_(m.bias)
