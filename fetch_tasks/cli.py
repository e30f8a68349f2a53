"""The ``fetchbench`` command line: parses arguments and calls library code.

Every sub-command has ``--help``. Expected failures (bad scenario, busy
output folder, no renderer) print one paragraph and exit with status 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _add_render(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    p.add_argument("--out", type=Path, default=Path("out/render"),
                   help="output folder (default: out/render)")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    import sim
    from sim.snapshot import write_snapshot

    if args.seed < 0:
        raise sim.FetchbenchError(f"--seed must be a non-negative integer, got {args.seed}")
    scenario = sim.load_scenario(args.scenario)
    out = Path(args.out)
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise sim.FetchbenchError(f"{out} is not empty; choose another --out or pass --force "
                                  "to overwrite it")
    t0 = time.perf_counter()
    world = sim.build_scene(scenario, args.seed)
    t1 = time.perf_counter()
    nav = world.camera_sizes["navcam_left"]
    with sim.Renderer(world, max_width=max(nav[0], world.camera_sizes["wrist"][0]),
                      max_height=max(nav[1], world.camera_sizes["wrist"][1])) as renderer:
        files = write_snapshot(world, renderer, out, force=args.force)
    t2 = time.perf_counter()
    print(f"scenario {scenario.name!r} seed {args.seed}: {len(world.tubes)} tube(s), "
          f"{len(world.rocks)} rocks; built in {t1 - t0:.1f} s, rendered in {t2 - t1:.1f} s")
    print(f"wrote {len(files)} files to {out}/ (montage.png shows the three views)")
    return 0


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios and suites, or show one",
                       description="Lists shipped scenarios and suites. With --show NAME, "
                       "prints the scenario with every default filled in (as YAML).")
    p.add_argument("--show", metavar="NAME_OR_PATH", help="print one scenario in full")
    p.set_defaults(func=_cmd_scenarios)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    import yaml

    import sim
    from sim.scenario import load_suite

    if args.show:
        scenario = sim.load_scenario(args.show)
        data = scenario.model_dump(mode="json", exclude={"source"})
        print(f"# {scenario.source}")
        print(yaml.safe_dump(data, sort_keys=False, default_flow_style=None), end="")
        return 0
    print("scenarios:")
    for name in sim.available_scenarios():
        print(f"  {name:12s} {sim.load_scenario(name).description}")
    print("suites:")
    for name in sim.available_suites():
        print(f"  {name:12s} {', '.join(s.name for s in load_suite(name))}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fetchbench",
        description="Simulation-in-the-loop testbench for fetching Mars Sample Return sample "
        "tubes: a MuJoCo Mars scene, a rover with NavCam stereo and a wrist camera, and "
        "camera-based tube pose estimation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_render(sub)
    _add_scenarios(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from sim.errors import FetchbenchError

    try:
        return int(args.func(args) or 0)
    except FetchbenchError as exc:
        print(f"fetchbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fetchbench {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
