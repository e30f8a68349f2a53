"""What a detector gives and how boxes are compared, without PyTorch: :class:`Detection`
(a box in the frame's pixels and its score) and :func:`box_iou`.

The estimator's consumers (the closed loop, the scoring of detections against the truth,
plug-in estimators) use these without loading the network, so an oracle run imports no
PyTorch; :mod:`perception.detector.model` is the network that makes detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One detected tube: ``box_xyxy`` in the frame's pixels, ``score`` in [0, 1]."""

    box_xyxy: np.ndarray
    score: float

    def to_json(self) -> dict:
        return {"box_xyxy": np.round(self.box_xyxy, 2).tolist(), "score": round(self.score, 4)}


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4) x (M, 4) xyxy -> (N, M) intersection over union."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12)
