"""``fetchbench run``: pickup episodes over scenarios, their results, summary and plots.

Also finishes a killed or interrupted run (``--resume DIR``), draws a comparison with
another run (``--compare DIR``) and merges the episodes' rerun recordings (``--rerun``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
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
from fetch_tasks.cli.errors import CommandError
from sim.errors import FetchbenchError, ResumeError
from sim.scenario import RENDER_PROFILES, override
from sim.seeds import REPORT_SEED

if TYPE_CHECKING:
    from fetch_tasks.records import Outcome
    from fetch_tasks.runner import RunPlan

_RUN_DEFAULTS = {"episodes": 10, "seed": REPORT_SEED, "estimator": "learned",
                 "oracle_noise": (0.0, 0.0)}


def add_parser(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--episodes", type=episode_count, default=None,
                   help=f"episodes per scenario (default: 10, at most {MAX_EPISODES:,})")
    p.add_argument("--seed", type=seed, default=None,
                   help=f"first seed (default: {REPORT_SEED}, the first report seed; tune on "
                   "the dev seeds instead, see `fetchbench seeds`)")
    add_estimator_args(p)
    p.add_argument("--render-profile", choices=RENDER_PROFILES, default=None,
                   help="set every scenario's render.profile: fast renders coarser images "
                   "on a coarser terrain mesh for speed (smaller shadow map, no MSAA; "
                   "docs/scale.md); default: each scenario's own (full)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: a new out/run-YYYYmmdd-HHMMSS)")
    p.add_argument("--force", action="store_true", help="replace results already in --out")
    p.add_argument("--compare", type=Path, metavar="DIR", default=None,
                   help="also draw this run's success per scenario next to the run in DIR "
                   "(e.g. --estimator oracle on the same seeds): DIR_OUT/success_compare.png")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the run in DIR (killed or interrupted): keeps its finished "
                   "episodes, runs the missing ones with the options in DIR/config.json")
    p.add_argument("--workers", type=positive_int, default=None,
                   help=f"worker processes (default: {default_workers()}, the CPU count up "
                   "to 4; with --resume, the run's own)")
    add_backend_args(p)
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
    p.set_defaults(func=_cmd_run, explain=_explain)


def _cmd_run(args: argparse.Namespace) -> int:
    from fetch_tasks.runner import sigterm_as_interrupt

    with sigterm_as_interrupt():  # SIGTERM stops the run as Ctrl-C does
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    backend = backend_options(args)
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
            ("--render-profile", args.render_profile),
            ("--out", args.out), ("--force", args.force)) if value not in (None, False)]
        if given:
            raise CommandError(
                f"--resume DIR finishes the run in DIR with the options stored in "
                f"DIR/config.json; drop {', '.join(given)} (only --workers may change)")
        # Held until the run ends (released by the kernel however it ends).
        lock = lock_out_dir(args.resume) if (args.resume / "config.json").is_file() else None
        plan = RunPlan.load(args.resume)
        if plan.estimator.kind == "plugin":  # it must still load, before any episode
            from fetch_tasks.plugins import load_estimator

            load_estimator(plan.estimator.plugin)
        if plan.episodes > MAX_EPISODES:
            raise CommandError(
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
                                compare, recording, backend)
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
    if args.render_profile is not None:
        scenarios = [override(sc, {"render.profile": args.render_profile}) for sc in scenarios]
    if args.out is None:
        args.out = Path("out") / time.strftime("run-%Y%m%d-%H%M%S")
    recording = _recording_options(args, args.out)
    compare = _load_compare(args.compare)
    estimator = estimator_config(args)  # bad options stop before the folder is made
    with prepare_out_dir(args.out, args.force):  # the folder's lock
        plan = RunPlan(tuple(scenarios), estimator, args.episodes, args.seed,
                       args.workers or default_workers())
        plan.save(args.out)
        return _execute_run(args.out, plan, plan.workers, {}, compare, recording, backend)


def _recording_options(args: argparse.Namespace, out: Path, *, append: bool = False):
    """(file, only, append, spawn) of --rerun / --rerun-only / --rerun-spawn, or None."""
    path = args.rerun
    if path is None and args.rerun_spawn:
        path = out / "recording.rrd"
    if path is None:
        if args.rerun_only != "all":
            raise CommandError("--rerun-only needs --rerun PATH.rrd (or --rerun-spawn)")
        return None
    if path.suffix != ".rrd":
        raise CommandError(f"--rerun {path}: the file name must end in .rrd")
    if path.is_dir():
        raise CommandError(f"--rerun {path}: is a folder; give a file name ending in .rrd")
    existing = next(p for p in (path.absolute(), *path.absolute().parents) if p.exists())
    if existing != path.absolute() and not existing.is_dir():
        raise CommandError(f"--rerun {path}: {existing} is a file, not a folder")
    if not os.access(existing if existing.is_dir() else existing.parent, os.W_OK):
        raise CommandError(f"--rerun {path}: {existing} is not writable; choose "
                           "another place for the recording")
    return (path, args.rerun_only, append, args.rerun_spawn)


def _load_compare(compare: Path | None) -> tuple[Path, list[Outcome]] | None:
    """``--compare DIR`` and its run's records, read before any episode runs."""
    if compare is None:
        return None
    from fetch_tasks.runner import read_results

    if not (compare / "results.jsonl").is_file():
        raise CommandError(f"--compare {compare}: no {compare}/results.jsonl; give the "
                           "folder of a finished `fetchbench run`")
    other, _ = read_results(compare / "results.jsonl")
    if not other:
        raise CommandError(f"--compare {compare}: {compare}/results.jsonl holds no episodes")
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


