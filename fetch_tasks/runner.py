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
- Ctrl-C raises :class:`RunInterrupted` carrying the finished records (workers
  ignore SIGINT; the parent stops them), and a worker that dies stops the run
  with a :class:`~sim.errors.FetchbenchError`; finished lines stay on disk in
  both cases;
- ``run_episodes(..., finished=...)`` resumes: it keeps records read back with
  :func:`read_results` (a line torn by a kill is dropped) and runs the rest.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import signal
import traceback
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fetch_tasks.episode import EstimatorConfig, Outcome, run_episode
from sim.errors import FetchbenchError, RenderError
from sim.scenario import Scenario


@dataclass(frozen=True)
class EpisodeSpec:
    scenario: Scenario
    seed: int
    estimator: EstimatorConfig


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
        (out_dir / "config.json").write_text(json.dumps(config, indent=1) + "\n")

    @classmethod
    def load(cls, out_dir: Path) -> RunPlan:
        """Reads ``out_dir/config.json``.

        Raises:
            FetchbenchError: no such folder or file, or it is damaged or too old.
        """
        path = out_dir / "config.json"
        if not out_dir.is_dir():
            raise FetchbenchError(f"nothing to resume: {out_dir} is not a folder")
        if not path.is_file():
            raise FetchbenchError(f"cannot resume {out_dir}: it has no config.json, so it was "
                                  "not written by `fetchbench run`; start a new run instead")
        try:
            config = json.loads(path.read_text(encoding="utf-8"))
            return cls(tuple(Scenario.model_validate(c) for c in config["scenario_configs"]),
                       EstimatorConfig(**config["estimator_config"]), int(config["episodes"]),
                       int(config["first_seed"]), int(config.get("workers", 1)))
        except (ValueError, KeyError, TypeError) as exc:  # pydantic's error is a ValueError
            reason = f"missing key {exc}" if isinstance(exc, KeyError) else type(exc).__name__
            raise FetchbenchError(
                f"cannot resume {out_dir}: {path} is damaged or from an older fetchbench "
                f"({reason}); start a new run (--out elsewhere, or --force)") from None


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval for a success rate (scipy's, exact at k = 0 and k = n).

    A hand-written formula gives 0.9999999999999999 for k = n at some n (4, 10, 19, ...),
    and an error bar drawn from it comes out a hair below zero; scipy returns 0.0 and 1.0
    exactly there. ``n == 0`` gives the uninformative (0, 1).
    """
    if n == 0:
        return (0.0, 1.0)
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=0.95,
                                                         method="wilson")
    return (float(ci.low), float(ci.high))


class RunInterrupted(KeyboardInterrupt):  # noqa: N818 (it is a KeyboardInterrupt)
    """Ctrl-C stopped :func:`run_episodes`.

    Attributes:
        records: spec index -> record of every episode that finished (all on disk).
    """

    def __init__(self, records: dict[int, dict]) -> None:
        super().__init__(f"interrupted after {len(records)} finished episodes")
        self.records = records


def episode_key(record: dict) -> tuple[str, int, str]:
    """What identifies an episode in ``results.jsonl``: scenario, seed, estimator label."""
    return (record["scenario"], int(record["seed"]), record["estimator"])


def _spec_key(spec: EpisodeSpec) -> tuple[str, int, str]:
    return (spec.scenario.name, spec.seed, spec.estimator.label())


def release_freed_memory() -> None:
    """Hands the heap an episode freed back to the OS (glibc only; elsewhere a no-op).

    A scene build allocates ~200 MB of temporaries (the 2048² ground textures);
    glibc keeps freed heap for reuse, so without this each worker of a long run
    would hold ~300 MB more than it uses between episodes.
    """
    global _LIBC
    if _LIBC is None:
        try:
            _LIBC = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        except OSError:
            _LIBC = False
    trim = getattr(_LIBC, "malloc_trim", None) if _LIBC else None
    if trim is not None:
        trim(0)


_LIBC: ctypes.CDLL | bool | None = None


def _run_one(spec: EpisodeSpec, record_dir: Path | None = None) -> dict:
    try:
        recording = {}
        if record_dir is not None:
            from fetch_tasks.recording import part_path

            # one recording per run (named after its folder), a timeline per episode
            recording = {"record_to": part_path(record_dir, spec.scenario.name, spec.seed),
                         "recording_id": record_dir.parent.name}
        return run_episode(spec.scenario, spec.seed, spec.estimator, **recording).to_json()
    except RenderError:
        raise  # no renderer: every later episode would fail alike, so stop the run
    except Exception as exc:  # one broken episode must not end the run
        # Expected faults (physics, scene) explain themselves; anything else keeps its trace.
        trace = None if isinstance(exc, FetchbenchError) else traceback.format_exc()[-2000:]
        return Outcome(spec.scenario.name, spec.seed, spec.estimator.label(), False, "error",
                       f"{type(exc).__name__}: {exc}", traceback=trace).to_json()
    finally:
        release_freed_memory()


def _init_worker() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    # One thread per worker: processes, not threads, share the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C reaches the whole process group; the parent alone handles it and stops us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def read_results(path: Path) -> tuple[list[dict], int]:
    """The records of a (possibly killed) run's ``results.jsonl`` and the unreadable lines.

    A kill can tear the last line in half; such lines (and any that is not a
    record) are counted and skipped, never fatal.
    """
    if not path.is_file():
        return [], 0
    records, bad = [], 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                episode_key(rec)
            except (ValueError, KeyError, TypeError):
                bad += 1
                continue
            records.append(rec)
    return records, bad


def match_finished(specs: list[EpisodeSpec], records: list[dict]) -> dict[int, dict]:
    """Spec index -> record for the records that belong to ``specs`` (first one wins)."""
    slots: dict[tuple[str, int, str], list[int]] = {}
    for i, spec in enumerate(specs):
        slots.setdefault(_spec_key(spec), []).append(i)
    finished: dict[int, dict] = {}
    for rec in records:
        free = slots.get(episode_key(rec))
        if free:
            finished[free.pop(0)] = rec
    return finished


def _write_atomic(path: Path, records: list[dict]) -> None:
    tmp = path.with_suffix(".jsonl.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("".join(json.dumps(r) + "\n" for r in records))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancels what has not started and ends the workers now (their episodes are redone
    on ``--resume``)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:  # ProcessPoolExecutor has no public terminate before 3.14
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(timeout=10)


def run_episodes(specs: list[EpisodeSpec], out_dir: Path, *, workers: int = 1,
                 progress: bool = True, finished: dict[int, dict] | None = None,
                 on_record: Callable[[int, dict], None] | None = None,
                 record_dir: Path | None = None) -> list[dict]:
    """Runs ``specs``, streaming ``out_dir/results.jsonl``; returns the records in spec order.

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

    Raises:
        RunInterrupted: Ctrl-C; carries the finished records.
        RenderError: the renderer cannot start (the run stops at once).
        FetchbenchError: a worker process died.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "results.jsonl"
    records: dict[int, dict] = dict(finished or {})
    # Start the file from the kept records only: drops a line a kill tore in half.
    _write_atomic(results_path, [records[i] for i in sorted(records)])
    todo = [i for i in range(len(specs)) if i not in records]
    bar = tqdm(total=len(specs), initial=len(records), desc="episodes", unit="ep",
               disable=not progress, dynamic_ncols=True)
    try:
        with open(results_path, "a", encoding="utf-8") as f:
            def done(i: int, rec: dict) -> None:
                records[i] = rec
                f.write(json.dumps(rec) + "\n")
                f.flush()
                if on_record is not None:
                    on_record(i, rec)
                ok = sum(r["success"] for r in records.values())
                bar.set_postfix_str(f"success {ok}/{len(records)}")
                bar.update(1)

            if workers <= 1 or len(todo) <= 1:
                for i in todo:
                    done(i, _run_one(specs[i], record_dir))
            else:
                _run_pool(specs, todo, workers, done, out_dir, record_dir)
    except KeyboardInterrupt:
        raise RunInterrupted(records) from None
    finally:
        bar.close()
    ordered = [records[i] for i in range(len(specs))]
    _write_atomic(results_path, ordered)
    return ordered


def _run_pool(specs: list[EpisodeSpec], todo: list[int], workers: int,
              done: Callable[[int, dict], None], out_dir: Path,
              record_dir: Path | None = None) -> None:
    ctx = get_context("spawn")  # EGL contexts and MuJoCo state do not survive fork
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                               initializer=_init_worker)
    n_done = 0
    try:
        futures = {pool.submit(_run_one, specs[i], record_dir): i for i in todo}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
            n_done += 1
    except BrokenProcessPool:
        _stop_pool(pool)
        unfinished = len(todo) - n_done
        raise FetchbenchError(
            f"a worker process died (killed, out of memory or crashed inside MuJoCo); "
            f"{unfinished} episodes did not finish. The finished ones are kept in "
            f"{out_dir}/results.jsonl: run `fetchbench run --resume {out_dir}` to run the "
            "rest (with --workers 1 to see which episode crashes)") from None
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown()


