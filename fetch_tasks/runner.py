"""Runs many episodes (in worker processes), streams results and summarises them.

``results.jsonl`` gets one line per finished episode, flushed at once, so a
long run loses nothing; at the end it is rewritten in episode order, so the
same seeds give the same file whatever the worker count (timings aside).
``summary.json`` / ``summary.md`` hold, per scenario, the episode count,
successes, the success rate with a 95 % Wilson interval and the failure reasons.

What goes wrong stays contained:

- an episode that raises (a bug, :class:`~sim.errors.PhysicsError`, a NaN
  estimate, ...) is recorded as failure ``error`` with the message in
  ``detail`` and the run goes on; only a renderer that cannot start
  (:class:`~sim.errors.RenderError`) stops the run, since every later episode
  would fail the same way;
- Ctrl-C, and SIGTERM inside :func:`sigterm_as_interrupt`, raise
  :class:`RunInterrupted` carrying the finished records, and a worker that dies
  stops the run with a :class:`RunIncompleteError` counting the episodes that
  did not finish; finished lines stay on disk in both cases. The worker
  processes are :func:`sim.workers.run_in_workers`' (the dataset generators' as
  well): they ignore both signals, the parent kills them at once, and a worker
  dies with its parent;
- a file that cannot be written (full disk, read-only folder) stops the run
  with a :class:`RunIncompleteError` naming it; ``config.json`` and the
  summaries are replaced atomically, and the results stream loses at most its
  last line;
- ``run_episodes(..., finished=...)`` resumes: it keeps records read back with
  :func:`read_results` (a line torn by a kill is dropped; a line of an older version
  takes the defaults of the fields added since, and is written back with them) and
  runs the rest;
  :func:`split_finished` also returns the lines that fit no episode of the plan,
  for :func:`keep_orphans` to set aside;
- :func:`prepare_out_dir` locks the output folder (``DIR/.lock``) for the run's
  lifetime, so two runs cannot mix their files.

Each worker process owns one :class:`~fetch_tasks.resources.EpisodeResources` (its
renderer and loaded estimators), made when the worker starts and closed when it exits;
a run in this process makes one for the run and closes it at the end.

A record is an :class:`~fetch_tasks.records.Outcome` (read back with
``Outcome.from_json``); a worker sends it to the parent as its JSON, the line it
becomes. Every JSON file is strict JSON: a non-finite number in a record or a summary
becomes ``null``.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import errno
import fcntl
import functools
import json
import math
import os
import signal
import threading
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO

import numpy as np
from tqdm import tqdm

from fetch_tasks.episode import EstimatorConfig, run_episode
from fetch_tasks.metrics import wilson_interval
from fetch_tasks.records import Outcome
from fetch_tasks.resources import EpisodeResources
from sim.errors import FetchbenchError, OutDirError, RenderError, ResumeError
from sim.scenario import Scenario
from sim.workers import WorkerDiedError, run_in_workers


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a run. ``reuse_world``: play it on the world its worker built last
    when that was for the same scenario and seed (reset; :meth:`EpisodeResources.world`),
    for plans that play one scene many times in a row (``fetchbench tolerance``)."""

    scenario: Scenario
    seed: int
    estimator: EstimatorConfig
    reuse_world: bool = False


