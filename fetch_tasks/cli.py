"""The ``fetchbench`` command line: parses arguments and calls library code.

Every sub-command has ``--help``. Expected failures (bad scenario, busy
output folder, no renderer) print one paragraph and exit with status 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

os.environ.setdefault("MUJOCO_GL", "egl")

from perception.defaults import DETECTOR_THRESHOLD  # noqa: E402
from sim.seeds import REPORT_SEED  # noqa: E402 (after MUJOCO_GL: sim imports mujoco)

if TYPE_CHECKING:
    from fetch_tasks.runner import RunPlan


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
    p.add_argument("--force", action="store_true",
                   help="replace an earlier snapshot in --out (other files are never deleted)")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    import sim
    from sim.snapshot import check_out_dir, write_snapshot

    scenario = sim.load_scenario(args.scenario)
    out = Path(args.out)
    check_out_dir(out, args.force)  # before the scene is built
    # The renderer first: without one (no EGL) the command stops before building anything.
    nav, wrist = scenario.navcam, scenario.wrist_camera
    with sim.Renderer(max_width=max(nav.width, wrist.width),
                      max_height=max(nav.height, wrist.height)) as renderer:
        t0 = time.perf_counter()
        world = sim.build_scene(scenario, args.seed)
        t1 = time.perf_counter()
        renderer.bind(world)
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
    scenarios, suites = sim.available_scenarios(), sim.available_suites()
    width = max(map(len, [*scenarios, *suites]))
    print("scenarios:")
    for name in scenarios:
        print(f"  {name:{width}s} {sim.load_scenario(name).description}")
    print("suites:")
    for name in suites:
        print(f"  {name:{width}s} {', '.join(s.name for s in load_suite(name))}")
    return 0


def _parse_noise(text: str) -> tuple[float, float]:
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


MAX_EPISODES = 10_000
"""The most episodes per scenario one ``fetchbench run`` plans (its episodes are planned
up front); a larger study is several runs with other ``--seed`` values."""


def _episode_count(text: str) -> int:
    value = _positive_int(text)
    if value > MAX_EPISODES:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_EPISODES:,} episodes per scenario (got {text}); split a larger "
            "study into runs with other --seed values")
    return value


_RUN_DEFAULTS = {"episodes": 10, "seed": REPORT_SEED, "estimator": "learned",
                 "oracle_noise": (0.0, 0.0)}


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run pickup episodes over scenarios and report success rates",
        description="Runs episodes (reset a scenario with a seed, estimate, plan, execute the "
        "contact-driven pickup, judge) and writes DIR/config.json (the options), "
        "DIR/results.jsonl (one line per episode, streamed), DIR/summary.json and "
        "DIR/summary.md, and prints the success table. Episode i of each scenario uses seed "
        "S+i. A killed or interrupted run is finished with --resume DIR; Ctrl-C stops with "
        "the summary of what finished, and so does SIGTERM (exit 143). One run at a time "
        "writes into a folder (it holds DIR/.lock).")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--scenario", action="append", metavar="NAME_OR_PATH",
                       help="scenario to run (repeatable)")
    which.add_argument("--suite", help="suite to run (default: default)")
    p.add_argument("--episodes", type=_episode_count, default=None,
                   help=f"episodes per scenario (default: 10, at most {MAX_EPISODES:,})")
    p.add_argument("--seed", type=_seed, default=None,
                   help=f"first seed (default: {REPORT_SEED}, the first report seed; tune on "
                   "the dev seeds instead, see `fetchbench seeds`)")
    p.add_argument("--estimator", choices=["learned", "oracle"], default=None,
                   help="pose estimator (default: learned, the two-stage detector + keypoint "
                   "estimator on the rendered cameras; oracle: the true poses plus "
                   "--oracle-noise)")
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
    p.add_argument("--oracle-noise", type=_parse_noise, default=None,
                   metavar="POS_MM,AXIS_DEG",
                   help="oracle errors: centre moved POS_MM in a random horizontal direction, "
                   "axis turned AXIS_DEG (default: 0,0)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: a new out/run-YYYYmmdd-HHMMSS)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--compare", type=Path, metavar="DIR", default=None,
                   help="also draw this run's success per scenario next to the run in DIR "
                   "(e.g. --estimator oracle on the same seeds): DIR_OUT/success_compare.png")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the run in DIR (killed or interrupted): keeps its finished "
                   "episodes, runs the missing ones with the options in DIR/config.json")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help=f"worker processes (default: {_default_workers()}, the CPU count up "
                   "to 4; with --resume, the run's own)")
    p.add_argument("--rerun", type=Path, metavar="PATH.rrd", default=None,
                   help="record the episodes to this rerun file: the 3D world and arm, each "
                   "camera with its frames, detections and keypoints, the estimates, the "
                   "grasp plan and metrics, one recording with a timeline per episode "
                   "(`rerun PATH.rrd` opens it; about 7 MB and 5 s per episode); with "
                   "--resume, appends")
    p.add_argument("--rerun-only", choices=["all", "failures"], default="all",
                   help="with --rerun: keep every episode (default) or only the failed ones")
    p.add_argument("--rerun-spawn", action="store_true",
                   help="open the recording in the rerun viewer when the run ends (with no "
                   "--rerun, it is written to DIR/recording.rrd)")
    p.set_defaults(func=_cmd_run)


def _default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def _cmd_run(args: argparse.Namespace) -> int:
    from fetch_tasks.runner import sigterm_as_interrupt

    with sigterm_as_interrupt():  # SIGTERM stops the run as Ctrl-C does
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    import sim
    from fetch_tasks.runner import (
        RunPlan,
        keep_orphans,
        lock_out_dir,
        prepare_out_dir,
        read_results,
        split_finished,
    )

    if args.resume is not None:
        given = [flag for flag, value in (
            ("--scenario", args.scenario), ("--suite", args.suite),
            ("--episodes", args.episodes), ("--seed", args.seed),
            ("--estimator", args.estimator), ("--oracle-noise", args.oracle_noise),
            ("--detector-weights", args.detector_weights),
            ("--keypoint-weights", args.keypoint_weights),
            ("--detector-threshold", args.detector_threshold),
            ("--min-pose-confidence", args.min_pose_confidence),
            ("--no-stereo", args.no_stereo), ("--ground", args.ground),
            ("--out", args.out), ("--force", args.force)) if value not in (None, False)]
        if given:
            raise sim.FetchbenchError(
                f"--resume DIR finishes the run in DIR with the options stored in "
                f"DIR/config.json; drop {', '.join(given)} (only --workers may change)")
        # Held until the run ends (released by the kernel however it ends).
        lock = lock_out_dir(args.resume) if (args.resume / "config.json").is_file() else None
        plan = RunPlan.load(args.resume)
        if plan.episodes > MAX_EPISODES:
            raise sim.FetchbenchError(
                f"cannot resume {args.resume}: its config.json plans {plan.episodes:,} "
                f"episodes per scenario, more than the {MAX_EPISODES:,} a run may")
        compare = _load_compare(args.compare)
        recording = _recording_options(args, args.resume, append=True)
        specs = plan.specs()
        records, unreadable = read_results(args.resume / "results.jsonl")
        finished, left = split_finished(specs, records)
        if left:  # set aside before results.jsonl is rewritten without them
            path = keep_orphans(args.resume, [rec for rec, _ in left])
            why = Counter(reason for _, reason in left)
            parts = [f"{why['outside']} outside it"] if why["outside"] else []
            if why["duplicate"]:
                parts.append(f"{why['duplicate']} duplicate{'s' if why['duplicate'] > 1 else ''}")
            print(f"kept {len(left)} finished line{'s' if len(left) > 1 else ''} that do not "
                  f"fit the plan ({', '.join(parts)}) in {path}")
        note = (f" (dropped {unreadable} unreadable line{'s' if unreadable > 1 else ''} of "
                "results.jsonl: a kill tore it)") if unreadable else ""
        print(f"resuming {args.resume}: {len(finished)} of {len(specs)} episodes finished, "
              f"running the other {len(specs) - len(finished)}{note}")
        try:
            return _execute_run(args.resume, plan, args.workers or plan.workers, finished,
                                compare, recording)
        finally:
            if lock is not None:
                lock.close()

    for key, value in _RUN_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.scenario:
        scenarios = [sim.load_scenario(s) for s in args.scenario]
    else:
        scenarios = sim.load_suite(args.suite or "default")
    if args.out is None:
        args.out = Path("out") / time.strftime("run-%Y%m%d-%H%M%S")
    recording = _recording_options(args, args.out)
    compare = _load_compare(args.compare)
    estimator = _estimator_config(args)  # bad options stop before the folder is made
    with prepare_out_dir(args.out, args.force, resumable=True):  # the folder's lock
        plan = RunPlan(tuple(scenarios), estimator, args.episodes, args.seed,
                       args.workers or _default_workers())
        plan.save(args.out)
        return _execute_run(args.out, plan, plan.workers, {}, compare, recording)


def _recording_options(args: argparse.Namespace, out: Path, *, append: bool = False):
    """(file, only, append, spawn) of --rerun / --rerun-only / --rerun-spawn, or None."""
    import sim

    path = args.rerun
    if path is None and args.rerun_spawn:
        path = out / "recording.rrd"
    if path is None:
        if args.rerun_only != "all":
            raise sim.FetchbenchError("--rerun-only needs --rerun PATH.rrd (or --rerun-spawn)")
        return None
    if path.suffix != ".rrd":
        raise sim.FetchbenchError(f"--rerun {path}: the file name must end in .rrd")
    if path.is_dir():
        raise sim.FetchbenchError(f"--rerun {path}: is a folder; give a file name ending "
                                  "in .rrd")
    existing = next(p for p in (path.absolute(), *path.absolute().parents) if p.exists())
    if existing != path.absolute() and not existing.is_dir():
        raise sim.FetchbenchError(f"--rerun {path}: {existing} is a file, not a folder")
    if not os.access(existing if existing.is_dir() else existing.parent, os.W_OK):
        raise sim.FetchbenchError(f"--rerun {path}: {existing} is not writable; choose "
                                  "another place for the recording")
    return (path, args.rerun_only, append, args.rerun_spawn)


def _estimator_config(args: argparse.Namespace):
    """The episode's estimator from the options; weights are checked before any episode."""
    import sim
    from fetch_tasks.episode import EstimatorConfig

    learned = {"detector_weights": args.detector_weights, "keypoint_weights":
               args.keypoint_weights, "detector_threshold": args.detector_threshold,
               "min_pose_confidence": args.min_pose_confidence, "no_stereo": args.no_stereo}
    given = [k for k, v in learned.items() if v is not None]
    if args.estimator != "learned":
        if given:
            raise sim.FetchbenchError(f"--{given[0].replace('_', '-')} applies to --estimator "
                                      "learned only")
        return EstimatorConfig(args.estimator, *args.oracle_noise, ground=args.ground or "")
    if args.oracle_noise != (0.0, 0.0):
        raise sim.FetchbenchError("--oracle-noise applies to --estimator oracle only")
    try:
        cfg = EstimatorConfig("learned", detector_weights=str(args.detector_weights or ""),
                              keypoint_weights=str(args.keypoint_weights or ""),
                              detector_threshold=(DETECTOR_THRESHOLD
                                                  if args.detector_threshold is None
                                                  else args.detector_threshold),
                              stereo=not args.no_stereo,
                              min_pose_confidence=args.min_pose_confidence or 0.0,
                              ground=args.ground or "")
    except ValueError as exc:
        flag = "--min-pose-confidence" if "min_pose" in str(exc) else "--detector-threshold"
        raise sim.FetchbenchError(f"{flag}: {exc}") from None
    from fetch_tasks.closed_loop import estimator_for

    # A missing or bad weights file stops here; with --workers 1 the episodes reuse it.
    estimator_for(cfg.two_stage)
    return cfg


