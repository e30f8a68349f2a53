"""``fetchbench sweep``: success and pose error over a grid of scenario conditions.

Every combination of the ``--vary`` values is a cell, played on the same seeds with paired
scenes (:mod:`fetch_tasks.sweep`), on the runner of ``fetchbench run`` (its pool, its
streamed ``results.jsonl``, its fault handling, Ctrl-C and ``--resume``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

import sim
from fetch_tasks.cli._common import (
    MAX_EPISODES,
    add_backend_args,
    add_estimator_args,
    backend_options,
    default_workers,
    episode_count,
    estimator_config,
    explain_estimator,
    positive_int,
    seed,
)
from fetch_tasks.cli._plans import play, resumed
from fetch_tasks.cli.errors import CommandError
from sim.errors import FetchbenchError
from sim.seeds import REPORT_SEED

if TYPE_CHECKING:
    from fetch_tasks.records import Outcome


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="success and pose error over a grid of scenario conditions",
        description="Plays every combination of the --vary values (a cell) on the same "
        "seeds, with the same scenes in every cell (terrain, rocks, tube layout), so the "
        "cells differ only in the varied conditions. Writes DIR/sweep.json (the plan), "
        "DIR/results.jsonl (streamed), DIR/sweep_summary.json and DIR/sweep.md (success "
        "with intervals and pose errors per cell and per factor), then plots: "
        "DIR/sweep_KEY.png per factor and DIR/sweep_heatmap.png for two factors. "
        "Short keys: sun (sun.elevation_deg), dust, burial, occlusion (tubes.*), distance "
        "(tubes.region_x_m); any other dotted scenario key works "
        "(`fetchbench scenarios --show NAME` lists them). A value A:B is a range; a number "
        "for a range key fixes it.")
    p.add_argument("--scenario", default=None, metavar="NAME_OR_PATH",
                   help="the base scenario (default: nominal)")
    p.add_argument("--vary", action="append", metavar="KEY=V1,V2,...", default=None,
                   help="a factor and its levels (repeatable: the cells are every "
                   "combination), e.g. --vary sun=10,30,60 --vary dust=0,0.3,0.6")
    p.add_argument("--episodes", type=episode_count, default=None,
                   help="episodes per cell (default: 10)")
    p.add_argument("--seed", type=seed, default=None,
                   help=f"first seed (default: {REPORT_SEED}, the first report seed)")
    add_estimator_args(p)
    p.add_argument("--workers", type=positive_int, default=None,
                   help=f"worker processes (default: {default_workers()})")
    add_backend_args(p)
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: a new out/sweep-YYYYmmdd-HHMMSS)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the sweep in DIR (killed or interrupted) with its own plan")
    p.set_defaults(func=_cmd_sweep, explain=_explain)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from fetch_tasks.runner import sigterm_as_interrupt

    with sigterm_as_interrupt():
        return _sweep(args)


def _sweep(args: argparse.Namespace) -> int:
    from fetch_tasks.runner import prepare_out_dir
    from fetch_tasks.sweep import SWEEP_FILE, SweepPlan, parse_vary

    backend = backend_options(args)
    if args.resume is not None:
        given = [flag for flag, value in (
            ("--scenario", args.scenario), ("--vary", args.vary), ("--episodes", args.episodes),
            ("--seed", args.seed), ("--estimator", args.estimator), ("--out", args.out),
            ("--force", args.force)) if value not in (None, False)]
        with resumed(args.resume, SWEEP_FILE, SweepPlan.load, given, "sweep") as (plan, done):
            return _execute(args.resume, plan, args.workers or plan.workers, done, backend)
    if not args.vary:
        raise CommandError("give at least one --vary KEY=V1,V2,... (e.g. --vary "
                           "sun=10,30,60)")
    base = sim.load_scenario(args.scenario or "nominal")
    factors = tuple(parse_vary(v, base) for v in args.vary)
    estimator = estimator_config(args)
    plan = SweepPlan(base, factors, args.episodes or 10,
                     REPORT_SEED if args.seed is None else args.seed, estimator,
                     args.workers or default_workers())
    n = len(plan.cells()) * plan.episodes
    if plan.episodes > MAX_EPISODES:
        raise CommandError(f"at most {MAX_EPISODES:,} episodes per cell")
    out = args.out or Path("out") / time.strftime("sweep-%Y%m%d-%H%M%S")
    with prepare_out_dir(out, args.force):
        plan.save(out)
        print(f"sweep of {base.name}: {len(plan.cells())} cells x {plan.episodes} episodes = "
              f"{n} episodes, estimator {estimator.label()}")
        return _execute(out, plan, plan.workers, {}, backend)


def _execute(out: Path, plan, workers: int, finished: dict[int, Outcome], backend: dict
             ) -> int:
    from fetch_tasks.sweep import markdown, plot, write_summary

    return play(out, plan, workers=workers, finished=finished, backend=backend,
                command="sweep", summary_file="sweep.md",
                summarise=lambda rs: write_summary(plan, [rs[i] for i in sorted(rs)], out),
                report=markdown, plot=lambda summary: plot(summary, out))


def _explain(exc: FetchbenchError, args: argparse.Namespace) -> str | None:
    return explain_estimator(exc)
