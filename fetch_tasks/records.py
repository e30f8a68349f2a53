"""The record of one episode (:class:`Outcome`, one line of ``results.jsonl``) and its
perception log (:class:`PerceptionLog`): typed, with ``to_json()`` / ``from_json()``.

``Outcome.from_json(outcome.to_json())`` gives the record back exactly, so a line of
``results.jsonl`` read back and written again is the same line. A line an older
fetchbench wrote lacks the fields added since: they take their defaults (and are written
with them).

:mod:`fetch_tasks.episode` makes the records; the runner, the summaries, the plots and
the comparisons read them. This module imports no other of ``fetch_tasks``, so each of
them can name the record's type.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Protocol

from perception.estimate import TubeEstimate

EstimateJson = Mapping[str, object]
"""An estimate as :meth:`TubeEstimate.to_json` wrote it (kept so, not parsed: parsing
re-derives the covariance and would not write the same numbers back)."""


@dataclass(frozen=True)
class CameraDetections:
    """One camera's detections in one perception stage, scored against the truth.

    Attributes:
        n_detections: the estimator's detections in the camera's frame.
        tubes_in_view: the names of the tubes the camera sees (their truth's boxes).
        tubes_found: those a detection found (IoU >= 0.5).
        used: the view (``ViewResult.to_json()``) the stage's best estimate was made
            from in this camera, or None.
    """

    n_detections: int
    tubes_in_view: tuple[str, ...]
    tubes_found: tuple[str, ...]
    used: Mapping[str, object] | None = None

    def to_json(self) -> dict:
        return {"n_detections": self.n_detections, "tubes_in_view": list(self.tubes_in_view),
                "tubes_found": list(self.tubes_found), "used": self.used}

    @classmethod
    def from_json(cls, d: Mapping) -> CameraDetections:
        return cls(d.get("n_detections", 0), tuple(d.get("tubes_in_view", ())),
                   tuple(d.get("tubes_found", ())), d.get("used"))


Detections = Mapping[str, CameraDetections]
"""Per camera, a stage's scored detections; empty for an estimator that reports none."""


def _detections_json(detections: Detections) -> dict:
    return {cam: d.to_json() for cam, d in detections.items()}


def _detections(d: Mapping) -> dict[str, CameraDetections]:
    return {cam: CameraDetections.from_json(v) for cam, v in d.items()}


@dataclass(frozen=True)
class NavcamLog:
    """The NavCam stage: its estimates (in the agent's order) and detections."""

    estimates: tuple[EstimateJson, ...] = ()
    detections: Detections = field(default_factory=dict)

    def tube_estimates(self) -> list[TubeEstimate]:
        """The estimates, read back (:meth:`TubeEstimate.from_json`)."""
        return [TubeEstimate.from_json(e) for e in self.estimates]

    def to_json(self) -> dict:
        return {"estimates": list(self.estimates),
                "detections": _detections_json(self.detections)}

    @classmethod
    def from_json(cls, d: Mapping) -> NavcamLog:
        return cls(tuple(d.get("estimates", ())), _detections(d.get("detections", {})))


@dataclass(frozen=True)
class WristLook:
    """One wrist look: its best estimate, how many it had, and its detections."""

    estimate: EstimateJson | None = None
    n_estimates: int = 0
    detections: Detections = field(default_factory=dict)

    def tube_estimate(self) -> TubeEstimate | None:
        """The best estimate, read back, or None."""
        return None if self.estimate is None else TubeEstimate.from_json(self.estimate)

    def to_json(self) -> dict:
        return {"estimate": self.estimate, "n_estimates": self.n_estimates,
                "detections": _detections_json(self.detections)}

    @classmethod
    def from_json(cls, d: Mapping) -> WristLook:
        return cls(d.get("estimate"), d.get("n_estimates", 0),
                   _detections(d.get("detections", {})))


@dataclass(frozen=True)
class PerceptionLog:
    """What a camera estimator's stages saw and estimated (an :class:`Outcome`'s
    ``perception``): the NavCam stage (None before it was scored; ``{}`` in JSON) and
    each wrist look."""

    navcam: NavcamLog | None = None
    wrist: tuple[WristLook, ...] = ()

    def to_json(self) -> dict:
        return {"navcam": self.navcam.to_json() if self.navcam is not None else {},
                "wrist": [w.to_json() for w in self.wrist]}

    @classmethod
    def from_json(cls, d: Mapping) -> PerceptionLog:
        navcam = d.get("navcam")
        return cls(NavcamLog.from_json(navcam) if navcam else None,
                   tuple(WristLook.from_json(w) for w in d.get("wrist", ())))


class _Estimator(Protocol):
    """What :meth:`Outcome.error` reads of an estimator's configuration
    (:class:`fetch_tasks.episode.EstimatorConfig`)."""

    ground: str

    def label(self) -> str: ...


@dataclass
class Outcome:
    """The record of one episode (one line of ``results.jsonl``)."""

    scenario: str
    seed: int
    estimator: str
    success: bool
    failure: str | None
    detail: str
    ground: str | None = None
    n_tubes: int = 0
    target: str | None = None
    true_centre: list[float] | None = None
    true_axis: list[float] | None = None
    estimated_centre: list[float] | None = None
    estimated_axis: list[float] | None = None
    position_error_mm: float | None = None
    axis_error_deg: float | None = None
    grasp_ground_error_mm: float | None = None
    lift_m: float = 0.0
    held_at_close: bool = False
    pad_contacts: int = 0
    sim_time_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    traceback: str | None = None  # only when the episode crashed (failure 'error')
    # Camera estimators only (learned, plug-in): what each stage saw and how far off it was.
    navcam_detected: bool | None = None
    navcam_position_error_mm: float | None = None
    navcam_axis_error_deg: float | None = None
    wrist_looks: int = 0
    wrist_detected: bool | None = None
    wrist_position_error_mm: float | None = None
    wrist_axis_error_deg: float | None = None
    estimate_source: str | None = None
    perception: PerceptionLog | None = None

    def to_json(self) -> dict:
        out = asdict(replace(self, perception=None))
        if self.perception is not None:
            out["perception"] = copy.deepcopy(self.perception.to_json())
        return out

    @classmethod
    def from_json(cls, d: Mapping) -> Outcome:
        """The record :meth:`to_json` wrote (a line of ``results.jsonl``).

        A key missing (a line of an older fetchbench) takes its field's default; a key
        this version does not know (a newer one's, or a hand edit) is ignored, and so is
        not written back. The values are taken as they are (no conversion).

        Raises:
            TypeError: a field without a default (scenario, seed, estimator, success,
                failure, detail) is missing.
        """
        known = {f.name for f in fields(cls)}
        kwargs = {k: v for k, v in d.items() if k in known}
        if kwargs.get("perception") is not None:
            kwargs["perception"] = PerceptionLog.from_json(kwargs["perception"])
        return cls(**kwargs)

    @classmethod
    def error(cls, scenario: str, seed: int, config: _Estimator, detail: str,
              traceback: str | None = None) -> Outcome:
        """The record of an episode that could not finish (failure ``error``)."""
        return cls(scenario, seed, config.label(), False, "error", detail,
                   ground=config.ground, traceback=traceback)
