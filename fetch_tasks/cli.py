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
    p.add_argument("--seed", type=_seed, default=0, help="scene seed (default: 0)")
    p.add_argument("--out", type=Path, default=Path("out/render"),
                   help="output folder (default: out/render)")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    import sim
    from sim.snapshot import write_snapshot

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


def _parse_noise(text: str) -> tuple[float, float]:
    try:
        pos, ax = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected POS_MM,AXIS_DEG such as 5,2 (got {text!r})") from None
    if pos < 0 or ax < 0:
        raise argparse.ArgumentTypeError(f"errors must be >= 0 (got {text!r})")
    return pos, ax


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer (got {text!r})") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer (got {text!r})")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a non-negative integer (got {text!r})") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer (got {text!r})")
    return value


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run pickup episodes over scenarios and report success rates",
        description="Runs episodes (reset a scenario with a seed, estimate, plan, execute the "
        "contact-driven pickup, judge) and writes DIR/results.jsonl (one line per episode, "
        "streamed), DIR/summary.json and DIR/summary.md, and prints the success table. "
        "Episode i of each scenario uses seed S+i.")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--scenario", action="append", metavar="NAME_OR_PATH",
                       help="scenario to run (repeatable)")
    which.add_argument("--suite", help="suite to run (default: default)")
    p.add_argument("--episodes", type=_positive_int, default=10,
                   help="episodes per scenario (default: 10)")
    p.add_argument("--seed", type=_seed, default=1000,
                   help="first seed (default: 1000, held out from training seeds)")
    p.add_argument("--estimator", choices=["oracle"], default="oracle",
                   help="pose estimator (default: oracle; the learned one comes with perception)")
    p.add_argument("--oracle-noise", type=_parse_noise, default=(0.0, 0.0),
                   metavar="POS_MM,AXIS_DEG",
                   help="oracle errors: centre moved POS_MM in a random horizontal direction, "
                   "axis turned AXIS_DEG (default: 0,0)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: a new out/run-YYYYmmdd-HHMMSS)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--workers", type=_positive_int, default=_default_workers(),
                   help=f"worker processes (default: {_default_workers()}, the CPU count up "
                   "to 4)")
    p.set_defaults(func=_cmd_run)


def _default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def _cmd_run(args: argparse.Namespace) -> int:
    import json

    import sim
    from fetch_tasks.episode import EstimatorConfig
    from fetch_tasks.runner import (
        EpisodeSpec,
        prepare_out_dir,
        run_episodes,
        summary_table,
        write_summary,
    )

    if args.scenario:
        scenarios = [sim.load_scenario(s) for s in args.scenario]
    else:
        scenarios = sim.load_suite(args.suite or "default")
    if args.out is None:
        args.out = Path("out") / time.strftime("run-%Y%m%d-%H%M%S")
    prepare_out_dir(args.out, args.force)
    cfg = EstimatorConfig(args.estimator, args.oracle_noise[0], args.oracle_noise[1])
    specs = [EpisodeSpec(sc, args.seed + i, cfg) for sc in scenarios for i in range(args.episodes)]
    meta = {"scenarios": [sc.name for sc in scenarios], "episodes": args.episodes,
            "first_seed": args.seed, "estimator": cfg.label(), "workers": args.workers,
            "description": f"{len(specs)} episodes, estimator {cfg.label()}, seeds "
                           f"{args.seed}..{args.seed + args.episodes - 1} per scenario."}
    (args.out / "config.json").write_text(json.dumps(meta, indent=1) + "\n")
    records = run_episodes(specs, args.out, workers=args.workers)
    summary = write_summary(args.out, records, meta)
    print(summary_table(summary))
    print(f"results: {args.out}/results.jsonl, summary: {args.out}/summary.json")
    return 0


def _add_tolerance(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tolerance", help="map pick success against oracle position and axis error",
        description="Sweeps the oracle's position error (across and along the tube) against "
        "its axis error on a grid, the same seeds in every cell, and writes "
        "DIR/tolerance.csv, DIR/attempts.jsonl and the heatmap DIR/tolerance.png.")
    p.add_argument("--scenario", default="nominal", help="scenario (default: nominal)")
    p.add_argument("--episodes", type=_positive_int, default=20,
                   help="episodes (seeds) per cell (default: 20)")
    p.add_argument("--seed", type=_seed, default=2000, help="first seed (default: 2000)")
    p.add_argument("--position-mm", default="0,5,10,15,20,25,30,40",
                   help="position errors, comma-separated (default: 0,5,10,15,20,25,30,40)")
    p.add_argument("--axis-deg", default="0,5,10,15,20,30,40",
                   help="axis errors, comma-separated (default: 0,5,10,15,20,30,40)")
    p.add_argument("--out", type=Path, default=Path("out/tolerance"),
                   help="output folder (default: out/tolerance)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--workers", type=_positive_int, default=1,
                   help="worker processes (default: 1)")
    p.set_defaults(func=_cmd_tolerance)


def _float_list(text: str, flag: str) -> tuple[float, ...]:
    import sim

    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise sim.FetchbenchError(f"{flag}: expected comma-separated numbers, got {text!r}") \
            from None
    if any(v < 0 for v in values) or len(set(values)) != len(values):
        raise sim.FetchbenchError(f"{flag}: values must be distinct and >= 0, got {text!r}")
    return values


def _cmd_tolerance(args: argparse.Namespace) -> int:
    import sim
    from fetch_tasks.runner import prepare_out_dir
    from fetch_tasks.tolerance import ToleranceGrid, sweep, write_outputs

    scenario = sim.load_scenario(args.scenario)
    grid = ToleranceGrid(_float_list(args.position_mm, "--position-mm"),
                         _float_list(args.axis_deg, "--axis-deg"))
    prepare_out_dir(args.out, args.force)
    seeds = list(range(args.seed, args.seed + args.episodes))
    rows = sweep(scenario, seeds, grid, workers=args.workers)
    meta = {"scenario": scenario.name, "seeds": [seeds[0], seeds[-1]],
            "position_mm": grid.position_mm, "axis_deg": grid.axis_deg,
            "title": f"{scenario.name}: pick success vs oracle error "
                     f"(seeds {seeds[0]}-{seeds[-1]})"}
    files = write_outputs(args.out, rows, grid, meta)
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fetchbench",
        description="Simulation-in-the-loop testbench for fetching Mars Sample Return sample "
        "tubes: a MuJoCo Mars scene, a rover with NavCam stereo and a wrist camera, and "
        "camera-based tube pose estimation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_run(sub)
    _add_render(sub)
    _add_tolerance(sub)
    _add_scenarios(sub)
    from fetch_tasks.cli_perception import add_all

    add_all(sub, _default_workers())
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