def summarise(records: list[dict]) -> dict:
    """Per-scenario (and overall) success rates, intervals and failure reasons."""
    by: dict[str, list[dict]] = {}
    for r in records:
        by.setdefault(r["scenario"], []).append(r)
    out = {}
    for name, rs in [*by.items(), ("all", records)]:
        n = len(rs)
        k = sum(bool(r["success"]) for r in rs)
        lo, hi = wilson_interval(k, n)
        pos = sorted(r["position_error_mm"] for r in rs if r.get("position_error_mm") is not None)
        ax = sorted(r["axis_error_deg"] for r in rs if r.get("axis_error_deg") is not None)
        out[name] = {
            "episodes": n, "successes": k, "success_rate": round(k / n, 4) if n else 0.0,
            "ci95": [round(lo, 4), round(hi, 4)],
            "failures": dict(Counter(r["failure"] for r in rs if not r["success"])),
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


def _stage_summary(rs: list[dict]) -> dict:
    """The learned estimator's per-stage figures (absent for oracle runs)."""
    learned = [r for r in rs if r.get("navcam_detected") is not None]
    if not learned:
        return {}
    out: dict = {"navcam_detection_rate": round(float(np.mean(
        [bool(r["navcam_detected"]) for r in learned])), 4)}
    wr = [r for r in learned if r.get("wrist_detected") is not None]
    out["wrist_detection_rate"] = round(float(np.mean([bool(r["wrist_detected"]) for r in wr])),
                                        4) if wr else None
    for key in STAGE_KEYS:
        v = [r[key] for r in learned if r.get(key) is not None]
        out[f"{key}_median"] = round(float(np.median(v)), 2) if v else None
        out[f"{key}_p90"] = _p90(v)
    out["wrist_looks_mean"] = round(float(np.mean([r.get("wrist_looks", 0) for r in learned])),
                                    2)
    out["look_worse_share"] = look_worse_share(learned)
    return out


LOOK_WORSE_MM = 5.0
"""A grasped estimate this much farther from the truth than the NavCam estimate it started
from counts as a look that made it worse."""


def look_worse_share(records: list[dict]) -> float | None:
    """Share of the episodes with a NavCam and a grasped estimate whose grasped estimate is
    more than :data:`LOOK_WORSE_MM` worse than the NavCam one (None without any)."""
    pairs = [(r["position_error_mm"], r["navcam_position_error_mm"]) for r in records
             if r.get("position_error_mm") is not None and
             r.get("navcam_position_error_mm") is not None]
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


def prepare_out_dir(out_dir: Path, force: bool, *, resumable: bool = False) -> None:
    """Refuses to overwrite results unless ``force``.

    Args:
        resumable: the command has ``--resume DIR``; the refusal mentions it.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise FetchbenchError(f"{out_dir} exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            resume = (f"; if a run there was killed or interrupted, `--resume {out_dir}` "
                      "finishes it") if resumable else ""
            raise FetchbenchError(f"{out_dir} already holds results; choose another --out or "
                                  f"pass --force to replace them{resume}")
        for name in ("results.jsonl", "summary.json", "summary.md"):
            (out_dir / name).unlink(missing_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)


def write_summary(out_dir: Path, records: list[dict], meta: dict) -> dict:
    """Writes ``summary.json`` and ``summary.md`` of ``records``; returns the summary.

    Plots are not drawn here: they are optional extras that the caller draws after
    everything that must not be lost (results, summary, recording) is on disk.
    """
    summary = summarise(records)
    (out_dir / "summary.json").write_text(json.dumps({"meta": meta, "scenarios": summary},
                                                     indent=1) + "\n")
    stages = stage_table(summary)
    if stages:
        stages = f"\nPer stage (medians over the episodes that reached it):\n\n{stages}\n"
    (out_dir / "summary.md").write_text(
        f"# fetchbench run\n\n{meta.get('description', '')}\n\n{summary_table(summary)}\n"
        f"{stages}")
    return summary
