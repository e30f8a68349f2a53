"""Camera names as perception's data sets store them: one code per camera, one set of
camera groups, for the keypoint crops, the detector frames and the BOP / COCO exports."""

from __future__ import annotations

CAMERA_CODES = {"navcam_left": 0, "navcam_right": 1, "wrist": 2, "other": 3}
"""Camera names as stored in shards; ``other`` is a camera of an external data set."""
INV_CAMERA_CODES = {v: k for k, v in CAMERA_CODES.items()}
CAMERA_GROUPS = ("all", "navcam", "wrist")
"""What a data set generator's ``cameras`` option may name: every camera, the NavCam pair
(``navcam_*``) or the wrist camera."""
