"""``fetchbench compare RUN_DIR...``: a leaderboard of finished runs on their shared seeds.

Success per scenario with intervals, paired differences with the exact McNemar test,
pose errors per stage and time per estimate (:mod:`fetch_tasks.compare`), printed as
markdown and written to ``--out``: ``compare.md``, ``compare.json`` and ``compare.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare", help="a leaderboard of finished runs on the seeds they share",
        description="Compares finished `fetchbench run` folders (e.g. oracle, learned and a "
        "plug-in on the same --seed and --episodes) on the episodes (scenario, seed) they "
        "all played: success per scenario with 95 % intervals, paired differences with "
        "the exact McNemar test, pose errors per stage and time per estimate. Prints the "
        "tables and writes DIR/compare.md, DIR/compare.json and DIR/compare.png.")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR",
                   help="folders of finished runs (each holds results.jsonl)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: a new out/compare-YYYYmmdd-HHMMSS)")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args: argparse.Namespace) -> int:
    from fetch_tasks.compare import leaderboard, load_runs, markdown, plot, write

    runs = load_runs(args.runs)
    board = leaderboard(runs)
    print(markdown(board))
    out = args.out or Path("out") / time.strftime("compare-%Y%m%d-%H%M%S")
    written = write(board, runs, out)
    try:  # optional: the tables are written
        plot(board, runs, out / "compare.png")
        written.append(out / "compare.png")
    except Exception as exc:  # a plot must not lose the tables
        print(f"fetchbench compare: warning: could not draw compare.png ({type(exc).__name__}: "
              f"{exc}); the tables are in {out}", file=sys.stderr)
    print(f"written: {', '.join(str(p) for p in written)}")
    return 0
