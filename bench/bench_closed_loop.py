"""Closed-loop benchmark: learned episodes per minute, time per stage, peak memory per worker.

Usage:
    python bench/bench_closed_loop.py [--episodes 2] [--seed 300000] [--workers 1,2]
                                      [--profiles full,fast] [--rerun-episodes 6]
                                      [--json out/bench_closed_loop.json]

Runs ``--episodes`` learned episodes (shipped weights) of every scenario of the
default suite through the real runner (``fetchbench run``'s code path), once per
worker count, each in a fresh process so that memory peaks are per configuration.
Reports episodes per minute (wall clock, including the workers' start and weight
loading), the median seconds per stage from ``results.jsonl``'s timings (scene
build, NavCam perception, wrist perception, the arm's motion and physics), and the
peak resident memory of one worker (``ru_maxrss`` of the pool's workers; with one
worker the episodes run in the runner's own process, whose peak is reported).
``--profiles`` plays the same episodes with each ``render.profile`` (``full``, the
scenarios as shipped; ``fast``, :data:`sim.scenario.FAST_PROFILE`), one after the other in
this run. ``--rerun-episodes N`` also times N recorded episodes (``--rerun``) on one worker
(full profile).
Seeds: the bench range (300,000+, docs/seeds.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
from sim.seeds import BENCH_SEED  # noqa: E402

STAGES = ("build_s", "navcam_perception_s", "wrist_perception_s", "motion_s", "scoring_s",
          "total_s")


def _child(workers: int, episodes: int, seed: int, record: bool, profile: str) -> dict:
    """One configuration, in this (fresh) process."""
    import sim
    from fetch_tasks.episode import EstimatorConfig
    from fetch_tasks.runner import EpisodeSpec, run_episodes
    from sim.scenario import override

    cfg = EstimatorConfig("learned")
    specs = [EpisodeSpec(override(sc, {"render.profile": profile}), seed + i, cfg)
             for sc in sim.load_suite("default") for i in range(episodes)]
    out = Path(tempfile.mkdtemp(prefix="bench-closed-loop-"))
    t0 = time.perf_counter()
    records = run_episodes(specs, out, workers=workers, progress=False,
                           record_dir=out / "rerun-parts" if record else None)
    wall = time.perf_counter() - t0
    rrd_mb = sum(p.stat().st_size for p in (out / "rerun-parts").glob("*.rrd")) / 1e6 \
        if record else None
    shutil.rmtree(out, ignore_errors=True)
    self_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB -> MiB
    child_peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    stage: dict[str, list[float]] = {k: [] for k in STAGES}
    for r in records:
        t = r.timings
        motion = t.get("pickup_s", 0.0) - t.get("wrist_perception_s", 0.0)
        for k, v in (*((k, t.get(k)) for k in STAGES if k != "motion_s"), ("motion_s", motion)):
            if v is not None:
                stage[k].append(v)
    return {
        "workers": workers, "profile": profile, "recorded": record, "episodes": len(records),
        "successes": sum(r.success for r in records),
        "errors": sum(r.failure == "error" for r in records),
        "wall_s": round(wall, 1), "episodes_per_min": round(len(records) / wall * 60, 2),
        "stage_median_s": {k: round(statistics.median(v), 3) for k, v in stage.items() if v},
        "peak_rss_per_worker_mib": round(self_peak if workers == 1 else child_peak, 1),
        "runner_peak_rss_mib": round(self_peak, 1),
        "rrd_mb_per_episode": round(rrd_mb / len(records), 2) if record else None,
    }


def run_config(workers: int, episodes: int, seed: int, record: bool = False,
               profile: str = "full") -> dict:
    cmd = [sys.executable, __file__, "--child", str(workers), "--episodes", str(episodes),
           "--seed", str(seed), "--profile", profile] + (["--record"] if record else [])
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2, help="per scenario (default 2)")
    ap.add_argument("--seed", type=int, default=BENCH_SEED)
    ap.add_argument("--workers", default="1,2", help="worker counts (default 1,2)")
    ap.add_argument("--profiles", default="full",
                    help="render profiles, each on the same episodes (default full; e.g. "
                    "full,fast)")
    ap.add_argument("--rerun-episodes", type=int, default=1,
                    help="per scenario, recorded, one worker (0: skip; default 1)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--record", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--profile", default="full", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        print(json.dumps(_child(a.child, a.episodes, a.seed, a.record, a.profile)))
        return

    rows = [run_config(int(w), a.episodes, a.seed, profile=prof)
            for prof in a.profiles.split(",") for w in a.workers.split(",")]
    if a.rerun_episodes:
        rows.append(run_config(1, a.rerun_episodes, a.seed, record=True))
    print("| profile | workers | recorded | episodes | successes | episodes/min | build | "
          "NavCam perception | wrist perception | motion + physics | scoring | episode | "
          "peak RSS / worker |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        s = r["stage_median_s"]
        print(f"| {r['profile']} | {r['workers']} | {'yes' if r['recorded'] else 'no'} | "
              f"{r['episodes']} | "
              f"{r['successes']} | {r['episodes_per_min']:.1f} | {s['build_s']:.2f} s | "
              f"{s['navcam_perception_s']:.2f} s | {s.get('wrist_perception_s', 0):.2f} s | "
              f"{s['motion_s']:.2f} s | {s.get('scoring_s', 0):.2f} s "
              f"({s.get('scoring_s', 0) / s['total_s']:.0%}) | {s['total_s']:.2f} s | "
              f"{r['peak_rss_per_worker_mib']:.0f} MiB |")
    rec = [r for r in rows if r["recorded"]]
    if rec:
        print(f"recording: {rec[0]['rrd_mb_per_episode']} MB per episode")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"machine": {"cpus": os.cpu_count(),
                                                  "python": platform.python_version()},
                                      "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
