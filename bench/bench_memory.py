"""Where a learned worker's memory goes (issue 17: peak RSS <= 1.0 GiB per learned worker).

Usage:
    python bench/bench_memory.py [--episodes 12] [--seed 300000] [--scenarios ...]
                                 [--json out/bench_memory.json]

Learned episodes (shipped weights) of the default suite's scenarios in turn, one process,
one thread per library (``OMP_NUM_THREADS=1``), each played as a pool worker plays it
(``fetch_tasks.runner._run_one`` with one shared ``EpisodeResources``: the freed heap
handed back after each episode). A thread samples the process's resident set
(``VmRSS``) every 5 ms and tags each sample with what the episode is doing: building the
scene, making the ground textures (at the first draw), rendering, the estimator, or the
rest. Reported per phase: the RSS when it first starts, the highest RSS seen in it, and
how far the RSS rose within one call of it (median and largest over the calls); per
episode: the RSS after it and the process's peak so far (``ru_maxrss``).
Seeds: the bench range (300,000+, docs/seeds.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from sim.seeds import BENCH_SEED  # noqa: E402

SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast")


def rss_mib() -> float:
    """This process's resident set now (MiB)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def peak_mib() -> float:
    """This process's highest resident set so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class Sampler:
    """Samples the RSS in a thread, each sample tagged with the phase set last."""

    def __init__(self, period_s: float = 0.005) -> None:
        self.phase = "import"
        self.first: dict[str, float] = {}
        self.peak: dict[str, float] = defaultdict(float)
        self.rises: dict[str, list[float]] = defaultdict(list)
        self._high = 0.0
        self._period = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            v, p = rss_mib(), self.phase
            self.first.setdefault(p, v)
            self.peak[p] = max(self.peak[p], v)
            self._high = max(self._high, v)
            time.sleep(self._period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    @contextmanager
    def tagged(self, phase: str):
        """Tags the samples of the block ``phase`` and notes how far the RSS rose in it
        over where it started (the highest sample, or the end, whichever is higher)."""
        before, self.phase = self.phase, phase
        start = rss_mib()
        outer, self._high = self._high, start
        try:
            yield
        finally:
            self.rises[phase].append(max(self._high, rss_mib()) - start)
            self._high = max(outer, self._high)
            self.phase = before


def _tag(sampler: Sampler, owner, name: str, phase: str) -> None:
    """Wraps ``owner.name`` so that its calls are tagged ``phase``."""
    fn = getattr(owner, name)

    def wrapped(*args, **kwargs):
        with sampler.tagged(phase):
            return fn(*args, **kwargs)

    setattr(owner, name, wrapped)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12, help="episodes in all (default 12)")
    ap.add_argument("--seed", type=int, default=BENCH_SEED, help="first seed (default 300000)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    sampler = Sampler()
    import fetch_tasks.episode as episode
    import sim.render as render
    import sim.terrain as terrain
    from fetch_tasks.episode import EstimatorConfig
    from fetch_tasks.resources import EpisodeResources
    from fetch_tasks.runner import EpisodeSpec, _run_one
    from perception.two_stage import TwoStageEstimator
    from sim.scenario import load_scenario

    _tag(sampler, episode, "build_scene", "build")
    _tag(sampler, terrain, "regolith_images", "textures")
    _tag(sampler, TwoStageEstimator, "estimate", "estimate")
    for kind in ("rgb", "depth", "segmentation"):
        _tag(sampler, render.Renderer, kind, "render")
    names = args.scenarios.split(",")
    rows = []
    with EpisodeResources() as resources:
        for k in range(args.episodes):
            name, seed = names[k % len(names)], args.seed + k // len(names)
            sampler.phase = "episode (the rest)"
            spec = EpisodeSpec(load_scenario(name), seed, EstimatorConfig("learned"))
            out = _run_one(spec, resources=resources)  # as a pool worker plays it
            rows.append({"scenario": name, "seed": seed, "success": out["success"],
                         "rss_after_mib": round(rss_mib()), "peak_so_far_mib": round(peak_mib())})
            print(f"{name:11s} {seed}  picked {str(out['success']):5s}  RSS after "
                  f"{rows[-1]['rss_after_mib']:5d} MiB  peak so far "
                  f"{rows[-1]['peak_so_far_mib']:5d} MiB", flush=True)
    time.sleep(0.05)
    sampler.stop()
    phases = {p: {"first_mib": round(sampler.first[p]), "peak_mib": round(sampler.peak[p]),
                  **({"calls": len(r), "rise_median_mib": round(statistics.median(r)),
                      "rise_max_mib": round(max(r))} if (r := sampler.rises.get(p)) else {})}
              for p in sampler.first}
    print("\n| phase | RSS when it first starts (MiB) | highest RSS in it (MiB) | calls | "
          "rise in a call, median / max (MiB) |")
    print("|---|---:|---:|---:|---:|")
    for p, v in phases.items():
        rise = f"{v['rise_median_mib']} / {v['rise_max_mib']}" if "calls" in v else "-"
        print(f"| {p} | {v['first_mib']} | {v['peak_mib']} | {v.get('calls', '-')} | {rise} |")
    print(f"\npeak RSS of the process: {peak_mib():.0f} MiB")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "episodes": rows, "phases": phases, "peak_mib": round(peak_mib()),
            "machine": platform.platform(), "python": sys.version.split()[0]}, indent=1))


if __name__ == "__main__":
    main()
