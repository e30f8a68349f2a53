"""How the ``fetchbench`` commands report expected failures.

The library raises errors that carry fields (which folder, which parameter, why);
:func:`explain` turns them into the one line ``main`` prints, naming this command's
flags. A command adds what only it knows with an ``explain(exc, args)`` hook, set as
its parser's default; options that do not fit together raise :class:`CommandError`.
"""

from __future__ import annotations

import argparse

from sim.errors import FetchbenchError, OutDirError, ParameterError, ResumeError


class CommandError(FetchbenchError):
    """A command's options do not fit together, or a library error said in its flags:
    ``main`` prints the message as one line and exits with status 2."""


PARAMETER_FLAGS = {"detector_threshold": "--detector-threshold",
                   "min_pose_confidence": "--min-pose-confidence"}
"""Library parameter names -> the flags that set them, in every command that has them."""

_FORCE_DOES = {"render": "overwrite it"}
"""What ``--force`` does to a non-empty ``--out``, where it is not "replace its results"."""

_RESUMABLE = ("run", "sweep", "tolerance")
"""The commands whose folder ``--resume DIR`` finishes."""


def explain(exc: FetchbenchError, args: argparse.Namespace) -> str:
    """The message for ``exc``: the command's own hook's, else the shared one."""
    if isinstance(exc, CommandError):  # already said in flags
        return str(exc)
    hook = getattr(args, "explain", None)
    text = hook(exc, args) if hook is not None else None
    return text if text is not None else _shared(exc, args.command)


def _shared(exc: FetchbenchError, command: str) -> str:
    if isinstance(exc, OutDirError):
        return _out_dir(exc, command)
    if command in _RESUMABLE:
        from fetch_tasks.runner import RunIncompleteError  # local: only once a run failed

        if isinstance(exc, RunIncompleteError):
            again = f"`fetchbench {command} --resume {exc.out_dir}`"
            if exc.worker_died:
                return (f"{exc}: run {again} to run the rest (with --workers 1 to see which "
                        "episode crashes)")
            return (f"{exc}: once fixed, {again} "
                    f"{'runs' if exc.episodes_left else 'writes'} the rest")
    if isinstance(exc, ParameterError) and exc.key in PARAMETER_FLAGS:
        return f"{PARAMETER_FLAGS[exc.key]}: {exc}"
    if isinstance(exc, ResumeError) and exc.reason == "other_options":
        return f"{exc}; drop --resume or change --out"
    return str(exc)


def _out_dir(exc: OutDirError, command: str) -> str:
    if exc.reason == "cannot_create":
        return f"cannot create --out {exc.path}: {exc.detail}"
    if exc.reason == "in_use":
        return f"{exc}, or choose another --out"
    if exc.reason == "foreign":
        return (f"{exc}; --force replaces only an earlier snapshot's own files and never "
                "deletes anything else: choose another --out or move those entries away")
    if exc.reason == "not_empty":
        resume = (f"; if a run there was killed or interrupted, `--resume {exc.path}` "
                  "finishes it") if command in _RESUMABLE else ""
        return (f"{exc}; choose another --out or pass --force to "
                f"{_FORCE_DOES.get(command, 'replace its results')}{resume}")
    return str(exc)
