"""The exception hierarchy every fetchbench layer raises.

Callers catch :class:`FetchbenchError` to turn any expected failure into a
one-paragraph message; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class FetchbenchError(Exception):
    """Base class of every error fetchbench raises on purpose."""


class ScenarioError(FetchbenchError):
    """A scenario or suite file is missing, malformed or out of range."""


class SceneBuildError(FetchbenchError):
    """A valid scenario could not be turned into a MuJoCo scene (e.g. no room for a tube)."""


class RenderError(FetchbenchError):
    """The off-screen renderer could not start or was asked for something impossible."""


class PhysicsError(FetchbenchError):
    """The simulation went wrong: NaN/inf state, or a MuJoCo buffer overflowed."""


class OutDirError(FetchbenchError):
    """An output folder cannot be used as asked.

    The message says what is wrong in the library's words; a command line adds what
    its own flags can do about it.

    Attributes:
        path: the folder, as the message names it.
        reason: ``"not_a_folder"`` (a file is in the way), ``"cannot_create"``,
            ``"cannot_write"``, ``"in_use"`` (another process holds its lock),
            ``"not_empty"`` (holds files that ``force`` would replace) or ``"foreign"``
            (holds files that fetchbench did not write, which ``force`` never deletes).
        entries: for ``"foreign"``, the names of those entries.
        detail: the operating system's reason, for ``"cannot_create"`` and
            ``"cannot_write"``.
    """

    def __init__(self, message: str, *, path=None, reason: str = "",
                 entries: tuple[str, ...] = (), detail: str = "") -> None:
        super().__init__(message)
        self.path, self.reason, self.entries, self.detail = path, reason, tuple(entries), detail


class ResumeError(FetchbenchError):
    """Earlier work cannot be resumed: its folder or state is missing, damaged or was
    made with other options.

    Attributes:
        path: the run folder or resume-state file.
        reason: ``"not_a_folder"``, ``"no_config"``, ``"damaged"`` or
            ``"other_options"`` (the state was made with options other than those asked
            for now).
    """

    def __init__(self, message: str, *, path=None, reason: str = "") -> None:
        super().__init__(message)
        self.path, self.reason = path, reason


class ParameterError(FetchbenchError, ValueError):
    """An argument is out of its range, not one of its choices, or needed and not given.

    A :class:`ValueError` too, so code that catches ``ValueError`` keeps working.

    Attributes:
        key: the parameter's name as the raising function spells it
            (``"detector_threshold"``).
        value: the value given (None when none was).
        allowed: what would do, when known: the (low, high) bounds or the choices.
    """

    def __init__(self, message: str, *, key: str = "", value=None, allowed=()) -> None:
        super().__init__(message)
        self.key, self.value, self.allowed = key, value, allowed
