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