def _load_compare(compare: Path | None) -> tuple[Path, list[dict]] | None:
    """``--compare DIR`` and its run's records, read before any episode runs."""
    if compare is None:
        return None
    import sim
    from fetch_tasks.runner import read_results

    if not (compare / "results.jsonl").is_file():
        raise sim.FetchbenchError(f"--compare {compare}: no {compare}/results.jsonl; give the "
                                  "folder of a finished `fetchbench run`")
    other, _ = read_results(compare / "results.jsonl")
    if not other:
        raise sim.FetchbenchError(f"--compare {compare}: {compare}/results.jsonl holds no "
                                  "episodes")
    return compare, other


def _optional(what: str, out: Path, draw) -> bool:
    """Runs an optional step (plots, a comparison) after the results are safe on disk: a
    failure prints one warning line and the run still succeeds."""
    try:
        draw()
        return True
    except Exception as exc:  # whatever breaks a plot must not lose a finished run
        print(f"fetchbench run: warning: could not draw {what} ({type(exc).__name__}: "
              f"{exc}); the results and summary are in {out}", file=sys.stderr)
        return False


def _execute_run(out: Path, plan: RunPlan, workers: int, finished: dict[int, dict],
                 compare: tuple[Path, list[dict]] | None = None, recording=None) -> int:
    """Runs (the rest of) ``plan`` in ``out`` and writes its summary; 130 after Ctrl-C,
    143 after SIGTERM (the summary of what finished is written in both cases).

    What must not be lost is written first (``results.jsonl``, ``summary.json``,
    ``summary.md``, the merged recording); then the plots and the ``--compare``
    picture, each of which may fail with a warning only.

    ``compare``: (DIR, its records) from :func:`_load_compare`;
    ``recording``: (file, only, append, spawn) from :func:`_recording_options`, or None."""
    import signal

    import sim
    from fetch_tasks.runner import RunInterrupted, run_episodes, summary_table, write_summary

    def summarise(records: list[dict], meta: dict) -> dict:
        try:
            return write_summary(out, records, meta)
        except sim.FetchbenchError as exc:  # a full disk: the results are safe
            raise sim.FetchbenchError(
                f"{exc}; the finished episodes are kept in {out}/results.jsonl: once fixed, "
                f"`fetchbench run --resume {out}` writes the summary") from None

    specs, meta = plan.specs(), plan.meta()
    parts = out / "rerun-parts" if recording else None
    try:
        records = run_episodes(specs, out, workers=workers, finished=finished,
                               record_dir=parts)
    except RunInterrupted as stop:
        kept = [stop.records[i] for i in sorted(stop.records)]
        name = signal.Signals(stop.signum).name
        summary = summarise(kept, {**meta, "interrupted": True, "signal": name,
                                   "finished": len(kept), "planned": len(specs)})
        _finish_recording(parts, kept, recording)
        print(summary_table(summary))
        _draw_plots(out, kept)
        how = "interrupted" if stop.signum == signal.SIGINT else f"terminated ({name})"
        print(f"fetchbench run: {how}: {len(kept)} of {len(specs)} episodes finished, "
              f"kept in {out}/results.jsonl (summary: {out}/summary.json); "
              f"`fetchbench run --resume {out}` runs the other {len(specs) - len(kept)}",
              file=sys.stderr)
        return 128 + stop.signum
    except sim.RenderError as exc:
        raise sim.RenderError(f"{exc} The episodes that finished are kept in "
                              f"{out}/results.jsonl; once fixed, `fetchbench run --resume "
                              f"{out}` runs the rest.") from None
    summary = summarise(records, meta)
    print(summary_table(summary))
    _finish_recording(parts, records, recording)
    plots = _draw_plots(out, records)
    print(f"results: {out}/results.jsonl, summary: {out}/summary.json"
          + (f"; plots: {', '.join(p.name for p in plots)}" if plots else ""))
    if compare is not None:
        from fetch_tasks.plots import compare_success

        other_dir, other = compare
        runs = {records[0]["estimator"]: records,
                f"{other[0]['estimator']} ({other_dir.name})": other}
        if _optional("the comparison", out,
                     lambda: compare_success(runs, out / "success_compare.png")):
            print(f"comparison with {other_dir}: {out}/success_compare.png")
    return 0


