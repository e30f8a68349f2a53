"""What the ``fetchbench`` commands share: argument types, defaults and small helpers.

Argument types raise :class:`argparse.ArgumentTypeError`, which argparse prints as a
usage error (exit 2) naming the flag.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys

from sim.seeds import report_seed_warning

MAX_EPISODES = 10_000
"""The most episodes per scenario one ``fetchbench run`` plans (its episodes are planned
up front); a larger study is several runs with other ``--seed`` values."""

DEFAULT_TRAIN_SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast")


def default_workers() -> int:
    """Worker processes when none are asked for: the CPU count up to 4."""
    return max(1, min(4, os.cpu_count() or 1))


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer (got {text!r})") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer (got {text!r})")
    return value


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a non-negative integer (got {text!r})") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer (got {text!r})")
    return value


def episode_count(text: str) -> int:
    value = positive_int(text)
    if value > MAX_EPISODES:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_EPISODES:,} episodes per scenario (got {text}); split a larger "
            "study into runs with other --seed values")
    return value


def oracle_noise(text: str) -> tuple[float, float]:
    """``POS_MM,AXIS_DEG`` of ``--oracle-noise``."""
    try:
        pos, ax = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected POS_MM,AXIS_DEG such as 5,2 (got {text!r})") from None
    if not (math.isfinite(pos) and math.isfinite(ax)):
        raise argparse.ArgumentTypeError(f"errors must be finite numbers (got {text!r})")
    if pos < 0 or ax < 0:
        raise argparse.ArgumentTypeError(f"errors must be >= 0 (got {text!r})")
    return pos, ax


def seed_range(text: str) -> range:
    """``A:B`` scene seeds (B exclusive)."""
    from perception.shards import parse_seeds

    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def scenario_names(text: str) -> list[str]:
    """Scenario names, comma- or space-separated."""
    names = [s for s in text.replace(",", " ").split() if s]
    if not names:
        raise argparse.ArgumentTypeError("give at least one scenario")
    return names


def command_line() -> str:
    """This process's command line, as datasets and checkpoints record it."""
    return "fetchbench " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def add_kinds(sub: argparse._SubParsersAction, name: str, help: str,
              description: str) -> argparse._SubParsersAction:
    """A ``fetchbench NAME KIND`` group (``KIND`` required)."""
    p = sub.add_parser(name, help=help, description=description)
    kinds = p.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True
    return kinds


def warn_report_seeds(seed_ranges, what: str) -> None:
    """A warning on stderr when a dataset or training command touches the report seeds."""
    text = report_seed_warning([(int(a), int(b)) for a, b in seed_ranges], what)
    if text:
        print(text, file=sys.stderr)


def join_and(items: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"