@dataclass(frozen=True)
class RunPlan:
    """The options of one ``fetchbench run``, as its ``config.json`` keeps them.

    The validated scenarios themselves are stored (not only their files), so a
    scenario file edited while a run is half-finished cannot change what
    ``--resume`` completes.
    """

    scenarios: tuple[Scenario, ...]
    estimator: EstimatorConfig
    episodes: int
    first_seed: int
    workers: int = 1

    def specs(self) -> list[EpisodeSpec]:
        """Episode i of each scenario uses seed ``first_seed + i``; scenario-major order."""
        return [EpisodeSpec(sc, self.first_seed + i, self.estimator)
                for sc in self.scenarios for i in range(self.episodes)]

    def meta(self) -> dict:
        """What ``summary.json`` repeats of the options."""
        label, last = self.estimator.label(), self.first_seed + self.episodes - 1
        return {"scenarios": [sc.name for sc in self.scenarios], "episodes": self.episodes,
                "first_seed": self.first_seed, "estimator": label, "workers": self.workers,
                "description": f"{len(self.scenarios) * self.episodes} episodes, estimator "
                               f"{label}, seeds {self.first_seed}..{last} per scenario."}

    def save(self, out_dir: Path) -> None:
        config = {**self.meta(), "scenario_files": [sc.source for sc in self.scenarios],
                  "estimator_config": asdict(self.estimator),
                  "scenario_configs": [sc.model_dump(mode="json") for sc in self.scenarios]}
        try:
            text = strict_json(config, indent=1, nulls=False)
        except ValueError as exc:
            raise FetchbenchError(f"cannot write {out_dir / 'config.json'}: {exc} (every "
                                  "option must be a finite number)") from None
        write_text_atomic(out_dir / "config.json", text + "\n")

    @classmethod
    def load(cls, out_dir: Path) -> RunPlan:
        """Reads ``out_dir/config.json``.

        Raises:
            ResumeError: no such folder (reason ``"not_a_folder"``) or file
                (``"no_config"``), or it is damaged or too old (``"damaged"``).
        """
        path = out_dir / "config.json"
        if not out_dir.is_dir():
            raise ResumeError(f"nothing to resume: {out_dir} is not a folder", path=out_dir,
                              reason="not_a_folder")
        if not path.is_file():
            raise ResumeError(f"cannot resume {out_dir}: it has no config.json, so it was "
                              "not written by `fetchbench run`; start a new run instead",
                              path=out_dir, reason="no_config")
        try:
            config = json.loads(path.read_text(encoding="utf-8"))
            # Runs from before the ground option planned on the exact ground.
            config["estimator_config"].setdefault("ground", "exact")
            return cls(tuple(Scenario.model_validate(c) for c in config["scenario_configs"]),
                       EstimatorConfig(**config["estimator_config"]), int(config["episodes"]),
                       int(config["first_seed"]), int(config.get("workers", 1)))
        except (ValueError, KeyError, TypeError) as exc:  # pydantic's error is a ValueError
            reason = f"missing key {exc}" if isinstance(exc, KeyError) else type(exc).__name__
            raise ResumeError(
                f"cannot resume {out_dir}: {path} is damaged or from an older fetchbench "
                f"({reason}); start a new run", path=out_dir, reason="damaged") from None


class Terminated(KeyboardInterrupt):  # noqa: N818 (it is a KeyboardInterrupt)
    """SIGTERM arrived inside :func:`sigterm_as_interrupt`; handled as Ctrl-C is."""

    signum = signal.SIGTERM


class RunIncompleteError(FetchbenchError):
    """:func:`run_episodes` stopped before writing everything; what finished is on disk in
    ``out_dir/results.jsonl``, and resuming the run there finishes it.

    Attributes:
        out_dir: the run's folder.
        episodes_left: some episodes did not run (False: every episode finished and what
            is missing is the files written after them).
        worker_died: a worker process died; with one worker, the episode that kills it
            shows in the parent.
    """

    def __init__(self, message: str, *, out_dir: Path | None = None,
                 episodes_left: bool = True, worker_died: bool = False) -> None:
        super().__init__(message)
        self.out_dir, self.episodes_left, self.worker_died = out_dir, episodes_left, worker_died


class RunInterrupted(KeyboardInterrupt):  # noqa: N818 (it is a KeyboardInterrupt)
    """Ctrl-C (or SIGTERM, see :func:`sigterm_as_interrupt`) stopped :func:`run_episodes`.

    Attributes:
        records: spec index -> record of every episode that finished (all on disk).
        signum: the signal that stopped the run (SIGINT for Ctrl-C).
    """

    def __init__(self, records: dict[int, Outcome], signum: int = signal.SIGINT) -> None:
        super().__init__(f"interrupted after {len(records)} finished episodes")
        self.records = records
        self.signum = signum


def _raise_terminated(signum: int, frame) -> None:
    # The first SIGTERM stops the run; later ones must not tear the summary being written
    # (a scheduler that will not wait sends SIGKILL next).
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside, SIGTERM (``timeout``, ``docker stop``, batch schedulers) raises
    :class:`Terminated` in the main thread, as Ctrl-C raises KeyboardInterrupt; the
    previous handler is restored on leaving. Elsewhere than the main thread, a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def episode_key(record: Outcome) -> tuple[str, int, str]:
    """What identifies an episode in ``results.jsonl``: scenario, seed, estimator label."""
    return (record.scenario, int(record.seed), record.estimator)


