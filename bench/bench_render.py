"""Render benchmark: time per camera and mode, and the ratio to a bare mujoco.Renderer.

Usage:
    python bench/bench_render.py [--scenario nominal] [--seed 0] [--reps 15] [--json PATH]

Both sides render the same model, state and camera at the same size and include
the scene update (``mjv_updateScene``); fetchbench's side is
``sim.Renderer.rgb/depth/segmentation`` (segmentation also maps geoms to
labels), the bare side ``mujoco.Renderer.update_scene`` + ``render``. Calls
alternate so machine noise hits both alike; medians are reported.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

import sim  # noqa: E402
from sim.truth import tube_views  # noqa: E402


def _median_ms(samples: list[float]) -> float:
    return 1000 * statistics.median(samples)


def bench(scenario_name: str, seed: int, reps: int) -> dict:
    scenario = sim.load_scenario(scenario_name)
    builds = []
    for s in range(seed, seed + 5):  # scene build time, median over 5 seeds
        t0 = time.perf_counter()
        world = sim.build_scene(scenario, s)
        builds.append(time.perf_counter() - t0)
    world = sim.build_scene(scenario, seed)
    results = {"scenario": scenario_name, "seed": seed, "reps": reps,
               "build_scene_s": round(statistics.median(builds), 3), "cameras": {},
               "shadow_size": scenario.render.shadow_size,
               "msaa_samples": scenario.render.msaa_samples,
               "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, MUJOCO_GL="
                          f"{os.environ.get('MUJOCO_GL')}"}
    ours = sim.Renderer(world)
    for camera in ("navcam_left", "wrist"):
        width, height = world.camera_sizes[camera]
        bare = mujoco.Renderer(world.model, height, width)
        modes = {}
        for mode in ("rgb", "depth", "segmentation"):
            if mode == "depth":
                bare.enable_depth_rendering()
            elif mode == "segmentation":
                bare.enable_segmentation_rendering()
            else:
                bare.disable_depth_rendering()
                bare.disable_segmentation_rendering()
            call = getattr(ours, mode)
            call(camera)  # warm up both
            bare.update_scene(world.data, camera)
            bare.render()
            t_ours, t_bare = [], []
            for _ in range(reps):
                t = time.perf_counter()
                call(camera)
                t_ours.append(time.perf_counter() - t)
                t = time.perf_counter()
                bare.update_scene(world.data, camera)
                bare.render()
                t_bare.append(time.perf_counter() - t)
            modes[mode] = {"fetchbench_ms": round(_median_ms(t_ours), 2),
                           "bare_ms": round(_median_ms(t_bare), 2),
                           "ratio": round(statistics.median(t_ours) / statistics.median(t_bare),
                                          3)}
        bare.close()
        t_truth = []
        for _ in range(max(3, reps // 3)):
            t = time.perf_counter()
            tube_views(world, ours, camera)
            t_truth.append(time.perf_counter() - t)
        results["cameras"][camera] = {"size": f"{width}x{height}", "modes": modes,
                                      "truth_ms": round(_median_ms(t_truth), 1)}
    ours.close()
    return results


def to_markdown(r: dict) -> str:
    lines = [f"Scenario `{r['scenario']}` seed {r['seed']}, shadow map {r['shadow_size']}, "
             f"MSAA {r['msaa_samples']}x, {r['reps']} reps (medians); {r['machine']}; "
             f"build_scene (median of 5 seeds) {r['build_scene_s']} s.", "",
             "| camera | size | mode | fetchbench ms | bare mujoco.Renderer ms | ratio |",
             "|---|---|---|---:|---:|---:|"]
    for cam, c in r["cameras"].items():
        for mode, m in c["modes"].items():
            lines.append(f"| {cam} | {c['size']} | {mode} | {m['fetchbench_ms']} | "
                         f"{m['bare_ms']} | {m['ratio']} |")
    lines.append("")
    lines.append("Ground truth of all tubes (segmentation + tube-only silhouette + keypoints): "
                 + ", ".join(f"{cam} {c['truth_ms']} ms" for cam, c in r["cameras"].items()))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="nominal")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    results = bench(args.scenario, args.seed, args.reps)
    print(to_markdown(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