def _execute_run(out: Path, plan: RunPlan, workers: int, finished: dict[int, Outcome],
                 compare: tuple[Path, list[Outcome]] | None = None, recording=None,
                 backend: dict | None = None) -> int:
    """Runs (the rest of) ``plan`` in ``out`` and writes its summary; 130 after Ctrl-C,
    143 after SIGTERM (the summary of what finished is written in both cases).

    What must not be lost is written first (``results.jsonl``, ``summary.json``,
    ``summary.md``, the merged recording); then the plots and the ``--compare``
    picture, each of which may fail with a warning only.

    ``compare``: (DIR, its records) from :func:`_load_compare`;
    ``recording``: (file, only, append, spawn) from :func:`_recording_options`, or None;
    ``backend``: ``run_episodes``' backend keywords (default: the local pool)."""
    import signal

    from fetch_tasks.runner import RunInterrupted, run_episodes, summary_table, write_summary

    def summarise(records: list[Outcome], meta: dict) -> dict:
        try:
            return write_summary(out, records, meta)
        except FetchbenchError as exc:  # a full disk: the results are safe
            raise CommandError(
                f"{exc}; the finished episodes are kept in {out}/results.jsonl: once fixed, "
                f"`fetchbench run --resume {out}` writes the summary") from None

    specs, meta = plan.specs(), plan.meta()
    parts = out / "rerun-parts" if recording else None
    try:
        records = run_episodes(specs, out, workers=workers, finished=finished,
                               record_dir=parts, **(backend or {}))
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
        raise CommandError(f"{exc} The episodes that finished are kept in "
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
        runs = {records[0].estimator: records,
                f"{other[0].estimator} ({other_dir.name})": other}
        if _optional("the comparison", out,
                     lambda: compare_success(runs, out / "success_compare.png")):
            print(f"comparison with {other_dir}: {out}/success_compare.png")
    return 0


def _draw_plots(out: Path, records: list[Outcome]) -> list[Path]:
    """The run's plots (none for no records); a failure is a warning, not an error."""
    if not records:
        return []
    from fetch_tasks.plots import write_plots

    drawn: list[Path] = []
    _optional("the plots", out, lambda: drawn.extend(write_plots(out, records)))
    return drawn


def _finish_recording(parts: Path | None, records: list[Outcome], recording) -> None:
    """Merges the per-episode recordings into the --rerun file (and opens the viewer)."""
    if recording is None or parts is None:
        return
    from fetch_tasks.recording import finish_recording, spawn_viewer

    path, only, append, spawn = recording
    try:
        n, size = finish_recording(parts, records, path, only=only, append=append)
    except OSError as exc:
        raise CommandError(f"cannot write the recording {path}: "
                           f"{exc.strerror or exc}") from None
    what = "failed episode" if only == "failures" else "episode"
    if n == 0 and not path.exists():
        print(f"rerun recording: none written to {path} (no {what}s to keep)")
        return
    print(f"rerun recording: {path} ({n} {what}{'s' if n != 1 else ''}"
          f"{' added' if append else ''}, {size / 1e6:.1f} MB); view it with `rerun {path}`")
    if spawn:
        spawn_viewer(path)



def _explain(exc: FetchbenchError, args: argparse.Namespace) -> str | None:
    """What ``fetchbench run``'s flags can do about a library error (None: the shared
    message of :func:`~fetch_tasks.cli.errors.explain`)."""
    if (text := explain_estimator(exc)) is not None:
        return text
    if isinstance(exc, ResumeError) and exc.reason == "damaged":
        return f"{exc} (--out elsewhere, or --force)"
    return None