def _spec_key(spec: EpisodeSpec) -> tuple[str, int, str]:
    return (spec.scenario.name, spec.seed, spec.estimator.label())


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """The C library, loaded once per process (None where it cannot be)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def release_freed_memory() -> None:
    """Hands the heap an episode freed back to the OS (glibc only; elsewhere a no-op).

    A scene build allocates ~200 MB of temporaries (the 2048² ground textures);
    glibc keeps freed heap for reuse, so without this each worker of a long run
    would hold ~300 MB more than it uses between episodes.
    """
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is not None:
        trim(0)


_worker_resources: EpisodeResources | None = None
"""This process's resources when it is a worker of :func:`_run_pool` (made by
:func:`_init_worker`, closed when the worker exits); None elsewhere."""


def _run_one(spec: EpisodeSpec, record_dir: Path | None = None,
             resources: EpisodeResources | None = None) -> dict:
    """One episode's record as its JSON (what a worker sends back); ``resources`` default
    to this worker process's."""
    try:
        recording = {}
        if record_dir is not None:
            from fetch_tasks.recording import part_path  # local: rerun, only when recording

            # one recording per run (named after its folder), a timeline per episode
            recording = {"record_to": part_path(record_dir, spec.scenario.name, spec.seed),
                         "recording_id": record_dir.parent.name}
        resources = resources or _worker_resources
        world = resources.world(spec.scenario, spec.seed) if spec.reuse_world else None
        return run_episode(spec.scenario, spec.seed, spec.estimator, world=world,
                           resources=resources, **recording).to_json()
    except RenderError:
        raise  # no renderer: every later episode would fail alike, so stop the run
    except Exception as exc:  # one broken episode must not end the run
        # Expected faults (physics, scene) explain themselves; anything else keeps its trace.
        trace = None if isinstance(exc, FetchbenchError) else traceback.format_exc()[-2000:]
        return Outcome.error(spec.scenario.name, spec.seed, spec.estimator,
                             f"{type(exc).__name__}: {exc}", trace).to_json()
    finally:
        release_freed_memory()


def _close_at_exit(resources: EpisodeResources) -> None:
    """Closes a worker's resources as it exits. MuJoCo's EGL module terminates its display
    in an exit handler of its own, registered later and so run first; a context that can
    no longer be made current then is freed with the process, so that error is no news."""
    try:
        resources.close()
    except Exception:  # noqa: BLE001 (see above: the process is ending)
        pass


def _init_worker() -> None:
    """Sets up a worker process of :func:`_run_pool` (once :func:`sim.workers.run_in_workers`
    has left the signals to the parent and tied the worker to it): its resources (closed at
    its exit), one thread."""
    global _worker_resources
    _worker_resources = EpisodeResources()
    atexit.register(_close_at_exit, _worker_resources)
    # One thread per worker: processes, not threads, share the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def read_results(path: Path) -> tuple[list[Outcome], int]:
    """The records of a (possibly killed) run's ``results.jsonl`` and the unreadable lines.

    A kill can tear the last line in half; such lines (and any that is not a
    record) are counted and skipped, never fatal. Lines of older versions are read as
    :meth:`Outcome.from_json` reads them.
    """
    if not path.is_file():
        return [], 0
    records, bad = [], 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if not line.strip():
                continue
            try:
                rec = Outcome.from_json(json.loads(line))
                episode_key(rec)
            except (ValueError, KeyError, TypeError, AttributeError):
                bad += 1
                continue
            records.append(rec)
    return records, bad


def split_finished(specs: list[EpisodeSpec], records: list[Outcome]
                   ) -> tuple[dict[int, Outcome], list[tuple[Outcome, str]]]:
    """The records that belong to ``specs`` and those that do not.

    Returns:
        (spec index -> record, the first record of an episode winning;
        [(record, why)] for the others, ``why`` being ``'outside'`` (no episode of the
        plan has its scenario, seed and estimator) or ``'duplicate'`` (its episode already
        has a record)).
    """
    slots: dict[tuple[str, int, str], list[int]] = {}
    for i, spec in enumerate(specs):
        slots.setdefault(_spec_key(spec), []).append(i)
    finished: dict[int, Outcome] = {}
    left: list[tuple[Outcome, str]] = []
    for rec in records:
        free = slots.get(episode_key(rec))
        if free:
            finished[free.pop(0)] = rec
        else:
            left.append((rec, "outside" if free is None else "duplicate"))
    return finished, left


