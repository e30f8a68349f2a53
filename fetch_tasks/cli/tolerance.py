"""``fetchbench tolerance``: maps pick success against the oracle's position and axis error."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import sim
from fetch_tasks.cli._common import (
    add_backend_args,
    backend_options,
    default_workers,
    positive_int,
    seed,
)
from fetch_tasks.cli._plans import play, resumed
from fetch_tasks.cli.errors import CommandError
from fetch_tasks.tolerance import ToleranceGrid
from sim.seeds import REPORT_SEED

if TYPE_CHECKING:
    from fetch_tasks.records import Outcome

_GRID = ToleranceGrid()  # the defaults the help names


def _listed(values) -> str:
    return ",".join(v if isinstance(v, str) else f"{v:g}" for v in values)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tolerance", help="map pick success against oracle position and axis error",
        description="Sweeps the oracle's position error (across and along the tube) against "
        "its axis error on a grid, and its height error (the centre too high: up, too low: "
        "down) against --height-axis-deg, the same seeds in every cell, and writes "
        "DIR/tolerance.json (the plan), DIR/results.jsonl (every attempt's record, "
        "streamed), DIR/tolerance.csv (the cells, with 95 % intervals), DIR/attempts.jsonl "
        "and DIR/tolerance.png (a heat map per horizontal direction, success against "
        "height error for the z row). The attempts run on the runner of `fetchbench run`: "
        "its worker pool or Ray, an attempt that raises kept as an error record, Ctrl-C "
        "and --resume.")
    p.add_argument("--scenario", default=None, help="scenario (default: nominal)")
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="episodes (seeds) per cell (default: 20)")
    p.add_argument("--seed", type=seed, default=None,
                   help=f"first seed (default: {REPORT_SEED}, the report seeds)")
    p.add_argument("--position-mm", default=None,
                   help="horizontal (across, along) position errors, comma-separated "
                   f"(default: {_listed(_GRID.position_mm)})")
    p.add_argument("--axis-deg", default=None,
                   help="axis errors swept against --position-mm, comma-separated "
                   f"(default: {_listed(_GRID.axis_deg)})")
    p.add_argument("--directions", default=None,
                   help="error directions, comma-separated: across, along (the heat maps), "
                   f"up, down (the z row) (default: {_listed(_GRID.directions)})")
    p.add_argument("--height-mm", default=None,
                   help="height errors of up and down, comma-separated "
                   f"(default: {_listed(_GRID.height_mm)})")
    p.add_argument("--height-axis-deg", default=None,
                   help="axis errors swept against the height errors "
                   f"(default: {_listed(_GRID.height_axis_deg)})")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: out/tolerance)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--workers", type=positive_int, default=None,
                   help=f"worker processes (default: {default_workers()})")
    add_backend_args(p)
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the map in DIR (killed or interrupted) with its own plan")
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
    from fetch_tasks.runner import sigterm_as_interrupt

    with sigterm_as_interrupt():
        return _tolerance(args)


_GRID_FLAGS = (("position_mm", "--position-mm"), ("axis_deg", "--axis-deg"),
               ("directions", "--directions"), ("height_mm", "--height-mm"),
               ("height_axis_deg", "--height-axis-deg"))


def _tolerance(args: argparse.Namespace) -> int:
    from fetch_tasks.runner import prepare_out_dir
    from fetch_tasks.tolerance import PLAN_FILE, ToleranceGrid, TolerancePlan

    backend = backend_options(args)
    grid_given = [flag for key, flag in _GRID_FLAGS if getattr(args, key) is not None]
    if args.resume is not None:
        given = [flag for flag, value in (
            ("--scenario", args.scenario), ("--episodes", args.episodes),
            ("--seed", args.seed), ("--out", args.out), ("--force", args.force))
            if value not in (None, False)] + grid_given
        with resumed(args.resume, PLAN_FILE, TolerancePlan.load, given,
                     "tolerance") as (plan, done):
            return _execute(args.resume, plan, args.workers or plan.workers, done, backend)
    parse = {"directions": lambda text, flag: _direction_list(text)}
    grid = ToleranceGrid(**{  # a grid option not given keeps ToleranceGrid's default
        key: parse.get(key, _float_list)(getattr(args, key), flag)
        for key, flag in _GRID_FLAGS if getattr(args, key) is not None})
    plan = TolerancePlan(sim.load_scenario(args.scenario or "nominal"), grid,
                         args.episodes or 20, REPORT_SEED if args.seed is None else args.seed,
                         args.workers or default_workers())
    out = args.out or Path("out/tolerance")
    with prepare_out_dir(out, args.force):  # the folder's lock
        plan.save(out)
        n = len(plan.attempts())
        print(f"tolerance map of {plan.scenario.name}: {n // plan.episodes} cells x "
              f"{plan.episodes} seeds = {n} attempts")
        return _execute(out, plan, plan.workers, {}, backend)


def _execute(out: Path, plan, workers: int, finished: dict[int, Outcome], backend: dict
             ) -> int:
    from fetch_tasks.tolerance import plot, plot_title, write_tables

    def summarise(records: dict[int, Outcome]) -> list[dict]:
        return write_tables(out, plan, records)

    def report(table: list[dict]) -> str:
        errors = sum(c["errors"] for c in table)
        lines = [f"{len(table)} cells written to {out}/tolerance.csv"]
        if errors:
            lines.append(f"warning: {errors} attempts raised (failure 'error' in "
                         f"{out}/results.jsonl, left out of the rates)")
        return "\n".join(lines)

    def draw(table: list[dict]) -> list[Path]:
        path = out / "tolerance.png"
        plot(table, plan.grid, path, title=plot_title(plan))
        return [path]

    return play(out, plan, workers=workers, finished=finished, backend=backend,
                command="tolerance", summary_file="tolerance.csv", summarise=summarise,
                report=report, plot=draw)
