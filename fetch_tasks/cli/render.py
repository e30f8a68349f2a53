"""``fetchbench render``: one scene's camera views, depth, segmentation and truth."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import sim
from fetch_tasks.cli._common import seed


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render", help="render the three camera views of a scene with depth, segmentation "
        "and truth.json",
        description="Builds one scene from a scenario and a seed and writes navcam_left.png, "
        "navcam_right.png, wrist.png (arm at its home pose), montage.png, the depth "
        "(*_depth.npy in metres, *_depth.png preview) and segmentation (*_seg.png, uint16 "
        "labels) of each camera, overlays of the truth (*_truth.png) and truth.json "
        "(format: docs/truth_format.md).")
    p.add_argument("--scenario", default="nominal",
                   help="shipped scenario name or path to a .yaml file (default: nominal)")
    p.add_argument("--seed", type=seed, default=0, help="scene seed (default: 0)")
    p.add_argument("--out", type=Path, default=Path("out/render"),
                   help="output folder (default: out/render)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier snapshot in --out (other files are never deleted)")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    from sim.snapshot import check_out_dir, write_snapshot

    scenario = sim.load_scenario(args.scenario)
    out = Path(args.out)
    check_out_dir(out, args.force)  # before the scene is built
    # The renderer first: without one (no EGL) the command stops before building anything.
    with sim.Renderer.for_scenario(scenario) as renderer:
        t0 = time.perf_counter()
        world = sim.build_scene(scenario, args.seed)
        t1 = time.perf_counter()
        renderer.bind(world)
        files = write_snapshot(world, renderer, out, force=args.force)
    t2 = time.perf_counter()
    print(f"scenario {scenario.name!r} seed {args.seed}: {len(world.tubes)} tube(s), "
          f"{len(world.rocks)} rocks; built in {t1 - t0:.1f} s, rendered in {t2 - t1:.1f} s")
    print(f"wrote {len(files)} files to {out}/ (montage.png shows the three views)")
    return 0