def match_finished(specs: list[EpisodeSpec], records: list[Outcome]) -> dict[int, Outcome]:
    """Spec index -> record for the records that belong to ``specs`` (first one wins)."""
    return split_finished(specs, records)[0]


ORPHANS_NAME = "results.orphaned.jsonl"


def keep_orphans(out_dir: Path, records: list[Outcome]) -> Path:
    """Appends ``records`` (finished lines that fit no episode of the plan) to
    ``out_dir/results.orphaned.jsonl`` before ``results.jsonl`` is rewritten without them.

    Raises:
        FetchbenchError: the file cannot be written (``results.jsonl`` is untouched).
    """
    path = out_dir / ORPHANS_NAME
    try:
        with open(path, "ab", buffering=0) as f:
            _write_all(f, _lines(records).encode())
            os.fsync(f.fileno())
    except OSError as exc:
        raise _cannot_write(path, exc) from None
    return path


def finite_or_null(obj):
    """``obj`` with every NaN or infinite float (in dicts, lists, tuples) replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    return obj


def strict_json(obj, *, nulls: bool = True, **kwargs) -> str:
    """``json.dumps`` that writes only JSON: non-finite floats become null (``nulls``)
    or raise ValueError (``nulls=False``), never a bare NaN or Infinity."""
    return json.dumps(finite_or_null(obj) if nulls else obj, allow_nan=False, **kwargs)


def _cannot_write(path: Path, exc: OSError) -> FetchbenchError:
    return FetchbenchError(f"cannot write {path}: {exc.strerror or exc}")


def _write_all(f, data: bytes) -> None:
    """Writes all of ``data`` to an unbuffered file (a raw write may stop short)."""
    view = memoryview(data)
    while view:
        n = f.write(view)
        view = view[n if n is not None else len(view):]


def write_text_atomic(path: Path, text: str) -> None:
    """Replaces ``path`` with ``text`` all at once: a full disk or a kill leaves the old
    file (or none), never a torn or empty one.

    Raises:
        FetchbenchError: it cannot be written (the message names the file and why).
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise _cannot_write(path, exc) from None


def _lines(records: list[Outcome]) -> str:
    """``records`` as lines of ``results.jsonl``."""
    return "".join(strict_json(r.to_json()) + "\n" for r in records)


def _write_atomic(path: Path, records: list[Outcome]) -> None:
    write_text_atomic(path, _lines(records))


def _finite(record: dict) -> Outcome:
    """The record of a JSON line, every non-finite number in it None (as written)."""
    return Outcome.from_json(finite_or_null(record))