def _draw_plots(out: Path, records: list[dict]) -> list[Path]:
    """The run's plots (none for no records); a failure is a warning, not an error."""
    if not records:
        return []
    from fetch_tasks.plots import write_plots

    drawn: list[Path] = []
    _optional("the plots", out, lambda: drawn.extend(write_plots(out, records)))
    return drawn


def _finish_recording(parts: Path | None, records: list[dict], recording) -> None:
    """Merges the per-episode recordings into the --rerun file (and opens the viewer)."""
    if recording is None or parts is None:
        return
    import sim
    from fetch_tasks.recording import finish_recording, spawn_viewer

    path, only, append, spawn = recording
    try:
        n, size = finish_recording(parts, records, path, only=only, append=append)
    except OSError as exc:
        raise sim.FetchbenchError(f"cannot write the recording {path}: "
                                  f"{exc.strerror or exc}") from None
    what = "failed episode" if only == "failures" else "episode"
    if n == 0 and not path.exists():
        print(f"rerun recording: none written to {path} (no {what}s to keep)")
        return
    print(f"rerun recording: {path} ({n} {what}{'s' if n != 1 else ''}"
          f"{' added' if append else ''}, {size / 1e6:.1f} MB); view it with `rerun {path}`")
    if spawn:
        spawn_viewer(path)


