"""Scene-build benchmark: seconds per ``sim.build_scene`` per scenario, against a baseline.

Usage:
    python bench/bench_build.py [--scenarios nominal,dusty] [--seeds 10] [--seed 300000]
                                [--baseline PATH] [--check] [--render] [--profile 25]
                                [--json out/bench_build.json]

Each build runs in a worker process (one per code tree, so imports and the first
build's warm-up happen once) that answers one build at a time. With
``--baseline PATH`` (another checkout of this repository, e.g. a ``git worktree``
of an older commit) a second worker imports ``sim`` from there, and the two
alternate build by build (which one goes first alternates too), so machine noise
hits both alike; medians and 90th percentiles of the wall time are reported, with
the process CPU time beside them (steadier on a loaded machine).

"drawn" adds what the first draw of the world costs (``World.ensure_textures``: the
ground textures, made on first use since 2026-12-23; zero for an older tree, whose
build made them). ``--check`` compares what each build produced, byte for byte (SHA-256 of the
terrain heights, every texture image, the compiled model as ``mj_saveModel``
writes it and the ``stow`` keyframe's state); ``--render`` adds an RGB render of
``navcam_left``. ``--profile N`` prints the top N functions by own time of a
cProfile (process CPU time) over one build per scenario, in this process: run it
with ``PYTHONPATH`` set to another tree to profile that one.
Seeds: the bench range (300,000+, docs/seeds.md).
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import json
import os
import platform
import pstats
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast")


def _digest(array) -> str:
    import numpy as np

    a = np.ascontiguousarray(array)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()[:16]


def fingerprint(world, render: bool) -> dict[str, str]:
    """SHA-256 prefixes of everything a build produces that a figure could depend on."""
    import mujoco
    import numpy as np

    buf = np.empty(mujoco.mj_sizeModel(world.model), np.uint8)
    mujoco.mj_saveModel(world.model, None, buf)
    out = {"heights": _digest(world.terrain.heights_m), "model": _digest(buf),
           "qpos": _digest(world.data.qpos), "xpos": _digest(world.data.xpos)}
    for k, patch in enumerate(world.terrain.textures):
        out[f"texture_{k}"] = _digest(patch.image)
    if render:
        import sim

        with sim.Renderer(world) as renderer:
            out["navcam_left_rgb"] = _digest(renderer.rgb("navcam_left"))
    return out


def _worker() -> None:
    """Answers ``scenario seed check render`` lines on stdin with one JSON line each."""
    import sim

    scenarios: dict = {}
    for line in sys.stdin:
        name, seed, check, render = line.split()
        if name not in scenarios:
            scenarios[name] = sim.load_scenario(name)
        c0, t0 = time.process_time(), time.perf_counter()
        world = sim.build_scene(scenarios[name], int(seed))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        # A world whose ground textures are made when it is first drawn (2026-12-23):
        # what drawing it adds, so that a drawn build compares with an eager one.
        t1 = time.perf_counter()
        getattr(world, "ensure_textures", lambda: None)()
        reply = {"wall_s": wall, "cpu_s": cpu, "textures_s": time.perf_counter() - t1}
        if check == "1":
            reply["fingerprint"] = fingerprint(world, render == "1")
        del world
        print(json.dumps(reply), flush=True)


class _Worker:
    def __init__(self, tree: Path) -> None:
        env = {**os.environ, "PYTHONPATH": str(tree)}
        self.tree = tree
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker"], cwd=tree, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def build(self, scenario: str, seed: int, check: bool, render: bool) -> dict:
        self.proc.stdin.write(f"{scenario} {seed} {int(check)} {int(render)}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the worker on {self.tree} died (scenario {scenario}, seed {seed})")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _p90(xs: list[float]) -> float:
    return statistics.quantiles(xs, n=10, method="inclusive")[-1] if len(xs) > 1 else xs[0]


def bench(scenarios: list[str], first_seed: int, n_seeds: int, baseline: Path | None,
          check: bool, render: bool) -> dict:
    trees = {"current": ROOT, **({"baseline": baseline} if baseline else {})}
    workers = {name: _Worker(tree) for name, tree in trees.items()}
    try:
        for w in workers.values():  # imports, the rover model, first-call caches
            w.build(scenarios[0], first_seed, False, False)
        samples = {name: {s: {"wall_s": [], "cpu_s": [], "drawn_s": []} for s in scenarios}
                   for name in trees}
        mismatches = []
        order = list(workers)
        for i, seed in enumerate(range(first_seed, first_seed + n_seeds)):
            for scenario in scenarios:
                replies = {}
                for name in (order if i % 2 == 0 else order[::-1]):
                    replies[name] = workers[name].build(scenario, seed, check, render)
                for name, r in replies.items():
                    samples[name][scenario]["wall_s"].append(r["wall_s"])
                    samples[name][scenario]["cpu_s"].append(r["cpu_s"])
                    samples[name][scenario]["drawn_s"].append(r["wall_s"] + r["textures_s"])
                if check and baseline:
                    a, b = replies["baseline"]["fingerprint"], replies["current"]["fingerprint"]
                    diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
                    if diff:
                        mismatches.append({"scenario": scenario, "seed": seed, "differ": diff})
    finally:
        for w in workers.values():
            w.close()
    results: dict = {"first_seed": first_seed, "seeds": n_seeds,
                     "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
                     "trees": {k: str(v) for k, v in trees.items()}, "scenarios": {}}
    for scenario in scenarios:
        row = {}
        for name in trees:
            s = samples[name][scenario]
            row[name] = {"median_s": round(statistics.median(s["wall_s"]), 3),
                         "p90_s": round(_p90(s["wall_s"]), 3),
                         "cpu_median_s": round(statistics.median(s["cpu_s"]), 3),
                         "drawn_median_s": round(statistics.median(s["drawn_s"]), 3)}
        results["scenarios"][scenario] = row
    if check and baseline:
        compared = ["heights", "texture_*", "model", "qpos", "xpos"] + (
            ["navcam_left_rgb"] if render else [])
        results["identity"] = {"compared": compared, "builds": n_seeds * len(scenarios),
                               "mismatches": mismatches}
    return results


def profile(scenarios: list[str], seed: int, top: int) -> str:
    """Top ``top`` functions by own CPU time over one build per scenario (after a warm-up)."""
    import sim

    loaded = [sim.load_scenario(s) for s in scenarios]
    sim.build_scene(loaded[0], seed)
    # Process CPU time, not wall time: on a shared machine the wall clock mostly
    # measures the other jobs.
    prof = cProfile.Profile(time.process_time)
    for scenario in loaded:
        prof.enable()
        sim.build_scene(scenario, seed)
        prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.strip_dirs().sort_stats("tottime").print_stats(top)
    return out.getvalue()


def to_markdown(r: dict) -> str:
    names = sorted(r["trees"], key=lambda n: n != "baseline")  # before, then after
    head = " | ".join(f"{n} median s | {n} p90 s | {n} CPU s | {n} drawn s" for n in names)
    lines = [f"Seeds {r['first_seed']}..{r['first_seed'] + r['seeds'] - 1} per scenario; "
             f"{r['machine']}; wall-clock medians and 90th percentiles, process CPU medians.",
             "", f"| scenario | {head} |" + (" speed-up | CPU speed-up |" if len(names) == 2
                                              else ""),
             "|---|" + "---:|" * (4 * len(names) + 2 * (len(names) == 2))]
    for scenario, row in r["scenarios"].items():
        cells = " | ".join(f"{row[n]['median_s']} | {row[n]['p90_s']} | {row[n]['cpu_median_s']}"
                           f" | {row[n]['drawn_median_s']}" for n in names)
        ratio = (f" {row['baseline']['median_s'] / row['current']['median_s']:.2f}x |"
                 f" {row['baseline']['cpu_median_s'] / row['current']['cpu_median_s']:.2f}x |"
                 if len(names) == 2 else "")
        lines.append(f"| {scenario} | {cells} |{ratio}")
    if "identity" in r:
        ident = r["identity"]
        lines += ["", f"Identity ({', '.join(ident['compared'])}) over {ident['builds']} builds: "
                  + ("all byte-identical." if not ident["mismatches"]
                     else f"{len(ident['mismatches'])} differ: {ident['mismatches']}")]
    return "\n".join(lines)


def main() -> None:
    from sim.seeds import BENCH_SEED

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--seeds", type=int, default=10, help="seeds per scenario (default 10)")
    ap.add_argument("--seed", type=int, default=BENCH_SEED, help="first seed (default 300000)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout of this repository to time in alternation")
    ap.add_argument("--check", action="store_true",
                    help="compare the builds' fingerprints with the baseline's")
    ap.add_argument("--render", action="store_true",
                    help="with --check: also compare an RGB render of navcam_left")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="print cProfile's top N functions by own time instead")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        _worker()
        return
    scenarios = args.scenarios.split(",")
    if args.profile:
        print(profile(scenarios, args.seed, args.profile))
        return
    results = bench(scenarios, args.seed, args.seeds, args.baseline, args.check, args.render)
    print(to_markdown(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    if results.get("identity", {}).get("mismatches"):
        sys.exit(1)


if __name__ == "__main__":
    main()
