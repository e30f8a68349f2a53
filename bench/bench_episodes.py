"""Episode benchmark: oracle pickups per minute, where the time goes, stepping overhead.

Usage:
    python bench/bench_episodes.py [--episodes 8] [--reps 7] [--json PATH]

1. Episodes per minute with the zero-noise oracle on ``nominal`` through the
   real runner (``fetchbench run``'s code path), with 1 and 2 worker processes.
2. The split of one episode's wall time: scene build, physics (inside
   ``mj_step``), control (planning, IK, trajectory and contact checks: the rest
   of the pickup), and rendering the three observation images the gymnasium
   env returns (the oracle itself renders nothing).
3. The ratio of fetchbench's stepping (``Executor.hold``: actuator targets,
   ``mj_step`` in 100 Hz ticks, contact checks) to a bare ``mj_step`` loop for
   the same number of steps from the same state (target <= 1.1).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import sim  # noqa: E402
from fetch_tasks.arm import Executor  # noqa: E402
from fetch_tasks.episode import EstimatorConfig  # noqa: E402
from fetch_tasks.oracle import OracleEstimator  # noqa: E402
from fetch_tasks.pickup import Pickup  # noqa: E402
from fetch_tasks.runner import EpisodeSpec, run_episodes  # noqa: E402
from sim.seeds import BENCH_SEED  # noqa: E402


def episodes_per_minute(n: int, workers: int, first_seed: int = BENCH_SEED) -> tuple[float, int]:
    scenario = sim.load_scenario("nominal")
    specs = [EpisodeSpec(scenario, first_seed + i, EstimatorConfig()) for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        records = run_episodes(specs, Path(tmp), workers=workers, progress=False)
        wall = time.perf_counter() - t0
    return 60.0 * n / wall, sum(r.success for r in records)


def time_split(n: int, first_seed: int = BENCH_SEED + 100) -> dict[str, float]:
    scenario = sim.load_scenario("nominal")
    parts: dict[str, list[float]] = {"build": [], "physics": [], "control": [], "render": []}
    renderer = sim.Renderer()
    for seed in range(first_seed, first_seed + n):
        t0 = time.perf_counter()
        world = sim.build_scene(scenario, seed)
        parts["build"].append(time.perf_counter() - t0)
        t1 = time.perf_counter()
        renderer.bind(world)
        for cam in ("navcam_left", "navcam_right"):
            renderer.rgb(cam)
        world.set_arm_pose("home")
        renderer.rgb("wrist")
        world.reset("stow")
        parts["render"].append(time.perf_counter() - t1)
        oracle = OracleEstimator()
        oracle.bind(world, np.random.default_rng(seed))
        pickup = Pickup(world)
        t2 = time.perf_counter()
        pickup.attempt(oracle.estimate()[0])
        total = time.perf_counter() - t2
        physics = pickup.executor.log.physics_wall_s if pickup.executor else 0.0
        parts["physics"].append(physics)
        parts["control"].append(total - physics)
    renderer.close()
    return {k: statistics.median(v) for k, v in parts.items()}


def stepping_ratio(reps: int, seconds: float = 2.0) -> dict[str, float]:
    world = sim.build_scene(sim.load_scenario("nominal"), 3200)
    m, d = world.model, world.data
    pickup = Pickup(world)
    ours, bare = [], []
    n_steps = 0
    for _ in range(reps):
        world.reset("home")
        ex = Executor(pickup.arm)
        t = time.perf_counter()
        ex.hold(seconds)
        ours.append(time.perf_counter() - t)
        n_steps = ex.log.steps
        world.reset("home")
        d.ctrl[:] = m.key("home").ctrl
        t = time.perf_counter()
        for _ in range(n_steps):
            mujoco.mj_step(m, d)
        bare.append(time.perf_counter() - t)
    return {"steps": n_steps, "fetchbench_us_per_step": 1e6 * statistics.median(ours) / n_steps,
            "bare_us_per_step": 1e6 * statistics.median(bare) / n_steps,
            "ratio": statistics.median(ours) / statistics.median(bare)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--reps", type=int, default=7)
    parser.add_argument("--json")
    args = parser.parse_args()
    results: dict = {"machine": f"{os.cpu_count()} CPUs"}
    for workers in (1, 2):
        rate, ok = episodes_per_minute(args.episodes, workers)
        results[f"episodes_per_min_{workers}w"] = round(rate, 1)
        results[f"successes_{workers}w"] = f"{ok}/{args.episodes}"
    results["split_s"] = {k: round(v, 3) for k, v in time_split(args.episodes).items()}
    results["stepping"] = {k: round(v, 3) for k, v in stepping_ratio(args.reps).items()}
    s = results["split_s"]
    total = sum(s.values())
    print(f"episodes/min (oracle, nominal, {args.episodes} episodes): "
          f"1 worker {results['episodes_per_min_1w']}, 2 workers "
          f"{results['episodes_per_min_2w']} (successes {results['successes_1w']}, "
          f"{results['successes_2w']})")
    print("| part of an episode | median s | share |")
    print("|---|---:|---:|")
    for k, v in s.items():
        print(f"| {k} | {v:.3f} | {100 * v / total:.0f} % |")
    st = results["stepping"]
    print(f"stepping: fetchbench {st['fetchbench_us_per_step']} us/step, bare mj_step "
          f"{st['bare_us_per_step']} us/step, ratio {st['ratio']} ({st['steps']} steps)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
