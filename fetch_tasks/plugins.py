"""Estimators users bring: found by name or by ``module:function``, loaded and checked.

An estimator under test is anything with the public interface of
:class:`perception.estimate.TubeEstimator` (``docs/estimators.md``). ``fetchbench run
--estimator SPEC`` plays one of:

- a built-in: ``learned`` (the two-stage estimator) or ``oracle`` (the simulator's true
  poses, the ceiling: it is no estimator and has no plug-in form);
- a name registered in the entry-point group ``fetchbench.estimators`` by an installed
  package (``classical = "fetchbench_classical:make_estimator"``);
- ``package.module:function``, importable from the current environment.

The name or target points at a factory: called with no arguments, it returns the
estimator. :func:`load_estimator` checks it before a run starts, so a plug-in that cannot
be found or is of the wrong type stops the run before its first episode
(:class:`EstimatorPluginError`); an estimator that raises during an episode makes that
episode an ``error`` and the run goes on (the runner's fault handling).
"""

from __future__ import annotations

import importlib
import importlib.metadata
from dataclasses import dataclass

from perception.estimate import DEFAULT_WRIST_LOOKS, MAX_WRIST_LOOKS
from sim.errors import FetchbenchError

ENTRY_POINT_GROUP = "fetchbench.estimators"

BUILTIN = {
    "learned": "the two-stage estimator: detector, keypoint U-Net, PnP and NavCam stereo "
               "(the shipped weights)",
    "oracle": "the simulator's true poses, plus --oracle-noise (the ceiling; not an "
              "estimator)",
}


class EstimatorPluginError(FetchbenchError):
    """An ``--estimator`` that cannot be played.

    Attributes:
        spec: what was asked for (a name or ``module:function``).
        reason: ``"not_found"`` (no built-in or installed estimator of that name),
            ``"import"`` (its module does not import), ``"no_attribute"`` (the module has
            no such function), ``"not_callable"``, ``"factory_raised"`` or
            ``"wrong_type"`` (what the factory returned lacks the interface).
        detail: the underlying reason, in words.
    """

    def __init__(self, spec: str, reason: str, detail: str) -> None:
        self.spec, self.reason, self.detail = spec, reason, detail
        super().__init__(f"estimator {spec!r}: {detail}")


@dataclass(frozen=True)
class PluginInfo:
    """One estimator ``fetchbench estimators`` lists.

    Attributes:
        name: what ``--estimator`` takes.
        origin: ``"built-in"``, ``"entry point"`` or ``"module"`` (a ``module:function``).
        target: ``module:function`` of the factory ('' for built-ins).
        distribution: the installed package that registers it, with its version ('' if
            none).
        summary: the first line of the factory's docstring (built-ins: what they are).
    """

    name: str
    origin: str
    target: str = ""
    distribution: str = ""
    summary: str = ""


def installed() -> list[PluginInfo]:
    """The built-ins, then every estimator registered in :data:`ENTRY_POINT_GROUP`
    (sorted by name; a registered name that a built-in already takes is left out)."""
    out = [PluginInfo(name, "built-in", summary=text) for name, text in BUILTIN.items()]
    for ep in sorted(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP),
                     key=lambda e: e.name):
        if ep.name in BUILTIN:
            continue
        dist = f"{ep.dist.name} {ep.dist.version}" if ep.dist is not None else ""
        out.append(PluginInfo(ep.name, "entry point", ep.value, dist))
    return out


def is_builtin(spec: str) -> bool:
    return spec in BUILTIN


def find_factory(spec: str):
    """The factory ``spec`` names: an installed entry point's, else ``module:function``'s.

    Raises:
        EstimatorPluginError: not found, not importable, no such attribute, not callable.
    """
    if is_builtin(spec):
        raise ValueError(f"{spec!r} is a built-in estimator, not a plug-in")
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == spec:
            target = ep.value
            break
    else:
        if ":" not in spec:
            names = [p.name for p in installed()]
            raise EstimatorPluginError(
                spec, "not_found", f"no estimator of that name; installed: {', '.join(names)} "
                "(or give package.module:function)")
        target = spec
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise EstimatorPluginError(spec, "not_found",
                                   f"{target!r} is not of the form package.module:function")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a plug-in's import may fail in any way
        raise EstimatorPluginError(spec, "import", f"cannot import {module_name!r} "
                                   f"({type(exc).__name__}: {exc})") from exc
    factory = module
    for part in attr.split("."):
        if not hasattr(factory, part):
            raise EstimatorPluginError(spec, "no_attribute",
                                       f"module {module_name!r} has no {attr!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise EstimatorPluginError(spec, "not_callable", f"{target} is not callable (it is "
                                   f"a {type(factory).__name__}); give the function that "
                                   "returns the estimator")
    return factory


def load_estimator(spec: str):
    """The estimator ``spec``'s factory returns, checked by :func:`check_estimator`."""
    factory = find_factory(spec)
    try:
        estimator = factory()
    except Exception as exc:  # the plug-in's own failure, said with its name
        raise EstimatorPluginError(spec, "factory_raised", f"its factory raised "
                                   f"{type(exc).__name__}: {exc}") from exc
    return check_estimator(estimator, spec)


def check_estimator(estimator, spec: str = "estimator"):
    """``estimator`` if it has the public interface (a callable ``estimate``; if present,
    a callable ``estimate_near`` and an integer ``wrist_looks`` in 0..2), else
    :class:`EstimatorPluginError` (``wrong_type``)."""
    def wrong(why: str) -> EstimatorPluginError:
        return EstimatorPluginError(spec, "wrong_type", f"the factory returned a "
                                    f"{type(estimator).__name__}, which {why} (see "
                                    "docs/estimators.md)")

    if not callable(getattr(estimator, "estimate", None)):
        raise wrong("has no estimate(observation) method")
    near = getattr(estimator, "estimate_near", None)
    if near is not None and not callable(near):
        raise wrong("has an estimate_near that is not a method")
    looks = getattr(estimator, "wrist_looks", DEFAULT_WRIST_LOOKS)
    if isinstance(looks, bool) or not isinstance(looks, int) or not 0 <= looks <= MAX_WRIST_LOOKS:
        raise wrong(f"has wrist_looks {looks!r} (allowed: 0, 1 or {MAX_WRIST_LOOKS})")
    return estimator


def summary_of(spec: str) -> str:
    """The first line of ``spec``'s factory docstring ('' when it has none)."""
    doc = (getattr(find_factory(spec), "__doc__", None) or "").strip()
    return doc.splitlines()[0] if doc else ""
