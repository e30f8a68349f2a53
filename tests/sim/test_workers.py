"""The worker pool: results stream back as they complete, whatever stops the wait stops
the workers at once, and a worker that dies names the tasks that did not come back.

(The runs and the datasets it serves are tested with it: tests/fetch_tasks/test_resume.py,
tests/perception/test_dataset.py.)"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from sim.workers import WorkerDiedError, run_in_workers


def _square_or_die(task: tuple[int, str | None]) -> int:
    """``x * x``; with a path, the worker waits for that file, then kills itself."""
    x, wait_for = task
    if wait_for is not None:
        t0 = time.monotonic()
        while not Path(wait_for).exists() and time.monotonic() - t0 < 60:
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGKILL)
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def _pause(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_results_come_back_with_their_positions_and_a_task_error_is_raised():
    got: dict[int, int] = {}
    run_in_workers(_square_or_die, [(3, None), (4, None), (5, None)], got.__setitem__,
                   workers=2)
    assert got == {0: 9, 1: 16, 2: 25}
    with pytest.raises(ValueError, match="negative: -1"):
        run_in_workers(_square_or_die, [(-1, None)], got.__setitem__, workers=2)


def test_an_interrupt_stops_busy_workers_at_once():
    def interrupt(k: int, result: float) -> None:
        raise KeyboardInterrupt  # as Ctrl-C raises it in the wait

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_in_workers(_pause, [0.0, 60.0, 60.0], interrupt, workers=2)
    assert time.monotonic() - t0 < 30  # the 60 s tasks were killed, not waited for


def test_a_dead_worker_names_the_tasks_that_did_not_come_back(tmp_path):
    first_back = tmp_path / "first_back"

    def note(k: int, result: int) -> None:
        first_back.touch()  # the second task's worker dies only once this result is here

    with pytest.raises(WorkerDiedError) as died:
        run_in_workers(_square_or_die, [(2, None), (3, str(first_back)), (4, None)], note,
                       workers=2)
    assert 1 in died.value.unfinished and 0 not in died.value.unfinished
    assert str(died.value) == (f"a worker process died; {len(died.value.unfinished)} of 3 "
                               "tasks did not finish")
