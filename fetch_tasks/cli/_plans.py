"""What the commands that run a plan of episodes share (``sweep``, ``tolerance``): resuming
a folder with the plan it keeps, and playing the plan on the runner of ``fetchbench run``
with its summary written before anything optional (the plots) can fail.

A plan has ``specs()`` (its episodes, :class:`fetch_tasks.runner.EpisodeSpec`) and is
read back from its folder by a ``load(folder)`` that raises
:class:`~sim.errors.ResumeError`.
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fetch_tasks.cli.errors import CommandError

if TYPE_CHECKING:
    from fetch_tasks.records import Outcome


@contextlib.contextmanager
def resumed(folder: Path, plan_file: str, load: Callable[[Path], Any], given: list[str],
            command: str) -> Iterator[tuple[Any, dict[int, Outcome]]]:
    """``--resume FOLDER``: yields its plan and the episodes already finished (spec index ->
    record), with the folder locked.

    Args:
        folder: the folder to finish.
        plan_file: the plan's file in it (its lock is taken only if it is there).
        load: reads the plan back (raises ResumeError).
        given: the plan's options given with ``--resume`` (refused: the folder's plan
            stands).
        command: the command's name, for messages.

    Raises:
        CommandError: options given beside ``--resume``, or results of other episodes in
            the folder's ``results.jsonl``.
    """
    # local: the runner loads the episode stack, which a command's start-up must not
    from fetch_tasks.runner import lock_out_dir, read_results, split_finished

    if given:
        raise CommandError(f"--resume DIR finishes the {command} with the plan in "
                           f"DIR/{plan_file}; drop {', '.join(given)}")
    lock = lock_out_dir(folder) if (folder / plan_file).is_file() else None
    try:
        plan = load(folder)
        estimator = getattr(plan, "estimator", None)
        if estimator is not None and estimator.kind == "plugin":
            from fetch_tasks.plugins import load_estimator

            load_estimator(estimator.plugin)  # a missing plug-in stops before any episode
        specs = plan.specs()
        records, _ = read_results(folder / "results.jsonl")
        finished, left = split_finished(specs, records)
        if left:
            raise CommandError(f"{folder}/results.jsonl holds {len(left)} episodes outside "
                               f"the {command}'s plan; move them away first")
        print(f"resuming {folder}: {len(finished)} of {len(specs)} episodes finished")
        yield plan, finished
    finally:
        if lock is not None:
            lock.close()


def play(out: Path, plan: Any, *, workers: int, finished: dict[int, Outcome], backend: dict,
         command: str, summarise: Callable[[dict[int, Outcome]], Any],
         report: Callable[[Any], str], plot: Callable[[Any], list[Path]],
         summary_file: str) -> int:
    """Plays ``plan`` into ``out`` and returns the command's exit status.

    ``summarise(records)`` (spec index -> record) writes the summary files and returns
    the summary; it runs on the finished records also when Ctrl-C or SIGTERM stops the
    run (status 128 + the signal, the rest left to ``--resume``). After a finished run
    ``report(summary)`` is printed and ``plot(summary)`` draws, after the summary is on
    disk: a plot that fails is a warning, never a lost result.
    """
    from fetch_tasks.runner import RunInterrupted, run_episodes  # local: see resumed()

    try:
        records = run_episodes(plan.specs(), out, workers=workers, finished=finished,
                               **backend)
    except RunInterrupted as stop:
        summarise(stop.records)
        name = signal.Signals(stop.signum).name
        print(f"fetchbench {command}: stopped ({name}): {len(stop.records)} episodes kept in "
              f"{out}/results.jsonl; `fetchbench {command} --resume {out}` runs the rest",
              file=sys.stderr)
        return 128 + stop.signum
    summary = summarise(dict(enumerate(records)))
    print(report(summary))
    try:  # optional: the results and summary are on disk
        plots = plot(summary)
    except Exception as exc:  # a plot must not lose a finished run
        print(f"fetchbench {command}: warning: could not draw the plots "
              f"({type(exc).__name__}: {exc}); the results and summary are in {out}",
              file=sys.stderr)
        plots = []
    print(f"results: {out}/results.jsonl, summary: {out}/{summary_file}"
          + (f"; plots: {', '.join(p.name for p in plots)}" if plots else ""))
    return 0