def _add_tolerance(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tolerance", help="map pick success against oracle position and axis error",
        description="Sweeps the oracle's position error (across and along the tube) against "
        "its axis error on a grid, and its height error (the centre too high: up, too low: "
        "down) against --height-axis-deg, the same seeds in every cell, and writes "
        "DIR/tolerance.csv, DIR/attempts.jsonl and DIR/tolerance.png (a heat map per "
        "horizontal direction, success against height error for the z row).")
    p.add_argument("--scenario", default="nominal", help="scenario (default: nominal)")
    p.add_argument("--episodes", type=_positive_int, default=20,
                   help="episodes (seeds) per cell (default: 20)")
    p.add_argument("--seed", type=_seed, default=REPORT_SEED,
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


def _direction_list(text: str) -> tuple[str, ...]:
    import sim
    from fetch_tasks.tolerance import DIRECTIONS

    names = tuple(d.strip() for d in text.split(","))
    unknown = [d for d in names if d not in DIRECTIONS]
    if unknown:
        raise sim.FetchbenchError(f"--directions: unknown direction {unknown[0]!r}; allowed: "
                                  f"{', '.join(DIRECTIONS)}")
    if len(set(names)) != len(names):
        raise sim.FetchbenchError(f"--directions: each direction at most once, got {text!r}")
    return names


def _cmd_tolerance(args: argparse.Namespace) -> int:
    import sim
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


def _add_seeds(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("seeds", help="the seed protocol: which seeds are for training, "
                       "tuning, tests, benchmarks and reported figures",
                       description="Prints the seed ranges of docs/seeds.md. Report seeds "
                       "give the README's figures; no tuning or design decision looks at "
                       "them, and dataset and training commands warn when given any.")
    p.set_defaults(func=_cmd_seeds)


def _cmd_seeds(args: argparse.Namespace) -> int:
    from sim.seeds import table_markdown

    print(table_markdown())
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
    _add_seeds(sub)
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
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM where a command turns it into one
        import signal

        signum = getattr(exc, "signum", signal.SIGINT)
        how = "interrupted" if signum == signal.SIGINT else \
            f"terminated ({signal.Signals(signum).name})"
        print(f"fetchbench {args.command}: {how}", file=sys.stderr)
        return 128 + signum
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
