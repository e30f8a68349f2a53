"""``fetchbench tolerance``: maps pick success against the oracle's position and axis error."""

from __future__ import annotations

import argparse
from pathlib import Path

import sim
from fetch_tasks.cli._common import positive_int, seed
from fetch_tasks.cli.errors import CommandError
from sim.seeds import REPORT_SEED


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tolerance", help="map pick success against oracle position and axis error",
        description="Sweeps the oracle's position error (across and along the tube) against "
        "its axis error on a grid, and its height error (the centre too high: up, too low: "
        "down) against --height-axis-deg, the same seeds in every cell, and writes "
        "DIR/tolerance.csv, DIR/attempts.jsonl and DIR/tolerance.png (a heat map per "
        "horizontal direction, success against height error for the z row).")
    p.add_argument("--scenario", default="nominal", help="scenario (default: nominal)")
    p.add_argument("--episodes", type=positive_int, default=20,
                   help="episodes (seeds) per cell (default: 20)")
    p.add_argument("--seed", type=seed, default=REPORT_SEED,
                   help=f"first seed (default: {REPORT_SEED}, the report seeds)")
    p.add_argument("--position-mm", default="0,5,10,15,20,25,30,40",
                   help="horizontal (across, along) position errors, comma-separated "
                   "(default: 0,5,10,15,20,25,30,40)")
    p.add_argument("--axis-deg", default="0,5,10,15,20,30,40",
                   help="axis errors swept against --position-mm, comma-separated "
                   "(default: 0,5,10,15,20,30,40)")
    p.add_argument("--directions", default="across,along,up,down",
                   help="error directions, comma-separated: across, along (the heat maps), "
                   "up, down (the z row) (default: across,along,up,down)")
    p.add_argument("--height-mm", default="0,2,5,10,15,20,30",
                   help="height errors of up and down, comma-separated "
                   "(default: 0,2,5,10,15,20,30)")
    p.add_argument("--height-axis-deg", default="0",
                   help="axis errors swept against the height errors (default: 0)")
    p.add_argument("--out", type=Path, default=Path("out/tolerance"),
                   help="output folder (default: out/tolerance)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--workers", type=positive_int, default=1,
                   help="worker processes (default: 1)")
    p.set_defaults(func=_cmd_tolerance)


def _float_list(text: str, flag: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise CommandError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
    if any(v < 0 for v in values) or len(set(values)) != len(values):
        raise CommandError(f"{flag}: values must be distinct and >= 0, got {text!r}")
    return values


def _direction_list(text: str) -> tuple[str, ...]:
    from fetch_tasks.tolerance import DIRECTIONS

    names = tuple(d.strip() for d in text.split(","))
    unknown = [d for d in names if d not in DIRECTIONS]
    if unknown:
        raise CommandError(f"--directions: unknown direction {unknown[0]!r}; allowed: "
                           f"{', '.join(DIRECTIONS)}")
    if len(set(names)) != len(names):
        raise CommandError(f"--directions: each direction at most once, got {text!r}")
    return names


def _cmd_tolerance(args: argparse.Namespace) -> int:
    from fetch_tasks.runner import prepare_out_dir
    from fetch_tasks.tolerance import ToleranceGrid, sweep, write_outputs

    scenario = sim.load_scenario(args.scenario)
    grid = ToleranceGrid(_float_list(args.position_mm, "--position-mm"),
                         _float_list(args.axis_deg, "--axis-deg"),
                         _direction_list(args.directions),
                         _float_list(args.height_mm, "--height-mm"),
                         _float_list(args.height_axis_deg, "--height-axis-deg"))
    with prepare_out_dir(args.out, args.force):  # the folder's lock
        seeds = list(range(args.seed, args.seed + args.episodes))
        rows = sweep(scenario, seeds, grid, workers=args.workers)
        meta = {"scenario": scenario.name, "seeds": [seeds[0], seeds[-1]],
                "directions": grid.directions,
                "position_mm": grid.position_mm, "axis_deg": grid.axis_deg,
                "height_mm": grid.height_mm, "height_axis_deg": grid.height_axis_deg,
                "title": f"{scenario.name}: pick success vs oracle error "
                         f"(seeds {seeds[0]}-{seeds[-1]})"}
        files = write_outputs(args.out, rows, grid, meta)
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0
