"""Episodes as Ray tasks: ``fetchbench run --backend ray [--ray-address ADDRESS]``.

Each episode is one task (``num_cpus=1``) that runs the runner's episode function (passed
in by :func:`fetch_tasks.runner.run_episodes`, which imports this module) in a Ray worker
process; a worker keeps one :class:`~fetch_tasks.resources.EpisodeResources`
(renderer, loaded estimators) for the tasks it runs, as a local pool worker does. What a
task sends: the episode's spec (the validated scenario, the seed and the estimator's
plain-data configuration, a few kB) and, back, its record (one ``results.jsonl`` line).
Weights, plug-ins and the project itself are not shipped: every node must have them
installed (docs/scale.md).

The records are those of the local pool for the same seeds (timings aside): they go
through the same ``done`` callback of :func:`fetch_tasks.runner.run_episodes`, which
streams them to ``results.jsonl`` as they arrive and orders the file at the end.

- A worker that dies mid-episode (killed, out of memory) has its task retried by Ray
  (:data:`MAX_RETRIES`); the record is written once, when a try finishes, so an episode
  is never duplicated or lost. After the last retry the episode is recorded as an
  ``error`` and the run goes on.
- Ctrl-C or SIGTERM cancels the outstanding tasks; the caller writes the summary of
  what finished.
- Without ``address`` a local Ray instance with ``workers`` CPUs is started for the run
  (dashboard off) and shut down after it; with one, the run joins that cluster (its
  token authentication stays on: the token comes from Ray's default file or
  ``RAY_AUTH_TOKEN``) and uses as many CPUs as it offers.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from fetch_tasks.records import Outcome
from fetch_tasks.resources import EpisodeResources
from sim.errors import FetchbenchError

MAX_RETRIES = 3
"""Retries of an episode whose Ray worker died (Ray's own retry of system failures)."""


class RayUnavailableError(FetchbenchError):
    """``--backend ray`` without Ray installed, or a cluster that cannot be joined.

    Attributes:
        address: the cluster asked for (None: a local instance).
        reason: ``"not_installed"`` or ``"cannot_connect"``.
    """

    def __init__(self, message: str, *, address: str | None = None, reason: str = "") -> None:
        super().__init__(message)
        self.address, self.reason = address, reason


def import_ray():
    """The ``ray`` module, or :class:`RayUnavailableError` naming the extra to install.

    Token authentication is turned on (``RAY_AUTH_MODE=token``) unless the environment
    says otherwise, before Ray is first imported (Ray reads it then): a cluster started
    with ``ray start`` in Ray 2.60 asks for the token, and a client that is not in token
    mode sends none. The token is Ray's default file (``~/.ray/auth_token``) or
    ``RAY_AUTH_TOKEN``.

    Workers of a local instance run at normal priority (``RAY_worker_niceness=0``, read by
    the raylet this process starts), as the local pool's do: Ray's default nices them,
    and on a machine that runs anything else they got a tenth of their share (a cluster
    started with ``ray start`` takes the setting from its own environment:
    docs/scale.md)."""
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    os.environ.setdefault("RAY_worker_niceness", "0")
    try:
        import ray
    except ImportError:
        raise RayUnavailableError("Ray is not installed: pip install 'fetchbench[ray]' (the "
                                  "dev set has it)", reason="not_installed") from None
    return ray


_resources: EpisodeResources | None = None
"""This Ray worker process's resources (made at its first episode, closed at its exit)."""


def _episode_task(run_one, close_at_exit, spec, record_dir: Path | None) -> dict:
    global _resources
    if _resources is None:  # its estimators set PyTorch's threads as a local worker's
        _resources = EpisodeResources()
        atexit.register(close_at_exit, _resources)
    return run_one(spec, record_dir, _resources)


def run_ray(specs: list, todo: list[int], done: Callable[[int, dict], None], *,
            run_one: Callable, close_at_exit: Callable, workers: int,
            address: str | None = None, record_dir: Path | None = None) -> None:
    """Runs ``specs[i]`` for every ``i`` in ``todo`` as Ray tasks, calling
    ``done(i, record)`` as each finishes (in the order they finish).

    ``run_one(spec, record_dir, resources) -> record`` plays one episode in a worker and
    ``close_at_exit(resources)`` closes a worker's resources as it exits (the runner's;
    module-level functions, which Ray sends by reference)."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        on_sigterm = signal.getsignal(signal.SIGTERM)
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise RayUnavailableError(f"cannot start or join the Ray cluster "
                                      f"{address or '(local)'}: {exc}", address=address,
                                      reason="cannot_connect") from None
        finally:
            # ray.init sets a SIGTERM handler of its own (sys.exit) in the main thread:
            # the run's (the runner's Terminated, which writes the summary) is put back.
            if threading.current_thread() is threading.main_thread() and on_sigterm is not None:
                signal.signal(signal.SIGTERM, on_sigterm)
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(
        _episode_task)
    pending: dict = {}
    try:
        with _signals_noted() as signalled:
            pending = {task.remote(run_one, close_at_exit, specs[i], record_dir): i
                       for i in todo}
            while pending:
                signalled()  # Ctrl-C or SIGTERM since the last wait: raised here
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=_WAIT_S)
                for ref in ready:
                    i = pending.pop(ref)
                    done(i, _result(ray, ref, specs[i]))
    except BaseException:  # Ctrl-C, SIGTERM, a render error: nothing outstanding is left
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


_WAIT_S = 0.5
"""How long one ``ray.wait`` blocks before the loop looks for a signal."""


@contextlib.contextmanager
def _signals_noted() -> Iterator[Callable[[], None]]:
    """SIGINT and SIGTERM noted while Ray waits, and raised by the function this yields.

    The handlers only note the signal, and the loop raises it between waits through the
    handler that was there before (``KeyboardInterrupt``, or the runner's ``Terminated``
    for SIGTERM), so it is raised in fetchbench's code at a known point, never inside
    Ray's compiled code (where an exception raised by a Python callback can be swallowed:
    ray-project/ray#7734). Off the main thread nothing is changed.

    (A run started as a background job of a script inherits SIGINT *ignored*, and then no
    Ctrl-C reaches it at all: that, not Ray, is why a test's SIGINT once went unheard; the
    tests start their runs with a terminal's SIGINT.)
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    noted: list[int] = []
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def note(signum: int, frame) -> None:
        noted.append(signum)

    def raise_noted() -> None:
        if noted:
            signum = noted[0]
            signal.signal(signum, previous[signum])
            signal.raise_signal(signum)  # the earlier handler runs, here

    for s in previous:
        signal.signal(s, note)
    try:
        yield raise_noted
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _result(ray, ref, spec) -> dict:
    """The task's record (its JSON); a worker that died on every try gives an ``error`` record."""
    try:
        return ray.get(ref)
    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
            ray.exceptions.OutOfMemoryError) as exc:
        return Outcome.error(spec.scenario.name, spec.seed, spec.estimator,
                             f"the Ray worker died {MAX_RETRIES + 1} times running this "
                             f"episode ({type(exc).__name__})").to_json()
    except ray.exceptions.RayTaskError as exc:  # run_one raises only what stops a run
        cause = exc.as_instanceof_cause() if hasattr(exc, "as_instanceof_cause") else exc
        raise cause from None