def run_episodes(specs: list[EpisodeSpec], out_dir: Path, *, workers: int = 1,
                 progress: bool = True, finished: dict[int, Outcome] | None = None,
                 on_record: Callable[[int, Outcome], None] | None = None,
                 record_dir: Path | None = None, backend: str = "local",
                 ray_address: str | None = None) -> list[Outcome]:
    """Runs ``specs``, streaming ``out_dir/results.jsonl``; returns the records
    (:class:`~fetch_tasks.records.Outcome`) in spec order.

    Args:
        specs: the episodes.
        out_dir: folder of ``results.jsonl`` (created if missing).
        workers: worker processes; 1 runs the episodes in this process.
        progress: show a progress bar.
        finished: spec index -> record of episodes already done (a resumed run); they
            are written first and not run again.
        on_record: called with (spec index, record) after each new record is on disk.
        record_dir: write each new episode's rerun recording here
            (:func:`fetch_tasks.recording.part_path`; merged by the caller).
        backend: ``"local"`` (this machine's process pool) or ``"ray"`` (one Ray task per
            episode, :mod:`fetch_tasks.ray_backend`; ``workers`` CPUs of a local Ray
            instance, or the cluster at ``ray_address``). The records are the same.

    Raises:
        RunInterrupted: Ctrl-C (or SIGTERM in :func:`sigterm_as_interrupt`); carries the
            finished records.
        RenderError: the renderer cannot start (the run stops at once).
        RunIncompleteError: a worker process died, or ``results.jsonl`` cannot be written
            (a full disk: what is on disk resumes).
    """
    results_path = out_dir / "results.jsonl"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _cannot_write(results_path, exc) from None
    records = {i: _finite(r.to_json()) for i, r in (finished or {}).items()}
    # Start the file from the kept records only: drops a line a kill tore in half.
    _write_atomic(results_path, [records[i] for i in sorted(records)])
    todo = [i for i in range(len(specs)) if i not in records]
    bar = tqdm(total=len(specs), initial=len(records), desc="episodes", unit="ep",
               disable=not progress, dynamic_ncols=True)
    try:
        try:
            # Unbuffered: each line is on disk when written, and a full disk fails
            # that write, not a later flush.
            f = open(results_path, "ab", buffering=0)
        except OSError as exc:
            raise _cannot_write(results_path, exc) from None
        with f:
            def done(i: int, line: dict) -> None:
                rec = _finite(line)
                try:
                    _write_all(f, _lines([rec]).encode())
                except OSError as exc:
                    raise RunIncompleteError(
                        f"cannot write {results_path}: {exc.strerror or exc}; the "
                        f"{len(records)} episodes finished before are kept there",
                        out_dir=out_dir) from None
                records[i] = rec
                if on_record is not None:
                    on_record(i, rec)
                ok = sum(r.success for r in records.values())
                bar.set_postfix_str(f"success {ok}/{len(records)}")
                bar.update(1)

            if backend == "ray":
                from fetch_tasks.ray_backend import run_ray  # local: Ray is an extra

                run_ray(specs, todo, done, run_one=_run_one, close_at_exit=_close_at_exit,
                        workers=workers, address=ray_address, record_dir=record_dir)
            elif workers <= 1 or len(todo) <= 1:
                with EpisodeResources() as resources:
                    for i in todo:
                        done(i, _run_one(specs[i], record_dir, resources))
            else:
                _run_pool(specs, todo, workers, done, out_dir, record_dir)
    except KeyboardInterrupt as exc:
        raise RunInterrupted(records, getattr(exc, "signum", signal.SIGINT)) from None
    finally:
        bar.close()
    ordered = [records[i] for i in range(len(specs))]
    try:
        _write_atomic(results_path, ordered)  # in episode order; the streamed file stays
    except FetchbenchError as exc:
        raise RunIncompleteError(f"{exc}; every episode finished and is kept there",
                                 out_dir=out_dir, episodes_left=False) from None
    return ordered


def _run_pool(specs: list[EpisodeSpec], todo: list[int], workers: int,
              done: Callable[[int, dict], None], out_dir: Path,
              record_dir: Path | None = None) -> None:
    try:
        run_in_workers(functools.partial(_run_one, record_dir=record_dir),
                       [specs[i] for i in todo], lambda k, rec: done(todo[k], rec),
                       workers=workers, initializer=_init_worker)
    except WorkerDiedError as exc:
        raise RunIncompleteError(
            f"a worker process died (killed, out of memory or crashed inside MuJoCo); "
            f"{len(exc.unfinished)} episodes did not finish. The finished ones are kept in "
            f"{out_dir}/results.jsonl", out_dir=out_dir, worker_died=True) from None


