"""Soak benchmark: hundreds of oracle episodes in one process; memory stays flat, nothing lost.

Usage:
    python bench/bench_soak.py [--episodes 300] [--scenario nominal] [--seed 300000]
                               [--out out/soak] [--json out/soak.json]
    python bench/bench_soak.py --render 50 [--json out/soak_render.json]

Runs ``--episodes`` zero-noise oracle episodes through the real runner
(``fetchbench run``'s code path) with one worker, i.e. all in this process,
and after every episode samples the resident set (VmRSS) and its peak (VmHWM)
from ``/proc/self/status``. Reports the peak at episode 10 and at the last
episode (target: growth under 5 %), the resident set every 25 episodes, the
episodes that came back as ``error``, and the results lost: episodes run minus
distinct (scenario, seed) records in ``results.jsonl`` (target: 0).

With ``--render N`` it instead builds N worlds and renders RGB, depth and
segmentation of the three cameras of each with one :class:`sim.Renderer`
rebound to every world (as a camera-based estimator does), to show that GL
and MuJoCo render contexts are freed, not piled up.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import sim  # noqa: E402
from fetch_tasks.episode import EstimatorConfig  # noqa: E402
from fetch_tasks.records import Outcome  # noqa: E402
from fetch_tasks.runner import (  # noqa: E402
    EpisodeSpec,
    read_results,
    release_freed_memory,
    run_episodes,
)
from sim.seeds import BENCH_SEED  # noqa: E402


def memory_mb() -> tuple[float, float]:
    """(VmRSS, VmHWM) of this process in MiB."""
    fields = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = int(value.split()[0]) / 1024  # kB -> MiB
    return fields["VmRSS"], fields["VmHWM"]


def soak(scenario: str, episodes: int, first_seed: int, out_dir: Path) -> dict:
    sc = sim.load_scenario(scenario)
    specs = [EpisodeSpec(sc, first_seed + i, EstimatorConfig()) for i in range(episodes)]
    samples: list[dict] = []
    t0 = time.perf_counter()

    def sample(_index: int, _record: Outcome) -> None:
        rss, hwm = memory_mb()
        samples.append({"episode": len(samples) + 1, "rss_mb": round(rss, 1),
                        "peak_rss_mb": round(hwm, 1),
                        "elapsed_s": round(time.perf_counter() - t0, 1)})

    if out_dir.exists():
        shutil.rmtree(out_dir)
    start_rss, _ = memory_mb()
    records = run_episodes(specs, out_dir, workers=1, on_record=sample)
    wall = time.perf_counter() - t0
    on_disk, unreadable = read_results(out_dir / "results.jsonl")
    keys = {(r.scenario, r.seed) for r in on_disk}
    at10 = samples[min(9, len(samples) - 1)]
    last = samples[-1]
    return {
        "scenario": scenario, "episodes": episodes, "first_seed": first_seed,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, python "
                   f"{platform.python_version()}",
        "rss_before_mb": round(start_rss, 1),
        "peak_rss_at_10_mb": at10["peak_rss_mb"], "peak_rss_at_end_mb": last["peak_rss_mb"],
        "peak_growth_pct": round(100 * (last["peak_rss_mb"] / at10["peak_rss_mb"] - 1), 2),
        "rss_at_10_mb": at10["rss_mb"], "rss_at_end_mb": last["rss_mb"],
        "results_lines": len(on_disk), "unreadable_lines": unreadable,
        "lost_results": episodes - len(keys),
        "successes": sum(r.success for r in records),
        "errors": sum(r.failure == "error" for r in records),
        "wall_s": round(wall, 1), "episodes_per_min": round(60 * episodes / wall, 1),
        "samples": samples,
    }


def render_soak(scenario: str, worlds: int, first_seed: int) -> dict:
    sc = sim.load_scenario(scenario)
    samples: list[dict] = []
    t0 = time.perf_counter()
    with sim.Renderer(max_width=max(sc.navcam.width, sc.wrist_camera.width),
                      max_height=max(sc.navcam.height, sc.wrist_camera.height)) as renderer:
        for i in range(worlds):
            world = sim.build_scene(sc, first_seed + i)
            renderer.bind(world)
            for camera in world.camera_sizes:
                renderer.frame(camera, depth=True, segmentation=True)
            del world
            release_freed_memory()  # as the runner does after each episode
            rss, hwm = memory_mb()
            samples.append({"episode": i + 1, "rss_mb": round(rss, 1),
                            "peak_rss_mb": round(hwm, 1),
                            "elapsed_s": round(time.perf_counter() - t0, 1)})
    at5, last = samples[min(4, len(samples) - 1)], samples[-1]
    return {"scenario": scenario, "worlds": worlds, "first_seed": first_seed,
            "rss_at_5_mb": at5["rss_mb"], "rss_at_end_mb": last["rss_mb"],
            "peak_rss_at_5_mb": at5["peak_rss_mb"], "peak_rss_at_end_mb": last["peak_rss_mb"],
            "rss_growth_pct": round(100 * (last["rss_mb"] / at5["rss_mb"] - 1), 2),
            "wall_s": round(time.perf_counter() - t0, 1), "samples": samples}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--scenario", default="nominal")
    parser.add_argument("--seed", type=int, default=BENCH_SEED)
    parser.add_argument("--out", type=Path, default=Path("out/soak"),
                        help="run folder (replaced)")
    parser.add_argument("--json", type=Path, default=Path("out/soak.json"))
    parser.add_argument("--render", type=int, default=0, metavar="N",
                        help="instead: render N worlds with one rebound renderer")
    args = parser.parse_args()
    if args.render:
        r = render_soak(args.scenario, args.render, args.seed)
        print(f"render soak: {r['worlds']} worlds of {r['scenario']}, one renderer, RGB + "
              "depth + segmentation of 3 cameras each")
        print("| world | RSS MiB | peak RSS MiB |")
        print("|---:|---:|---:|")
        for s in r["samples"]:
            if s["episode"] in (1, 5) or s["episode"] % 10 == 0:
                print(f"| {s['episode']} | {s['rss_mb']:.1f} | {s['peak_rss_mb']:.1f} |")
        print(f"RSS after world 5: {r['rss_at_5_mb']:.1f} MiB, after world {r['worlds']}: "
              f"{r['rss_at_end_mb']:.1f} MiB ({r['rss_growth_pct']:+.2f} %); peak "
              f"{r['peak_rss_at_5_mb']:.1f} -> {r['peak_rss_at_end_mb']:.1f} MiB")
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1) + "\n")
        print(f"wrote {args.json}")
        return
    if args.episodes < 10:
        parser.error("--episodes must be at least 10 (the baseline is episode 10)")
    r = soak(args.scenario, args.episodes, args.seed, args.out)
    print(f"soak: {r['episodes']} oracle episodes of {r['scenario']} (seeds {r['first_seed']}-"
          f"{r['first_seed'] + r['episodes'] - 1}), 1 worker, {r['machine']}")
    print("| episode | RSS MiB | peak RSS MiB | elapsed s |")
    print("|---:|---:|---:|---:|")
    for s in r["samples"]:
        if s["episode"] in (1, 10) or s["episode"] % 25 == 0 or s["episode"] == r["episodes"]:
            print(f"| {s['episode']} | {s['rss_mb']:.1f} | {s['peak_rss_mb']:.1f} | "
                  f"{s['elapsed_s']:.1f} |")
    print(f"peak RSS at episode 10: {r['peak_rss_at_10_mb']:.1f} MiB, at episode "
          f"{r['episodes']}: {r['peak_rss_at_end_mb']:.1f} MiB (growth {r['peak_growth_pct']:+.2f} "
          f"%, target < 5 %)")
    print(f"results: {r['results_lines']} lines for {r['episodes']} episodes, lost "
          f"{r['lost_results']}, unreadable {r['unreadable_lines']}; successes "
          f"{r['successes']}, errors {r['errors']}; {r['episodes_per_min']} episodes/min "
          f"({r['wall_s']:.0f} s)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(r, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
