"""The learned episode against its floor (issue 17): what the episode costs over the
work it cannot avoid.

Usage:
    python bench/bench_floor.py [--episodes 2] [--seed 300000] [--scenarios ...]
                                [--reps 3] [--json out/bench_floor.json]

For each learned episode (shipped weights, one process, one episode at a time), the
episode is played through ``run_episode`` with counters on the three things a floor is
made of:

- every image it renders (``sim.render.Renderer.rgb`` / ``depth`` / ``segmentation``:
  camera, kind, size);
- its simulated time (the steps of every ``mujoco.mj_step`` call, the build's settling
  included);
- the networks' forward passes (the detector's and the U-Net's input shapes).

The floor is then measured in the same process, on a fresh build of the same scene:
bare ``mujoco.Renderer`` renders of exactly those frames (camera, kind and size; the
scene as built, so the wrist camera's view is the stow pose's), bare ``mj_step`` for the
same number of steps from the built state (the arm holding still), and forward passes of
the same input shapes through the same networks (``torch.inference_mode``, the process's
threads): the median of ``--reps`` repetitions of each, or the episode's own time for that
work where it was less (its renderer reuses its buffers; its steps may meet fewer
contacts). Outside the floor, the bench names the regolith textures (made when first
drawn), the perceived ground's stereo matcher (SGBM) and the scoring against truth. The
ratio is the episode's wall time over the floor's, with and without the scene build (which
the floor does not contain).
Seeds: the bench range (300,000+, docs/seeds.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.seeds import BENCH_SEED  # noqa: E402

SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast")


class Tally:
    """What one episode rendered, stepped and ran through the networks, and the time the
    counted calls took inside the episode."""

    def __init__(self) -> None:
        self.frames: Counter = Counter()  # (camera, kind) -> count
        self.render_s = 0.0
        self.steps = 0
        self.step_s = 0.0
        self.forwards: Counter = Counter()  # (network, input shape) -> count
        self.forward_s = 0.0
        self.textures_s = 0.0  # outside the floor: the regolith textures, made when first drawn
        self.sgbm_s = 0.0  # outside the floor: the stereo matcher of the perceived ground


@contextmanager
def counting(tally: Tally):
    """Wraps the renderer's methods, ``mujoco.mj_step`` and the networks' ``forward``."""
    from perception.detector.model import TinyYolo
    from perception.keypoints.unet import KeypointUNet
    from sim.render import Renderer

    saved = []

    def wrap(owner, name, record):
        orig = getattr(owner, name)
        saved.append((owner, name, orig))

        def wrapped(*args, **kwargs):
            t = time.perf_counter()
            try:
                return orig(*args, **kwargs)
            finally:
                record(time.perf_counter() - t, args, kwargs)
        setattr(owner, name, wrapped)

    def frame(kind):
        def record(dt, args, kwargs):
            seg = kind == "segmentation" and kwargs.get("tubes_only", False)
            tally.frames[(args[1], "segmentation_tubes" if seg else kind)] += 1
            tally.render_s += dt
        return record

    for kind in ("rgb", "depth", "segmentation"):
        wrap(Renderer, kind, frame(kind))

    def step(dt, args, kwargs):
        tally.steps += int(args[2]) if len(args) > 2 else int(kwargs.get("nstep", 1))
        tally.step_s += dt
    wrap(mujoco, "mj_step", step)

    def net(label):
        def record(dt, args, kwargs):
            tally.forwards[(label, tuple(args[1].shape))] += 1
            tally.forward_s += dt
        return record
    wrap(TinyYolo, "forward", net("detector"))
    wrap(KeypointUNet, "forward", net("keypoints"))

    def add(attr):
        def record(dt, args, kwargs):
            setattr(tally, attr, getattr(tally, attr) + dt)
        return record
    import perception.ground
    from sim.scene import World
    wrap(World, "ensure_textures", add("textures_s"))
    wrap(perception.ground, "_match", add("sgbm_s"))
    try:
        yield tally
    finally:
        for owner, name, orig in reversed(saved):
            setattr(owner, name, orig)


def _median_time(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def floor(scenario, seed: int, tally: Tally, nets: dict, reps: int) -> dict:
    """The bare cost of the tally's work on a fresh build of the same scene (seconds)."""
    import torch

    import sim
    from sim.scene import TUBE_VISUAL_GROUP

    world = sim.build_scene(scenario, seed)
    world.ensure_textures()
    model = world.model
    sizes = world.camera_sizes
    renderers: dict = {}
    render_s = 0.0
    for (camera, kind), n in tally.frames.items():
        w, h = sizes[camera]
        r = renderers.get((w, h))
        if r is None:
            r = renderers[(w, h)] = mujoco.Renderer(model, height=h, width=w)
        opt = mujoco.MjvOption()
        opt.sitegroup[:] = 0
        if kind == "segmentation_tubes":
            opt.geomgroup[:] = 0
            opt.geomgroup[TUBE_VISUAL_GROUP] = 1

        def one(r=r, camera=camera, kind=kind, opt=opt):
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
            if kind == "depth":
                r.enable_depth_rendering()
            elif kind.startswith("segmentation"):
                r.enable_segmentation_rendering()
            r.update_scene(world.data, camera=camera, scene_option=opt)
            r.render()
        one()  # warm-up: the first draw of a size allocates
        render_s += n * _median_time(one, reps)
    for r in renderers.values():
        r.close()
    data = mujoco.MjData(model)
    mujoco.mj_copyData(data, model, world.data)

    def steps():
        mujoco.mj_step(model, data, tally.steps)
    step_s = _median_time(steps, max(1, reps // 2))
    forward_s = 0.0
    with torch.inference_mode():
        for (label, shape), n in tally.forwards.items():
            x = torch.rand(shape)
            nets[label](x)
            forward_s += n * _median_time(lambda x=x, label=label: nets[label](x), reps)
    # The least the same work costs: the bare call, or the episode's own where that was
    # cheaper (the episode's renderer reuses its buffers; its steps had fewer contacts).
    render_s = min(render_s, tally.render_s)
    step_s = min(step_s, tally.step_s)
    forward_s = min(forward_s, tally.forward_s)
    return {"render_s": render_s, "step_s": step_s, "forward_s": forward_s,
            "total_s": render_s + step_s + forward_s}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=2, help="per scenario (default 2)")
    ap.add_argument("--seed", type=int, default=BENCH_SEED)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import sim
    from fetch_tasks.episode import EstimatorConfig, run_episode
    from fetch_tasks.resources import EpisodeResources

    config = EstimatorConfig("learned")
    nets = _networks()
    rows = []
    with EpisodeResources() as res:
        first = True
        for name in a.scenarios.split(","):
            scenario = sim.load_scenario(name)
            for i in range(a.episodes):
                seed = a.seed + i
                if first:  # warm-up: the renderer's context, the weights, torch's first calls
                    run_episode(scenario, seed, config, resources=res)
                    first = False
                tally = Tally()
                with counting(tally):
                    t = time.perf_counter()
                    out = run_episode(scenario, seed, config, resources=res)
                    wall = time.perf_counter() - t
                f = floor(scenario, seed, tally, nets, a.reps)
                build = float(out.timings.get("build_s", 0.0)) if out.timings else 0.0
                row = {"scenario": name, "seed": seed, "success": bool(out.success),
                       "episode_s": round(wall, 3), "build_s": round(build, 3),
                       "frames": {f"{c}/{k}": n for (c, k), n in sorted(tally.frames.items())},
                       "steps": tally.steps,
                       "forwards": {f"{lab} {list(s)}": n
                                    for (lab, s), n in sorted(tally.forwards.items())},
                       "in_episode": {"render_s": round(tally.render_s, 3),
                                      "step_s": round(tally.step_s, 3),
                                      "forward_s": round(tally.forward_s, 3),
                                      "textures_s": round(tally.textures_s, 3),
                                      "sgbm_s": round(tally.sgbm_s, 3),
                                      "scoring_s": round(float(
                                          out.timings.get("scoring_s", 0.0)), 3)},
                       "floor": {k: round(v, 3) for k, v in f.items()},
                       "ratio": round(wall / f["total_s"], 2),
                       "ratio_without_build": round((wall - build) / f["total_s"], 2)}
                rows.append(row)
                print(f"{name} {seed}: episode {wall:.2f} s (build {build:.2f}), floor "
                      f"{f['total_s']:.2f} s (renders {f['render_s']:.2f}, steps "
                      f"{f['step_s']:.2f}, networks {f['forward_s']:.2f}): "
                      f"{row['ratio']:.2f}x, {row['ratio_without_build']:.2f}x without the build",
                      flush=True)

    def med(key, sub=None):
        return round(statistics.median(r[key] if sub is None else r[key][sub] for r in rows), 3)
    summary = {
        "episodes": len(rows), "successes": sum(r["success"] for r in rows),
        "episode_s": med("episode_s"), "build_s": med("build_s"),
        "floor_s": med("floor", "total_s"), "floor_render_s": med("floor", "render_s"),
        "floor_step_s": med("floor", "step_s"), "floor_forward_s": med("floor", "forward_s"),
        "in_episode_render_s": med("in_episode", "render_s"),
        "in_episode_step_s": med("in_episode", "step_s"),
        "in_episode_forward_s": med("in_episode", "forward_s"),
        "in_episode_textures_s": med("in_episode", "textures_s"),
        "in_episode_sgbm_s": med("in_episode", "sgbm_s"),
        "in_episode_scoring_s": med("in_episode", "scoring_s"),
        "ratio": med("ratio"), "ratio_p90": round(float(np.percentile(
            [r["ratio"] for r in rows], 90)), 2),
        "ratio_without_build": med("ratio_without_build"),
        "frames_per_episode": statistics.median(sum(r["frames"].values()) for r in rows),
        "steps_per_episode": statistics.median(r["steps"] for r in rows)}
    print(json.dumps(summary, indent=1))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"machine": platform.processor() or platform.machine(),
                                      "cpus": os.cpu_count(), "summary": summary,
                                      "episodes": rows}, indent=1) + "\n")
    return 0


def _networks() -> dict:
    """The detector's and the U-Net's torch modules, of the shipped weights the episodes run."""
    from perception.defaults import DETECTOR_WEIGHTS, KEYPOINT_WEIGHTS
    from perception.detector.model import TubeDetector
    from perception.keypoints.model import KeypointModel

    return {"detector": TubeDetector.load(DETECTOR_WEIGHTS).net,
            "keypoints": KeypointModel.load(KEYPOINT_WEIGHTS).net}

if __name__ == "__main__":
    sys.exit(main())
