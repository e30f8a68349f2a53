"""Checkpoints, the file format both models share: loading without executing code, the
errors a bad file gives, the seeds it was trained on, and the atomic save.

A checkpoint is a plain ``torch.save`` dict of tensors and JSON-like values,
loaded with ``weights_only=True`` (loading never executes code):
``{"format": "fetchbench-keypoints" | "fetchbench-detector", "version": 1,
"config": the model's config fields, "state_dict": ..., "history": [...],
"command": str, "train_seeds": [[start, stop], ...], ...}``. Each model names its
format and version (:mod:`perception.keypoints.model`, :mod:`perception.detector.model`).
Torch is imported when a checkpoint is read or written, not with this module.
"""

from __future__ import annotations

import os
from pathlib import Path

from perception.shards import training_seeds
from sim.errors import FetchbenchError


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


def load_checkpoint(path: str | Path, fmt: str, what: str, train_command: str) -> dict:
    """A fetchbench checkpoint of format ``fmt``, loaded without executing any code.

    Args:
        fmt: the ``format`` the file must declare.
        what: the model's name in messages ("keypoint", "detector").
        train_command: the command that trains such weights, for the not-found message.

    Raises:
        WeightsError: the file is missing, empty, unreadable or of another format.
    """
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
    if ckpt.get("train_seeds"):
        return [[int(a), int(b)] for a, b in ckpt["train_seeds"]]
    data = ckpt.get("data") or []
    return training_seeds([str(d) for d in (data if isinstance(data, list) else [data])])


def atomic_save(obj, path: Path) -> None:
    """``torch.save`` to a temporary name beside ``path``, then a rename: a killed run
    leaves the previous file, never half of one."""
    import torch

    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
