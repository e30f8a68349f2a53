"""Ray against the local pool: episodes per minute of the same episodes on both backends.

Usage:
    python bench/bench_ray.py [--estimator learned] [--episodes 3] [--rounds 2]
                              [--workers 2] [--seed 300000] [--json out/bench_ray.json]

Runs the same episodes (``--episodes`` per scenario of the default suite, bench seeds
300,000+) through :func:`fetch_tasks.runner.run_episodes` with ``backend="local"`` and
``backend="ray"``, alternating for ``--rounds`` rounds in this one process so that both
see the same machine. Two figures per backend:

- **end to end**: wall clock of the whole call, including the pool's or Ray's start (a
  local Ray instance: ``ray.init`` and ``ray.shutdown``) and the workers' weight loading;
- **steady**: seconds from the first finished episode to the last, per episode after
  the first (the start costs excluded), i.e. what a long sweep sees.

It also checks that both backends gave the same records (timings aside). The overhead is
``local episodes/min / ray episodes/min - 1`` for each figure (medians over the rounds).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

os.environ.setdefault("MUJOCO_GL", "egl")
from sim.seeds import BENCH_SEED  # noqa: E402

if TYPE_CHECKING:
    from fetch_tasks.records import Outcome


def _one(backend: str, specs, workers: int) -> tuple[float, float, list[Outcome]]:
    from fetch_tasks.runner import run_episodes

    out = Path(tempfile.mkdtemp(prefix=f"bench-ray-{backend}-"))
    stamps: list[float] = []
    t0 = time.perf_counter()
    records = run_episodes(specs, out, workers=workers, progress=False, backend=backend,
                           on_record=lambda i, rec: stamps.append(time.perf_counter()))
    wall = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    steady = (stamps[-1] - stamps[0]) / (len(stamps) - 1) if len(stamps) > 1 else float("nan")
    return wall, steady, records


def _strip(records: list[Outcome]) -> list[Outcome]:
    return [replace(r, timings={}) for r in records]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--estimator", default="learned", choices=["learned", "oracle"])
    ap.add_argument("--episodes", type=int, default=3, help="per scenario of the default suite")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=BENCH_SEED)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    import sim
    from fetch_tasks.episode import EstimatorConfig
    from fetch_tasks.runner import EpisodeSpec

    cfg = EstimatorConfig(args.estimator)
    specs = [EpisodeSpec(sc, args.seed + i, cfg) for sc in sim.load_suite("default")
             for i in range(args.episodes)]
    runs: dict[str, list[tuple[float, float]]] = {"local": [], "ray": []}
    reference = None
    for r in range(args.rounds):
        for backend in ("local", "ray") if r % 2 == 0 else ("ray", "local"):
            wall, steady, records = _one(backend, specs, args.workers)
            runs[backend].append((wall, steady))
            print(f"round {r + 1} {backend:5s}: {len(specs)} episodes in {wall:.1f} s "
                  f"({60 * len(specs) / wall:.1f}/min end to end, {steady:.2f} s/episode "
                  "steady)", flush=True)
            if reference is None:
                reference = _strip(records)
            elif _strip(records) != reference:
                raise SystemExit(f"{backend} gave other records than the first run")
    out = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
           "estimator": args.estimator, "episodes": len(specs), "workers": args.workers,
           "rounds": args.rounds, "identical_records": True}
    for backend, rows in runs.items():
        wall = statistics.median(w for w, _ in rows)
        steady = statistics.median(s for _, s in rows)
        out[backend] = {"end_to_end_s": round(wall, 1),
                        "end_to_end_per_min": round(60 * len(specs) / wall, 2),
                        "steady_s_per_episode": round(steady, 2),
                        "steady_per_min": round(60 / steady, 2)}
    out["overhead_end_to_end"] = round(out["local"]["end_to_end_per_min"]
                                       / out["ray"]["end_to_end_per_min"] - 1, 3)
    out["overhead_steady"] = round(out["local"]["steady_per_min"]
                                   / out["ray"]["steady_per_min"] - 1, 3)
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
