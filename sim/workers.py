"""The process pool of fetchbench's long jobs: ``fetchbench run``, ``tolerance`` and
``sweep`` (:mod:`fetch_tasks.runner`) and the dataset generators
(:func:`perception.shards.generate_shards`) all run their workers through
:func:`run_in_workers`, so they fail the same way.

- Workers are spawned, never forked: EGL contexts and MuJoCo state do not survive a fork.
- Results come back as they complete (not in task order), each handed to a callback in
  this process, which keeps them (a results line, a progress bar).
- Workers ignore SIGINT and SIGTERM: Ctrl-C reaches the whole process group, and so may a
  scheduler's SIGTERM, and the parent alone handles them. Each worker dies with its
  parent, even a parent killed by SIGKILL, so none is left orphaned.
- Whatever ends the parent's wait (an exception a task raised, re-raised here; one the
  callback raised; Ctrl-C) cancels the tasks not started and kills the workers at once;
  what they were doing is lost, so callers keep their results resumable.
- A worker that dies (killed, out of memory, crashed inside native code) raises
  :class:`WorkerDiedError`, which names the tasks that did not finish, where
  ``multiprocessing.Pool`` would wait forever for the task the dead worker held.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from typing import Any, TypeVar

from sim.errors import FetchbenchError

__all__ = ["WorkerDiedError", "run_in_workers"]

Task = TypeVar("Task")
Result = TypeVar("Result")


class WorkerDiedError(FetchbenchError):
    """A worker process of :func:`run_in_workers` died; the others were stopped.

    Attributes:
        unfinished: the positions (in the tasks given) of the tasks whose results did not
            come back, in order. A task counts as unfinished when its result did not reach
            the callback, even where the worker had done its part (written a file) first.
    """

    def __init__(self, message: str, *, unfinished: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.unfinished = tuple(unfinished)


def run_in_workers(fn: Callable[[Task], Result], tasks: Sequence[Task],
                   on_result: Callable[[int, Result], None], *, workers: int,
                   initializer: Callable[[], None] | None = None) -> None:
    """Runs ``fn(task)`` for every task in up to ``workers`` spawned processes, calling
    ``on_result(position of the task, result)`` here as each one completes.

    ``fn`` and ``initializer`` must be importable by name (module-level functions, or a
    :func:`functools.partial` of one), as must the tasks and results be picklable.
    ``initializer()`` runs once in each worker, after the worker has set its signals aside
    and tied its life to this process's.

    Raises:
        WorkerDiedError: a worker died; its :attr:`~WorkerDiedError.unfinished` tasks did
            not come back.
        BaseException: whatever ``fn`` raised in a worker (its first), or ``on_result`` or
            the wait raised here (``KeyboardInterrupt`` included), once the workers are
            stopped.
    """
    if not tasks:
        return
    pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))),
                               mp_context=get_context("spawn"), initializer=_init_worker,
                               initargs=(os.getpid(), initializer))
    finished: set[int] = set()
    try:
        futures = {pool.submit(fn, task): k for k, task in enumerate(tasks)}
        for future in as_completed(futures):
            k = futures[future]
            on_result(k, future.result())
            finished.add(k)
    except BrokenProcessPool:
        _stop(pool)
        unfinished = [k for k in range(len(tasks)) if k not in finished]
        raise WorkerDiedError(f"a worker process died; {len(unfinished)} of {len(tasks)} "
                              "tasks did not finish", unfinished=unfinished) from None
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown()


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancels what has not started and ends the workers now."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:  # ProcessPoolExecutor has no public terminate before 3.14
        if proc.is_alive():
            proc.kill()  # not terminate(): the workers ignore SIGTERM
    for proc in processes:
        proc.join(timeout=10)


def _init_worker(parent_pid: int, initializer: Callable[[], Any] | None) -> None:
    """Sets up a worker: the parent's signals left to the parent, its life tied to the
    parent's, then the caller's ``initializer``."""
    # Ctrl-C reaches the whole process group, and so may SIGTERM (`timeout`, a scheduler
    # killing the group); the parent alone handles them and stops us (with SIGKILL).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    if initializer is not None:
        initializer()


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent(parent_pid: int) -> None:
    """Ends this worker when the parent process dies, even by SIGKILL, so that no worker
    is left orphaned (blocked on its pipe to a dead parent)."""
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:  # elsewhere: watch the parent
        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
