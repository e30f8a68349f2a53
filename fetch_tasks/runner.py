"""Runs many episodes (in worker processes), streams results and summarises them.

``results.jsonl`` gets one line per finished episode, flushed at once, so a
long run loses nothing; at the end it is rewritten in episode order, so the
same seeds give the same file whatever the worker count (timings aside).
``summary.json`` / ``summary.md`` hold, per scenario, the episode count,
successes, the success rate with a 95 % Wilson interval and the failure reasons.
"""

from __future__ import annotations

import json
import math
import os
import traceback
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from tqdm import tqdm

from fetch_tasks.episode import EstimatorConfig, Outcome, run_episode
from sim.errors import FetchbenchError
from sim.scenario import Scenario


@dataclass(frozen=True)
class EpisodeSpec:
    scenario: Scenario
    seed: int
    estimator: EstimatorConfig


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _run_one(spec: EpisodeSpec) -> dict:
    try:
        return run_episode(spec.scenario, spec.seed, spec.estimator).to_json()
    except Exception as exc:  # one broken episode must not end the run
        return Outcome(spec.scenario.name, spec.seed, spec.estimator.label(), False, "error",
                       f"{type(exc).__name__}: {exc}",
                       traceback=traceback.format_exc()[-2000:]).to_json()


def _init_worker() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    # One thread per worker: processes, not threads, share the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_episodes(specs: list[EpisodeSpec], out_dir: Path, *, workers: int = 1,
                 progress: bool = True) -> list[dict]:
    """Runs ``specs``, streaming ``out_dir/results.jsonl``; returns the records in spec order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "results.jsonl"
    records: dict[int, dict] = {}
    bar = tqdm(total=len(specs), desc="episodes", unit="ep", disable=not progress,
               dynamic_ncols=True)
    with open(results_path, "a", encoding="utf-8") as f:
        def done(i: int, rec: dict) -> None:
            records[i] = rec
            f.write(json.dumps(rec) + "\n")
            f.flush()
            ok = sum(r["success"] for r in records.values())
            bar.set_postfix_str(f"success {ok}/{len(records)}")
            bar.update(1)

        if workers <= 1:
            for i, spec in enumerate(specs):
                done(i, _run_one(spec))
        else:
            ctx = get_context("spawn")  # EGL contexts and MuJoCo state do not survive fork
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                     initializer=_init_worker) as pool:
                futures = {pool.submit(_run_one, spec): i for i, spec in enumerate(specs)}
                for fut in as_completed(futures):
                    done(futures[fut], fut.result())
    bar.close()
    ordered = [records[i] for i in range(len(specs))]
    tmp = results_path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in ordered), encoding="utf-8")
    os.replace(tmp, results_path)
    return ordered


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
        }
    return out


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


def prepare_out_dir(out_dir: Path, force: bool) -> None:
    """Refuses to overwrite results unless ``force``."""
    if out_dir.exists() and not out_dir.is_dir():
        raise FetchbenchError(f"{out_dir} exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise FetchbenchError(f"{out_dir} already holds results; choose another --out or "
                                  "pass --force to replace them")
        for name in ("results.jsonl", "summary.json", "summary.md"):
            (out_dir / name).unlink(missing_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)


def write_summary(out_dir: Path, records: list[dict], meta: dict) -> dict:
    summary = summarise(records)
    (out_dir / "summary.json").write_text(json.dumps({"meta": meta, "scenarios": summary},
                                                     indent=1) + "\n")
    (out_dir / "summary.md").write_text(
        f"# fetchbench run\n\n{meta.get('description', '')}\n\n{summary_table(summary)}\n")
    return summary
