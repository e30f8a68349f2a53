"""Stage 1: the paper's YOLOv3-tiny-shaped single-class tube detector (§3.1).

The network is the paper's table, C16BM-C32BM-C64BM-C128BM-C256BM-C512BM-C1024B-
C256B-C512B-C36: 3x3 convolutions (1x1 for C256B and C36), batch norm, LeakyReLU
0.1, 2x2 max-pools of stride 2 (the sixth of stride 1, so the grid is input/32),
and a linear 1x1 head of 6 anchors x (x, y, w, h, objectness, class) = 36
channels. ``width`` scales every filter count but the head's, so the detector
trains and runs on a CPU; anchors are chosen per training set by k-means on the
boxes (:func:`kmeans_anchors`).

A frame of any size is letterboxed (aspect kept, grey padding) to the square
input; boxes come back in the frame's own pixels, so stage 2 cuts its crops
from the full-resolution frame. Non-maximum suppression is OpenCV's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from perception.checkpoint import WeightsError, checkpoint_train_seeds, first_line, load_checkpoint
from perception.defaults import DETECTOR_THRESHOLD, DETECTOR_WEIGHTS, DETECTOR_WIDTH
from perception.detector.boxes import Detection

PAPER_FILTERS = (16, 32, 64, 128, 256, 512, 1024, 256, 512)
N_ANCHORS = 6
N_OUTPUTS = 6  # x, y, w, h, objectness, class
STRIDE = 32
PAD_VALUE = 114
CHECKPOINT_FORMAT = "fetchbench-detector"
CHECKPOINT_VERSION = 1
TRAIN_COMMAND = "`fetchbench train detector`"
NMS_IOU = 0.45
# k-means anchors of the shipped training set are stored in the checkpoint; these
# (input pixels at 416) only seed an untrained network.
DEFAULT_ANCHORS = ((6.0, 8.0), (14.0, 7.0), (9.0, 18.0), (30.0, 16.0), (25.0, 60.0),
                   (70.0, 45.0))


@dataclass(frozen=True)
class DetectorConfig:
    """Architecture of one detector.

    Attributes:
        width: multiplier on the paper's filter counts (1.0 = the paper's).
        input_size: side of the square network input in pixels (a multiple of 32): the
            training window, and the letterbox of every frame when ``frame_scale`` is 0.
        anchors: ``N_ANCHORS`` (w, h) priors in input pixels.
        frame_scale: when > 0, frames are not squeezed into ``input_size`` but resized by
            this factor (network pixels per camera pixel) and padded to a multiple of 32,
            so a 1280 x 960 NavCam frame runs at 832 x 640 with 0.65 and its far tubes
            keep twice the pixels they get in a 416 letterbox; the network is fully
            convolutional, and a 640 x 480 wrist frame still runs at 416.
    """

    width: float = DETECTOR_WIDTH
    input_size: int = 416
    anchors: tuple[tuple[float, float], ...] = field(default=DEFAULT_ANCHORS)
    frame_scale: float = 0.0

    def __post_init__(self) -> None:
        if self.input_size % STRIDE or self.input_size < 64:
            raise ValueError(f"input_size must be a multiple of {STRIDE} and >= 64, "
                             f"got {self.input_size}")
        if not 0.05 <= self.width <= 2.0:
            raise ValueError(f"width must be in [0.05, 2], got {self.width}")
        if len(self.anchors) != N_ANCHORS:
            raise ValueError(f"need {N_ANCHORS} anchors, got {len(self.anchors)}")
        object.__setattr__(self, "anchors",
                           tuple((float(w), float(h)) for w, h in self.anchors))

    def filters(self) -> tuple[int, ...]:
        return tuple(max(4, int(round(f * self.width))) for f in PAPER_FILTERS)

    def to_json(self) -> dict:
        d = asdict(self)
        d["anchors"] = [list(a) for a in self.anchors]
        return d


def _cbl(c_in: int, c_out: int, k: int) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, k, padding=k // 2, bias=False), nn.BatchNorm2d(c_out),
            nn.LeakyReLU(0.1, inplace=True)]


class TinyYolo(nn.Module):
    """The detector network: (B, 3, S, S) in [0, 1] -> (B, A, S/32, S/32, 6) raw outputs."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        f = config.filters()
        layers: list[nn.Module] = []
        c = 3
        for i in range(6):  # C16BM ... C512BM
            layers += _cbl(c, f[i], 3)
            if i < 5:
                layers.append(nn.MaxPool2d(2, 2))
            else:  # stride 1 keeps the 1/32 grid; pad right/bottom as darknet does
                layers += [nn.ZeroPad2d((0, 1, 0, 1)), nn.MaxPool2d(2, 1)]
            c = f[i]
        layers += _cbl(c, f[6], 3)  # C1024B
        layers += _cbl(f[6], f[7], 1)  # C256B (1x1)
        layers += _cbl(f[7], f[8], 3)  # C512B
        self.features = nn.Sequential(*layers)
        self.head = nn.Conv2d(f[8], N_ANCHORS * N_OUTPUTS, 1)  # C36, linear
        with torch.no_grad():  # objectness and class start at p = 0.01 (few tubes per frame)
            b = self.head.bias.view(N_ANCHORS, N_OUTPUTS)
            b.zero_()
            b[:, 4:] = -4.6
        self.register_buffer("anchors", torch.tensor(config.anchors, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.head(self.features(x))
        B, _, gh, gw = y.shape
        return y.view(B, N_ANCHORS, N_OUTPUTS, gh, gw).permute(0, 1, 3, 4, 2)


def decode_outputs(raw: torch.Tensor, anchors: torch.Tensor,
                   stride: int = STRIDE) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw outputs (B, A, Gh, Gw, 6) -> boxes (B, A, Gh, Gw, 4) xyxy in input pixels, scores.

    YOLOv3's parameterisation: centre = (sigmoid(t_xy) + cell) * stride,
    size = anchor * exp(t_wh); score = sigmoid(objectness) * sigmoid(class).
    """
    gy, gx = torch.meshgrid(torch.arange(raw.shape[2], dtype=raw.dtype),
                            torch.arange(raw.shape[3], dtype=raw.dtype), indexing="ij")
    cx = (torch.sigmoid(raw[..., 0]) + gx) * stride
    cy = (torch.sigmoid(raw[..., 1]) + gy) * stride
    wh = anchors.view(1, -1, 1, 1, 2) * torch.exp(raw[..., 2:4].clamp(max=6.0))
    boxes = torch.stack([cx - wh[..., 0] / 2, cy - wh[..., 1] / 2,
                         cx + wh[..., 0] / 2, cy + wh[..., 1] / 2], dim=-1)
    scores = torch.sigmoid(raw[..., 4]) * torch.sigmoid(raw[..., 5])
    return boxes, scores


def encode_box(box_xyxy: np.ndarray, anchor_wh: tuple[float, float],
               stride: int = STRIDE) -> tuple[int, int, np.ndarray]:
    """The cell (i, j) and raw targets (t_x, t_y, t_w, t_h) with t_xy before the sigmoid,
    such that :func:`decode_outputs` gives ``box_xyxy`` back."""
    x0, y0, x1, y1 = np.asarray(box_xyxy, float)
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    j, i = int(cx // stride), int(cy // stride)
    fx = np.clip(cx / stride - j, 1e-6, 1 - 1e-6)
    fy = np.clip(cy / stride - i, 1e-6, 1 - 1e-6)
    t = np.array([np.log(fx / (1 - fx)), np.log(fy / (1 - fy)),
                  np.log(w / anchor_wh[0]), np.log(h / anchor_wh[1])])
    return i, j, t


def nms(boxes: np.ndarray, scores: np.ndarray, *, score_threshold: float = DETECTOR_THRESHOLD,
        iou_threshold: float = NMS_IOU, max_detections: int = 100) -> np.ndarray:
    """Indices kept by OpenCV's non-maximum suppression, best score first."""
    if len(boxes) == 0:
        return np.zeros(0, int)
    xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]]).astype(float)
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), np.asarray(scores, float).tolist(),
                            float(score_threshold), float(iou_threshold), top_k=max_detections)
    keep = np.asarray(keep, int).reshape(-1)
    return keep[np.argsort(-np.asarray(scores)[keep], kind="stable")]


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resizes ``image`` (H, W, 3) into a ``size`` square keeping its aspect, grey-padded.

    Returns the square, the scale (input px per image px) and the (x, y) padding:
    ``u_input = u_image * scale + pad``.
    """
    h, w = image.shape[:2]
    scale = size / max(h, w)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (nw, nh), interpolation=interp)
    canvas = np.full((size, size, 3), PAD_VALUE, np.uint8)
    px, py = (size - nw) // 2, (size - nh) // 2
    canvas[py:py + nh, px:px + nw] = resized
    return canvas, scale, (float(px), float(py))


def resize_pad(image: np.ndarray, scale: float) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resizes ``image`` by ``scale`` and pads it (grey, centred) to multiples of 32.

    Returns the canvas, the scale and the (x, y) padding, as :func:`letterbox`.
    """
    h, w = image.shape[:2]
    nw, nh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    if (nw, nh) == (w, h):
        resized = image
    else:
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        resized = cv2.resize(image, (nw, nh), interpolation=interp)
    cw, ch = -(-nw // STRIDE) * STRIDE, -(-nh // STRIDE) * STRIDE
    canvas = np.full((ch, cw, 3), PAD_VALUE, np.uint8)
    px, py = (cw - nw) // 2, (ch - nh) // 2
    canvas[py:py + nh, px:px + nw] = resized
    return canvas, nw / w, (float(px), float(py))


def kmeans_anchors(wh: np.ndarray, k: int = N_ANCHORS, *, seed: int = 0,
                   iters: int = 100) -> np.ndarray:
    """k-means on box sizes with the 1 - IoU distance (YOLOv2), sorted by area."""
    wh = np.asarray(wh, float).reshape(-1, 2)
    if len(wh) < k:
        raise ValueError(f"need at least {k} boxes for {k} anchors, got {len(wh)}")
    rng = np.random.default_rng(seed)

    def iou_wh(a: np.ndarray, c: np.ndarray) -> np.ndarray:
        inter = np.minimum(a[:, None, 0], c[None, :, 0]) * np.minimum(a[:, None, 1], c[None, :, 1])
        return inter / (a[:, None].prod(-1) + c[None].prod(-1) - inter)

    centres = wh[rng.choice(len(wh), k, replace=False)]
    for _ in range(iters):
        assign = np.argmax(iou_wh(wh, centres), axis=1)
        new = np.array([np.median(wh[assign == c], axis=0) if np.any(assign == c) else centres[c]
                        for c in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return centres[np.argsort(centres.prod(axis=1))]


class TubeDetector:
    """A loaded detector: frames in, :class:`Detection` lists out."""

    def __init__(self, net: TinyYolo, *, path: Path | None = None, train_data: str = "",
                 score_threshold: float = DETECTOR_THRESHOLD, nms_iou: float = NMS_IOU,
                 train_seeds: list[list[int]] | None = None) -> None:
        self.net = net.eval()
        self.config: DetectorConfig = net.config
        self.path = path
        self.train_data = train_data
        self.train_seeds = train_seeds or []  # its scene seeds, [start, stop) ranges
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou

    @classmethod
    def load(cls, path: str | Path = DETECTOR_WEIGHTS, **kwargs) -> TubeDetector:
        ckpt = load_checkpoint(path, CHECKPOINT_FORMAT, "detector", TRAIN_COMMAND)
        try:
            net = TinyYolo(DetectorConfig(**{**ckpt["config"],
                                             "anchors": tuple(map(tuple,
                                                                  ckpt["config"]["anchors"]))}))
            net.load_state_dict(ckpt["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise WeightsError(f"{path}: weights do not fit the tube detector "
                               f"({first_line(exc)})") from None
        return cls(net, path=Path(path), train_data=str(ckpt.get("data", "")),
                   train_seeds=checkpoint_train_seeds(ckpt), **kwargs)

    def network_input(self, image: np.ndarray, scale: float | None = None):
        """The canvas the network sees for a frame, its scale and padding.

        ``scale`` (network pixels per frame pixel) overrides the config's rule, e.g.
        1.0 for frames already stored at the network's scale.
        """
        scale = scale or self.config.frame_scale
        if scale:
            return resize_pad(image, scale)
        return letterbox(image, self.config.input_size)

    def raw(self, images: list[np.ndarray],
            scales: list[float | None] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """All candidate boxes (N, 4) in each frame's pixels and their scores (N,)."""
        scales = scales or [None] * len(images)
        inputs = [self.network_input(im, s) for im, s in zip(images, scales, strict=True)]
        out: list = [None] * len(images)
        by_shape: dict[tuple, list[int]] = {}
        for k, (canvas, _, _) in enumerate(inputs):
            by_shape.setdefault(canvas.shape, []).append(k)
        for ks in by_shape.values():  # frames of one size run as one batch
            x = torch.from_numpy(np.stack([inputs[k][0] for k in ks])).permute(0, 3, 1, 2)
            with torch.inference_mode():
                boxes, scores = decode_outputs(self.net(x.float() / 255), self.net.anchors)
            boxes = boxes.reshape(len(ks), -1, 4).numpy().astype(float)
            scores = scores.reshape(len(ks), -1).numpy().astype(float)
            for b, k in enumerate(ks):
                _, scale, (px, py) = inputs[k]
                out[k] = ((boxes[b] - [px, py, px, py]) / scale, scores[b])
        return out

    def detect(self, images: np.ndarray | list[np.ndarray], *,
               score_threshold: float | None = None,
               scales: list[float | None] | None = None) -> list:
        """Detections per frame (frames: (H, W, 3) uint8 RGB, any size), best first.

        One frame gives one list of :class:`Detection`; a list of frames a list of lists.
        ``scales`` (per frame, see :meth:`network_input`) override the config's rule.
        Boxes are clipped to the frame.
        """
        single = isinstance(images, np.ndarray) and images.ndim == 3
        frames = [images] if single else list(images)
        thr = self.score_threshold if score_threshold is None else score_threshold
        raw = self.raw(frames, scales)
        out = []
        for (bx, sc), frame in zip(raw, frames, strict=True):
            h, w = frame.shape[:2]
            bx[:, [0, 2]] = bx[:, [0, 2]].clip(0, w)
            bx[:, [1, 3]] = bx[:, [1, 3]].clip(0, h)
            ok = (sc >= thr) & (bx[:, 2] > bx[:, 0]) & (bx[:, 3] > bx[:, 1])
            idx = np.flatnonzero(ok)
            keep = idx[nms(bx[idx], sc[idx], score_threshold=thr, iou_threshold=self.nms_iou)]
            out.append([Detection(bx[k], float(sc[k])) for k in keep])
        return out[0] if single else out
