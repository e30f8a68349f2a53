"""``fetchbench seeds``: prints the seed protocol (docs/seeds.md's ranges)."""

from __future__ import annotations

import argparse

from sim.seeds import table_markdown


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("seeds", help="the seed protocol: which seeds are for training, "
                       "tuning, tests, benchmarks and reported figures",
                       description="Prints the seed ranges of docs/seeds.md. Report seeds "
                       "give the README's figures; no tuning or design decision looks at "
                       "them, and dataset and training commands warn when given any.")
    p.set_defaults(func=_cmd_seeds)


def _cmd_seeds(args: argparse.Namespace) -> int:
    print(table_markdown())
    return 0
