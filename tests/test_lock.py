"""requirements.lock pins what CI tested: it satisfies pyproject's ranges, and it is what
this environment runs."""

from __future__ import annotations

import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def _lock() -> dict[str, Version]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, v = line.partition("==")
            assert v, f"requirements.lock: {line!r} is not an exact pin (NAME==VERSION)"
            pins[canonicalize_name(name)] = Version(v)
    return pins


def _requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [Requirement(r) for r in (*project["dependencies"],
                                     *project["optional-dependencies"]["dev"])]


def test_the_lock_pins_every_dependency_within_its_range():
    pins = _lock()
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is in pyproject.toml but not in requirements.lock"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"requirements.lock pins {req.name}=={pins[name]}, outside pyproject's {req}"


def test_this_environment_runs_the_locked_versions():
    for name, pinned in _lock().items():
        try:
            installed = Version(version(name))
        except PackageNotFoundError:
            raise AssertionError(f"{name}=={pinned} is locked but not installed; "
                                 "run `bash setup.sh`") from None
        # torch's CPU build carries a local label (2.13.0+cpu): compare the release only
        assert installed.public == pinned.public, \
            f"{name}: {installed} installed, {pinned} locked; run `bash setup.sh`"
