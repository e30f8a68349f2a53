"""The figure of docs/detector/dust_finetune.md: dusty tubes' labelled boxes (white: every
visible pixel of the tube, the part under the dust film included) against the shipped
detector's boxes (red), on development frames of `fetchbench eval detector --seed 100290`.

    python scripts/plot_dusty_boxes.py out/eval-detector-100290-10-x0.65 100293 \
        docs/detector/dusty_short_boxes.jpg
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np


def main(data: str, seed: int, out: str) -> None:
    from perception.detector.data import load
    from perception.detector.model import TubeDetector

    frames = load([p for p in Path(data).iterdir() if p.is_dir()], scenarios=["dusty"])
    det = TubeDetector.load()
    tiles = []
    for i in np.flatnonzero((frames.arrays["seed"] == seed) & ~frames.arrays["negative"]):
        img = frames.arrays["image"][int(i)]
        dets = det.detect([img], scales=frames.network_scales(det.config.frame_scale,
                                                              [int(i)]))[0]
        boxes, _ = frames.boxes(int(i))
        bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        for b, colour in [(b, (255, 255, 255)) for b in boxes] + \
                         [(d.box_xyxy, (0, 0, 255)) for d in dets]:
            cv2.rectangle(bgr, tuple(int(v) for v in b[:2]), tuple(int(v) for v in b[2:]),
                          colour, 1)
        if bgr.shape[1] > 416:  # a NavCam frame: the part around the tubes
            x0 = int(max(0, boxes[:, 0].min() - 120))
            y0 = int(max(0, boxes[:, 1].min() - 80))
            bgr = bgr[y0:y0 + 220, x0:x0 + 400]
        tiles.append(cv2.resize(bgr, (416, round(416 * bgr.shape[0] / bgr.shape[1]))))
    tiles = tiles[:3]
    h = max(t.shape[0] for t in tiles)
    row = np.hstack([np.pad(t, ((0, h - t.shape[0]), (0, 4), (0, 0))) for t in tiles])
    cv2.putText(row, "white: label (visible pixels, dust film included)   red: detection",
                (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(out, row)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
