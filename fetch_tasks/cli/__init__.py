"""The ``fetchbench`` command line: parses arguments and calls library code.

One module per command: :mod:`.run`, :mod:`.compare`, :mod:`.estimators`,
:mod:`.sweep`, :mod:`.render`, :mod:`.tolerance`, :mod:`.scenarios`, :mod:`.seeds`, :mod:`.dataset`,
:mod:`.train` and :mod:`.eval`,
each with ``add_parser(sub)``; :mod:`._common` holds the argument types they share
and :mod:`.errors` the way failures are reported.

Every sub-command has ``--help``. Expected failures (bad scenario, busy output folder,
no renderer) print one line and exit with status 2: the library's errors carry fields,
and :func:`.errors.explain` says them in the command's flags. Anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from fetch_tasks.cli import (
    compare,
    dataset,
    estimators,
    eval,
    render,
    run,
    scenarios,
    seeds,
    sweep,
    tolerance,
    train,
)
from fetch_tasks.cli.errors import explain
from sim.errors import FetchbenchError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fetchbench",
        description="Simulation-in-the-loop testbench for fetching Mars Sample Return sample "
        "tubes: a MuJoCo Mars scene, a rover with NavCam stereo and a wrist camera, and "
        "camera-based tube pose estimation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for command in (run, sweep, compare, estimators, render, tolerance, scenarios, seeds,
                    dataset, train, eval):
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except FetchbenchError as exc:
        print(f"fetchbench {args.command}: error: {explain(exc, args)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM where a command turns it into one
        signum = getattr(exc, "signum", signal.SIGINT)
        how = "interrupted" if signum == signal.SIGINT else \
            f"terminated ({signal.Signals(signum).name})"
        print(f"fetchbench {args.command}: {how}", file=sys.stderr)
        return 128 + signum
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