def summarise(records: list[Outcome]) -> dict:
    """Per-scenario (and overall) success rates, intervals and failure reasons."""
    by: dict[str, list[Outcome]] = {}
    for r in records:
        by.setdefault(r.scenario, []).append(r)
    out = {}
    for name, rs in [*by.items(), ("all", records)]:
        n = len(rs)
        k = sum(bool(r.success) for r in rs)
        lo, hi = wilson_interval(k, n)
        pos = sorted(r.position_error_mm for r in rs if r.position_error_mm is not None)
        ax = sorted(r.axis_error_deg for r in rs if r.axis_error_deg is not None)
        out[name] = {
            "episodes": n, "successes": k, "success_rate": round(k / n, 4) if n else 0.0,
            "ci95": [round(lo, 4), round(hi, 4)],
            "failures": dict(Counter(r.failure for r in rs if not r.success)),
            "position_error_mm_median": round(pos[len(pos) // 2], 2) if pos else None,
            "axis_error_deg_median": round(ax[len(ax) // 2], 2) if ax else None,
            "position_error_mm_p90": _p90(pos), "axis_error_deg_p90": _p90(ax),
            **_stage_summary(rs),
        }
    return out


def _p90(values: list[float]) -> float | None:
    return round(float(np.percentile(values, 90)), 2) if len(values) else None


STAGE_KEYS = ("navcam_position_error_mm", "navcam_axis_error_deg", "wrist_position_error_mm",
              "wrist_axis_error_deg")


def _stage_summary(rs: list[Outcome]) -> dict:
    """A camera estimator's per-stage figures (absent for oracle runs); the detection rates
    are None for an estimator that reports no detections."""
    learned = [r for r in rs if r.navcam_detected is not None or r.perception is not None]
    if not learned:
        return {}
    nav = [r for r in learned if r.navcam_detected is not None]
    out: dict = {"navcam_detection_rate": round(float(np.mean(
        [bool(r.navcam_detected) for r in nav])), 4) if nav else None}
    wr = [r for r in learned if r.wrist_detected is not None]
    out["wrist_detection_rate"] = round(float(np.mean([bool(r.wrist_detected) for r in wr])),
                                        4) if wr else None
    for key in STAGE_KEYS:
        v = [getattr(r, key) for r in learned if getattr(r, key) is not None]
        out[f"{key}_median"] = round(float(np.median(v)), 2) if v else None
        out[f"{key}_p90"] = _p90(v)
    out["wrist_looks_mean"] = round(float(np.mean([r.wrist_looks for r in learned])), 2)
    out["look_worse_share"] = look_worse_share(learned)
    return out


LOOK_WORSE_MM = 5.0
"""A grasped estimate this much farther from the truth than the NavCam estimate it started
from counts as a look that made it worse."""


def look_worse_share(records: list[Outcome]) -> float | None:
    """Share of the episodes with a NavCam and a grasped estimate whose grasped estimate is
    more than :data:`LOOK_WORSE_MM` worse than the NavCam one (None without any)."""
    pairs = [(r.position_error_mm, r.navcam_position_error_mm) for r in records
             if r.position_error_mm is not None and r.navcam_position_error_mm is not None]
    if not pairs:
        return None
    return round(sum(used - nav > LOOK_WORSE_MM for used, nav in pairs) / len(pairs), 4)


def stage_table(summary: dict) -> str:
    """Markdown table of the per-stage figures, or '' for an oracle run."""
    if not any("navcam_detection_rate" in s for s in summary.values()):
        return ""
    rows = ["| scenario | NavCam detected | NavCam error (mm / deg) | wrist detected | "
            "wrist error (mm / deg) | grasped error (mm / deg) | looks | worse after looks |",
            "|---|---:|---:|---:|---:|---:|---:|---:|"]

    def f(v) -> str:
        return "-" if v is None else v if isinstance(v, str) else f"{v:g}"

    for name, s in summary.items():
        if "navcam_detection_rate" not in s:
            continue
        rows.append(
            f"| {'**all**' if name == 'all' else name} | {f(_pct(s['navcam_detection_rate']))} | "
            f"{f(s['navcam_position_error_mm_median'])} / {f(s['navcam_axis_error_deg_median'])} "
            f"| {f(_pct(s['wrist_detection_rate']))} | {f(s['wrist_position_error_mm_median'])} / "
            f"{f(s['wrist_axis_error_deg_median'])} | {f(s['position_error_mm_median'])} / "
            f"{f(s['axis_error_deg_median'])} | {s['wrist_looks_mean']:g} | "
            f"{f(_pct(s.get('look_worse_share')))} |")
    return "\n".join(rows)


def _pct(v: float | None) -> str | None:
    return None if v is None else f"{100 * v:.0f} %"


def summary_table(summary: dict) -> str:
    """The printed (and markdown) success table."""
    rows = ["| scenario | episodes | successes | success rate | 95 % CI | failures |",
            "|---|---:|---:|---:|---|---|"]
    for name, s in summary.items():
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items())) or "-"
        lo, hi = s["ci95"]
        label = f"**{name}**" if name == "all" else name
        rate = f"{100 * s['success_rate']:.1f} %"
        rows.append(f"| {label} | {s['episodes']} | {s['successes']} | {rate} | "
                    f"{100 * lo:.0f}-{100 * hi:.0f} % | {fails} |")
    return "\n".join(rows)


LOCK_NAME = ".lock"


def lock_out_dir(out_dir: Path) -> IO:
    """Takes ``out_dir/.lock`` (an exclusive ``flock``, not waiting) for as long as the
    returned file stays open; the kernel drops it when the process ends, however it ends.

    The lock file is left in place: deleting it would let a third run lock a new file
    while a second still holds the old one.

    Raises:
        OutDirError: another process holds the folder (reason ``"in_use"``), or it
            cannot be written (``"cannot_write"``).
    """
    path = out_dir / LOCK_NAME
    try:
        f = open(path, "a")  # noqa: SIM115 (held open for the run's lifetime)
    except OSError as exc:
        raise OutDirError(f"cannot write to {out_dir}: {exc.strerror or exc}", path=out_dir,
                          reason="cannot_write", detail=exc.strerror or str(exc)) from None
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        f.close()
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            raise OutDirError(
                f"{out_dir} is in use by another `fetchbench run` (it holds {path}); wait "
                "for that run to end", path=out_dir, reason="in_use") from None
        raise OutDirError(f"cannot lock {path}: {exc.strerror or exc}", path=out_dir,
                          reason="cannot_write", detail=exc.strerror or str(exc)) from None
    return f


def describe_out_dir(out_dir: Path) -> str:
    """What a non-empty output folder holds, in words: its result count, or its files."""
    records, _ = read_results(out_dir / "results.jsonl")
    if records:
        n = len(records)
        return f"{out_dir} already holds results ({n} episode{'s' if n != 1 else ''} in " \
               "results.jsonl)"
    names = sorted(p.name for p in out_dir.iterdir() if p.name != LOCK_NAME)
    shown = [f"{name} (empty)" if (out_dir / name).is_file() and
             (out_dir / name).stat().st_size == 0 else name for name in names[:5]]
    more = f" and {len(names) - 5} more" if len(names) > 5 else ""
    return f"{out_dir} holds no results but is not empty ({', '.join(shown)}{more})"


def prepare_out_dir(out_dir: Path, force: bool) -> IO:
    """Creates and locks ``out_dir`` (:func:`lock_out_dir`); refuses a non-empty one
    unless ``force``, which deletes the results of the run there.

    Returns:
        The lock: keep it open for the run's lifetime.

    Raises:
        OutDirError: not a folder (reason ``"not_a_folder"``), cannot be created
            (``"cannot_create"``), in use (``"in_use"``) or not empty (``"not_empty"``).
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise OutDirError(f"{out_dir} exists and is not a folder", path=out_dir,
                          reason="not_a_folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutDirError(f"cannot create {out_dir}: {exc.strerror or exc}", path=out_dir,
                          reason="cannot_create", detail=exc.strerror or str(exc)) from None
    lock = lock_out_dir(out_dir)
    try:
        if any(p.name != LOCK_NAME for p in out_dir.iterdir()):
            if not force:
                raise OutDirError(describe_out_dir(out_dir), path=out_dir, reason="not_empty")
            for name in ("results.jsonl", ORPHANS_NAME, "summary.json", "summary.md"):
                (out_dir / name).unlink(missing_ok=True)
    except BaseException:
        lock.close()
        raise
    return lock


def write_summary(out_dir: Path, records: list[Outcome], meta: dict) -> dict:
    """Writes ``summary.json`` and ``summary.md`` of ``records``; returns the summary.

    Plots are not drawn here: they are optional extras that the caller draws after
    everything that must not be lost (results, summary, recording) is on disk.
    """
    summary = finite_or_null(summarise(records))
    write_text_atomic(out_dir / "summary.json",
                      strict_json({"meta": meta, "scenarios": summary}, indent=1) + "\n")
    stages = stage_table(summary)
    if stages:
        stages = f"\nPer stage (medians over the episodes that reached it):\n\n{stages}\n"
    write_text_atomic(out_dir / "summary.md",
                      f"# fetchbench run\n\n{meta.get('description', '')}\n\n"
                      f"{summary_table(summary)}\n{stages}")
    return summary
