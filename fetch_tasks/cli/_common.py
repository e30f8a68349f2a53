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
from pathlib import Path

from fetch_tasks.cli.errors import CommandError
from perception.defaults import DETECTOR_THRESHOLD
from sim.errors import FetchbenchError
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


def add_estimator_args(p: argparse.ArgumentParser) -> None:
    """``--estimator`` and its options (``run`` and ``sweep``)."""
    p.add_argument("--estimator", metavar="NAME", default=None,
                   help="pose estimator (default: learned, the two-stage detector + keypoint "
                   "estimator on the rendered cameras; oracle: the true poses plus "
                   "--oracle-noise; or an installed plug-in such as classical, or "
                   "package.module:function returning one: `fetchbench estimators` lists "
                   "them, docs/estimators.md)")
    p.add_argument("--detector-weights", type=Path, default=None,
                   help="learned: detector checkpoint (default: the shipped one)")
    p.add_argument("--keypoint-weights", type=Path, default=None,
                   help="learned: keypoint U-Net checkpoint (default: the shipped one)")
    p.add_argument("--detector-threshold", type=float, default=None,
                   help=f"learned: minimum detection score (default {DETECTOR_THRESHOLD:g})")
    p.add_argument("--min-pose-confidence", type=float, default=None,
                   help="learned: drop pose estimates less confident than this (0-1; "
                   "default 0: keep all, ranked by confidence)")
    p.add_argument("--no-stereo", action="store_true", default=None,
                   help="learned: a pose per NavCam view by PnP alone, no stereo fusion "
                   "(an ablation)")
    p.add_argument("--ground", choices=["exact", "perceived"], default=None,
                   help="what the planner knows of the ground and rocks: perceived (an "
                   "elevation map from the NavCam stereo pair) or exact (the simulator's); "
                   "default: perceived for the learned estimator, exact for the oracle "
                   "(docs/ground.md)")
    p.add_argument("--oracle-noise", type=oracle_noise, default=None,
                   metavar="POS_MM,AXIS_DEG",
                   help="oracle errors: centre moved POS_MM in a random horizontal direction, "
                   "axis turned AXIS_DEG (default: 0,0)")


def estimator_config(args: argparse.Namespace):
    """The episode's estimator from :func:`add_estimator_args`' options; weights and
    plug-ins are checked before any episode (a command's errors are its own)."""
    from fetch_tasks.episode import EstimatorConfig

    if args.estimator is None:
        args.estimator = "learned"
    if args.oracle_noise is None:
        args.oracle_noise = (0.0, 0.0)
    learned = {"detector_weights": args.detector_weights, "keypoint_weights":
               args.keypoint_weights, "detector_threshold": args.detector_threshold,
               "min_pose_confidence": args.min_pose_confidence, "no_stereo": args.no_stereo}
    given = [k for k, v in learned.items() if v is not None]
    if args.estimator != "learned":
        if given:
            raise CommandError(f"--{given[0].replace('_', '-')} applies to --estimator "
                               "learned only")
        if args.estimator == "oracle":
            return EstimatorConfig("oracle", *args.oracle_noise, ground=args.ground or "")
        if args.oracle_noise != (0.0, 0.0):
            raise CommandError("--oracle-noise applies to --estimator oracle only")
        from fetch_tasks.plugins import load_estimator

        # Not found, not importable or of the wrong type: stops here, before any episode.
        load_estimator(args.estimator)
        return EstimatorConfig("plugin", plugin=args.estimator, ground=args.ground or "")
    if args.oracle_noise != (0.0, 0.0):
        raise CommandError("--oracle-noise applies to --estimator oracle only")
    # A threshold out of range raises a ParameterError naming it; explain() adds its flag.
    cfg = EstimatorConfig("learned", detector_weights=str(args.detector_weights or ""),
                          keypoint_weights=str(args.keypoint_weights or ""),
                          detector_threshold=(DETECTOR_THRESHOLD
                                              if args.detector_threshold is None
                                              else args.detector_threshold),
                          stereo=not args.no_stereo,
                          min_pose_confidence=args.min_pose_confidence or 0.0,
                          ground=args.ground or "")
    from perception.two_stage import TwoStageEstimator

    # A missing or bad weights file stops here, before any episode (each worker loads its
    # own copy).
    TwoStageEstimator.from_config(cfg.two_stage)
    return cfg


def explain_estimator(exc: FetchbenchError) -> str | None:
    """What the estimator flags can do about a library error (None: not theirs)."""
    from fetch_tasks.plugins import EstimatorPluginError
    from perception.checkpoint import WeightsNotFoundError

    if isinstance(exc, EstimatorPluginError):
        hint = "; `fetchbench estimators` lists the installed ones" \
            if exc.reason == "not_found" else " (docs/estimators.md)"
        return f"--estimator {exc.spec}: {exc.detail}{hint}"
    if isinstance(exc, WeightsNotFoundError):
        return f"{exc} or omit --{exc.what}-weights for the shipped ones"
    return None


def add_backend_args(p: argparse.ArgumentParser) -> None:
    """``--backend`` and ``--ray-address`` (``run`` and ``sweep``; allowed with ``--resume``)."""
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where episodes run: local (this machine's worker processes, the "
                   "default) or ray (one Ray task per episode: a local Ray instance with "
                   "--workers CPUs, or the cluster at --ray-address; docs/scale.md)")
    p.add_argument("--ray-address", metavar="ADDRESS", default=None,
                   help="with --backend ray: join this running cluster (HOST:PORT of its "
                   "head, as `ray start --head` prints it)")


def backend_options(args: argparse.Namespace) -> dict:
    """``run_episodes`` keywords of :func:`add_backend_args`' options, checked."""
    if args.ray_address and args.backend != "ray":
        raise CommandError("--ray-address needs --backend ray")
    if args.backend == "ray":
        from fetch_tasks.ray_backend import import_ray

        import_ray()  # not installed: stops before the folder is made
    return {"backend": args.backend, "ray_address": args.ray_address}
