"""Scenario files: YAML validated once, at the edge, into typed objects.

A scenario describes a *distribution* of scenes: most numbers are ranges
``[min, max]`` (a single number means a fixed value) sampled per seed by
:mod:`sim.scene`. A scenario may start from another with ``base: NAME`` and
override only what differs (nested keys merge).

Scenario names resolve to ``scenarios/NAME.yaml`` (shipped with the
package); anything with a ``/`` or ending in ``.yaml`` is a path. Suites live
in ``scenarios/suites/NAME.yaml`` and list scenario names.

Every invalid input raises :class:`~sim.errors.ScenarioError` with one
paragraph that names the file, the key and what is allowed.
"""

from __future__ import annotations

import difflib
import math
import reprlib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from sim.errors import ScenarioError

# -- where scenario files live -----------------------------------------------------------

_PKG_DIR = Path(__file__).resolve().parent


def scenario_dir() -> Path:
    """Folder of the shipped scenarios (installed package data or the source tree)."""
    for candidate in (_PKG_DIR / "_scenarios", _PKG_DIR.parent / "scenarios"):
        if candidate.is_dir():
            return candidate
    raise ScenarioError(
        f"cannot find the shipped scenarios: neither {_PKG_DIR / '_scenarios'} nor "
        f"{_PKG_DIR.parent / 'scenarios'} exists; reinstall fetchbench")


def available_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in scenario_dir().glob("*.yaml"))


def available_suites() -> list[str]:
    """Names of the shipped suites."""
    return sorted(p.stem for p in (scenario_dir() / "suites").glob("*.yaml"))


# -- ranges ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _RangeInfo:
    """Marks a range type in a field's metadata so error messages can say what is allowed."""

    lo: float
    hi: float
    integer: bool = False
    extent: bool = False

    def describe(self) -> str:
        if self.extent:
            return f"[start, end] in metres with start < end, within [{self.lo:g}, {self.hi:g}]"
        kind = "integer" if self.integer else "number"
        article = "an" if self.integer else "a"
        return (f"{article} {kind} or [min, max] of {kind}s with min <= max, within "
                f"[{self.lo:g}, {self.hi:g}]")


def _range(lo: float, hi: float, *, integer: bool = False) -> Any:
    """A ``[min, max]`` range type (or a single number) bounded to ``[lo, hi]``."""
    kind = "integer" if integer else "number"
    article = "an" if integer else "a"

    def parse(v: Any) -> tuple[float, float]:
        def is_num(x: Any) -> bool:
            return isinstance(x, int | float) and not isinstance(x, bool)

        if is_num(v):
            v = [v, v]
        if not (isinstance(v, list | tuple) and len(v) == 2 and all(is_num(x) for x in v)):
            raise ValueError(f"expected {article} {kind} or [min, max] of {kind}s within "
                             f"[{lo:g}, {hi:g}]")
        a, b = v
        if any(math.isnan(x) or math.isinf(x) for x in (a, b)):
            raise ValueError(f"expected finite {kind}s")
        if integer and (a != int(a) or b != int(b)):
            raise ValueError("expected integers")
        if a > b:
            raise ValueError("min > max; write [min, max] with min <= max")
        if a < lo or b > hi:
            raise ValueError(f"outside the allowed [{lo:g}, {hi:g}]")
        return (int(a), int(b)) if integer else (float(a), float(b))

    inner = tuple[int, int] if integer else tuple[float, float]
    return Annotated[inner, BeforeValidator(parse), _RangeInfo(lo, hi, integer)]


def _extent(lo: float, hi: float) -> Any:
    """A ``[start, end]`` interval with start < end, bounded to ``[lo, hi]``."""
    base = _range(lo, hi)

    def parse(v: Any) -> tuple[float, float]:
        if isinstance(v, list | tuple) and len(v) == 2 and v[0] == v[1]:
            raise ValueError("expected [start, end] with start < end")
        if not isinstance(v, list | tuple):
            raise ValueError("expected [start, end] in metres")
        return v

    return Annotated[base, BeforeValidator(parse), _RangeInfo(lo, hi, extent=True)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


# -- the schema -----------------------------------------------------------------------------

class RipplesConfig(_Strict):
    """Aeolian ripples: amplitude (crest height), wavelength and crest direction."""

    amplitude_m: _range(0.0, 0.05) = (0.004, 0.010)
    wavelength_m: _range(0.05, 5.0) = (0.30, 0.70)
    direction_deg: _range(-360.0, 360.0) = (0.0, 180.0)


class CratersConfig(_Strict):
    """Small fresh impact craters (bowl + raised rim) scattered over the ground."""

    count: _range(0, 20, integer=True) = (0, 3)
    radius_m: _range(0.05, 2.0) = (0.15, 0.6)


class TerrainConfig(_Strict):
    """The ground patch around the rover (world frame, metres)."""

    x_range_m: _extent(-50.0, 50.0) = Field((-3.0, 7.0), description="extent along +X (forward)")
    y_range_m: _extent(-50.0, 50.0) = Field((-5.0, 5.0), description="extent along +Y (left)")
    resolution_m: float = Field(0.03, ge=0.01, le=0.2)
    roughness_m: _range(0.0, 0.2) = (0.010, 0.025)
    undulation_wavelength_m: _range(0.2, 20.0) = (1.5, 3.0)
    ripples: RipplesConfig = RipplesConfig()
    craters: CratersConfig = CratersConfig()
    texture_px: int = Field(2048, ge=256, le=8192, description="texture over the whole extent")
    detail_region_x_m: _extent(-50.0, 50.0) = Field(
        (0.3, 2.8), description="a finer texture covers this rectangle (the workspace)")
    detail_region_y_m: _extent(-50.0, 50.0) = (-1.25, 1.25)
    detail_texture_px: int = Field(2048, ge=0, le=8192, description="0 = no detail patch")


class RocksConfig(_Strict):
    """Convex rocks with a power-law size distribution (many small, few large)."""

    density_per_m2: _range(0.0, 50.0) = (4.0, 8.0)
    size_m: _range(0.01, 0.30) = (0.02, 0.30)
    size_exponent: float = Field(1.8, gt=0.5, le=6.0,
                                 description="cumulative power-law exponent N(>D) ~ D^-k")
    clear_radius_m: float = Field(0.18, ge=0.0, le=2.0,
                                  description="no rock this close to a tube's centre")
    dust: _range(0.0, 1.0) = (0.2, 0.6)


class TubeGeometryConfig(_Strict):
    """Overrides of :class:`sim.tube.TubeGeometry` (metres, kg); its checks run here too."""

    length_m: float | None = Field(None, ge=0.03, le=0.30)
    outer_diameter_m: float | None = Field(None, ge=0.004, le=0.05)
    cap_length_m: float | None = Field(None, ge=0.002, le=0.09)
    cap_diameter_m: float | None = Field(None, ge=0.004, le=0.075)
    dome_height_m: float | None = Field(None, gt=0.0, le=0.025)
    mass_kg: float | None = Field(None, ge=0.001, le=1.0)

    @model_validator(mode="after")
    def _consistent(self) -> TubeGeometryConfig:
        from sim.tube import TubeGeometry  # the one place that knows the tube's shape

        try:
            TubeGeometry(**{k: v for k, v in self.model_dump().items() if v is not None})
        except ScenarioError as exc:
            reason = str(exc).removeprefix("invalid tube geometry: ").split(" (got ")[0]
            raise ValueError(reason) from None
        return self


class TubesConfig(_Strict):
    """Sample tubes dropped in the arm's workspace, ahead of the rover."""

    count: _range(1, 8, integer=True) = (1, 1)
    region_x_m: _range(-10.0, 10.0) = (1.05, 1.65)
    region_y_m: _range(-10.0, 10.0) = (-0.30, 0.30)
    min_separation_m: float = Field(0.22, ge=0.0, le=2.0)
    dust: _range(0.0, 1.0) = (0.0, 0.15)
    burial: _range(0.0, 0.8) = (0.0, 0.0)
    occlusion: _range(0.0, 0.8) = (0.0, 0.0)
    geometry: TubeGeometryConfig = TubeGeometryConfig()


class SunConfig(_Strict):
    """The sun: a directional light casting shadows. Azimuth 0 = +X, 90 = +Y (left)."""

    elevation_deg: _range(1.0, 90.0) = (35.0, 70.0)
    azimuth_deg: _range(-360.0, 720.0) = (0.0, 360.0)
    intensity: float = Field(1.0, gt=0.0, le=3.0)


NAVCAM_PRESETS: dict[str, dict[str, float]] = {
    # Like the two rigs of the JPL Mars Yard data set.
    "low": {"height_m": 1.0, "baseline_m": 0.20, "tilt_deg": 35.0},
    "high": {"height_m": 2.0, "baseline_m": 0.40, "tilt_deg": 55.0},
}


class NavcamConfig(_Strict):
    """The mast's rectified stereo pair; a preset fills height, baseline and tilt."""

    preset: Literal["low", "high"] = "low"
    height_m: float | None = Field(None, ge=0.6, le=3.0)
    baseline_m: float | None = Field(None, ge=0.05, le=1.0)
    tilt_deg: float | None = Field(None, ge=0.0, le=85.0)
    width: int = Field(1280, ge=32, le=4096)
    height: int = Field(960, ge=32, le=4096)
    fovy_deg: float = Field(45.0, ge=10.0, le=120.0)

    def resolved(self) -> dict[str, float]:
        """Height, baseline and tilt after applying the preset."""
        out = dict(NAVCAM_PRESETS[self.preset])
        for key in out:
            value = getattr(self, key)
            if value is not None:
                out[key] = float(value)
        return out


class WristCameraConfig(_Strict):
    width: int = Field(640, ge=32, le=4096)
    height: int = Field(480, ge=32, le=4096)
    fovy_deg: float = Field(58.0, ge=10.0, le=120.0)


MARS_GRAVITY_M_S2 = 3.721
EARTH_GRAVITY_M_S2 = 9.807


class PhysicsConfig(_Strict):
    """The physics of the scene: gravity (pointing down, world -Z).

    Mars by default; the JPL Mars Yard (``mars_yard``), where the paper's images were
    taken, is on Earth.
    """

    gravity_m_s2: float = Field(MARS_GRAVITY_M_S2, gt=0.0, le=30.0,
                                description="3.721 on Mars, 9.807 on Earth")


RENDER_PROFILES = ("full", "fast")

FAST_PROFILE: dict[str, tuple[str, float]] = {
    "render.shadow_size": ("at most", 1024),
    "render.msaa_samples": ("at most", 0),
    "terrain.resolution_m": ("at least", 0.06),
    "terrain.texture_px": ("at most", 1024),
}
"""What ``render.profile: fast`` does to the scenario's own values (its file's, else the
defaults): a smaller shadow map, no MSAA, a terrain mesh of 6 cm cells and a coarser
texture over the whole patch (the workspace's detail texture is kept: the wrist camera
looks at it from 30 cm). A value already coarser is kept, so the profile can be applied
twice (a resumed run, a sweep cell) and gives the same scenario."""


class RenderConfig(_Strict):
    """Off-screen rendering quality."""

    profile: Literal["full", "fast"] = Field(
        "full", description="full: the values as set; fast: coarser images and terrain for "
        "speed (FAST_PROFILE: shadow map <= 1024, no MSAA, terrain cells >= 6 cm, texture "
        "<= 1024 px)")
    shadow_size: int = Field(4096, ge=256, le=16384)
    msaa_samples: int = Field(4, ge=0, le=16)


class Scenario(_Strict):
    """A validated scenario. Build scenes from it with :func:`sim.build_scene`."""

    name: str
    description: str = ""
    terrain: TerrainConfig = TerrainConfig()
    rocks: RocksConfig = RocksConfig()
    tubes: TubesConfig = TubesConfig()
    sun: SunConfig = SunConfig()
    navcam: NavcamConfig = NavcamConfig()
    wrist_camera: WristCameraConfig = WristCameraConfig()
    render: RenderConfig = RenderConfig()
    physics: PhysicsConfig = PhysicsConfig()
    seed_group: str | None = Field(
        None, min_length=1, max_length=200,
        description="scenes are drawn from (seed, seed_group); null: the scenario's own "
        "name, so every scenario draws its own scenes. Scenarios that set the same group "
        "share the layout of every seed (paired conditions, as sweeps use)")
    source: str = Field("", description="file the scenario was read from (set by the loader)")

    @model_validator(mode="before")
    @classmethod
    def _render_profile(cls, data: Any) -> Any:
        """Applies ``render.profile: fast`` (:data:`FAST_PROFILE`) to the values as read;
        what is not a number is left for the schema to refuse."""
        render = data.get("render") if isinstance(data, dict) else None
        if not isinstance(render, dict) or render.get("profile") != "fast":
            return data
        data = dict(data)
        models = {"render": RenderConfig, "terrain": TerrainConfig}
        for dotted, (how, limit) in FAST_PROFILE.items():
            group, key = dotted.split(".")
            values = data.get(group, {})
            if not isinstance(values, dict):
                continue
            value = values.get(key, models[group].model_fields[key].default)
            if isinstance(value, int | float) and not isinstance(value, bool):
                value = min(value, limit) if how == "at most" else max(value, limit)
                data[group] = values = {**values, key: value}
        return data


class Suite(_Strict):
    name: str
    description: str = ""
    scenarios: list[str] = Field(min_length=1)
    source: str = ""


# -- loading --------------------------------------------------------------------------------

def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """Maps a scenario name or a path to an existing file, or explains what exists."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text or "\\" in text:
        path = Path(text)
        if not _is_file(path):
            raise ScenarioError(f"scenario file {_short_path(path)} does not exist")
        return path
    path = scenario_dir() / f"{text}.yaml"
    if not _is_file(path):
        raise ScenarioError(
            f"unknown scenario {_short(text)}: there is no {_short_path(path)}. Shipped "
            f"scenarios: {', '.join(available_scenarios())}; or give a path to a .yaml file")
    return path


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:  # e.g. a name too long for the file system
        return False


def _short_path(path: Path, limit: int = 200) -> str:
    text = str(path)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Reads, merges (``base:``) and validates a scenario.

    Raises:
        ScenarioError: the file is missing, is not YAML, or a key is unknown,
            of the wrong type or out of range.
    """
    path = resolve_scenario_path(name_or_path)
    data = _read_merged(path, chain=())
    data.setdefault("name", path.stem)
    data["source"] = str(path)
    return _validate(Scenario, data, path)


def load_suite(name_or_path: str | Path) -> list[Scenario]:
    """Loads a suite file and every scenario it lists (all validated before returning)."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text:
        path = Path(text)
        if not _is_file(path):
            raise ScenarioError(f"suite file {_short_path(path)} does not exist")
    else:
        path = scenario_dir() / "suites" / f"{text}.yaml"
        if not _is_file(path):
            raise ScenarioError(f"unknown suite {_short(text)}: there is no "
                                f"{_short_path(path)}. Shipped suites: "
                                f"{', '.join(available_suites())}")
    data = _read_yaml(path, Suite)
    data.setdefault("name", path.stem)
    data["source"] = str(path)
    suite = _validate(Suite, data, path)
    scenarios = []
    for entry in suite.scenarios:
        target = entry
        if entry.endswith((".yaml", ".yml")) and not Path(entry).is_absolute():
            target = str(path.parent / entry)
        try:
            scenarios.append(load_scenario(target))
        except ScenarioError as exc:
            raise ScenarioError(f"{path}: key 'scenarios': entry {_short(entry)}: {exc}") \
                from None
    return scenarios


def override(scenario: Scenario, changes: dict[str, Any]) -> Scenario:
    """``scenario`` with dotted keys set (``{"physics.gravity_m_s2": 9.807}``), validated.

    The name, and with it the scenes' draws, stay the scenario's own unless ``changes``
    sets ``name`` or ``seed_group``: an override on the same seeds gives paired scenes.

    Raises:
        ScenarioError: a key that does not exist or a value it does not allow (the
            message names the key and what is allowed).
    """
    data = scenario.model_dump(mode="python")
    for dotted, value in changes.items():
        parts = dotted.split(".")
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part) if isinstance(node, dict) else None
            if not isinstance(child, dict):
                where = ".".join(parts[:i + 1])
                raise ScenarioError(f"{scenario.source or scenario.name}: cannot set "
                                    f"{dotted!r}: {where!r} is not a group of keys")
            node = child
        node[parts[-1]] = list(value) if isinstance(value, tuple) else value
    return _validate(Scenario, data, Path(scenario.source or scenario.name))


MAX_YAML_BYTES = 64 * 1024
"""Largest scenario or suite file read (the shipped ones are under 1 KiB)."""
MAX_YAML_DEPTH = 32
"""Deepest nesting of lists and mappings in a file (the schema needs 4)."""
MAX_YAML_VALUES = 10_000
"""Most values (scalars, lists and mappings) a file may hold, each alias counted as often
as it is used: a billion-laughs file is refused before it is expanded."""

_LIMITS = (f"scenario and suite files may be at most {MAX_YAML_BYTES // 1024} KiB, nest "
           f"{MAX_YAML_DEPTH} levels deep and hold {MAX_YAML_VALUES:,} values (an alias "
           "counts as the values it stands for)")


class _YamlLimitError(Exception):
    """A file exceeds one of the limits above (raised while composing, before construction)."""

    def __init__(self, what: str, mark: yaml.Mark | None) -> None:
        where = f" at line {mark.line + 1}" if mark is not None else ""
        super().__init__(f"{what}{where}")


class _LimitedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that counts values and depth as it composes the node graph.

    Composing keeps an alias as a reference to its anchor's node (nothing is copied),
    so the size of the expanded document is known from each node's size before any
    Python object is built.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._level = 0
        self._size: dict[int, tuple[int, int]] = {}  # id(node) -> (values, height)

    def fetch_more_tokens(self) -> None:
        # The scanner looks far ahead inside deep flow collections (`[[[[...`, quadratic
        # in the depth): stop it as soon as the nesting is too deep.
        super().fetch_more_tokens()
        if self.flow_level > MAX_YAML_DEPTH or len(self.indents) > MAX_YAML_DEPTH:
            raise _YamlLimitError(f"it nests deeper than {MAX_YAML_DEPTH} levels", self.get_mark())

    def compose_node(self, parent, index):
        mark = self.peek_event().start_mark
        alias = self.check_event(yaml.AliasEvent)
        self._level += 1
        try:
            if self._level > MAX_YAML_DEPTH:
                raise _YamlLimitError(f"it nests deeper than {MAX_YAML_DEPTH} levels", mark)
            node = super().compose_node(parent, index)
            if alias:
                if id(node) not in self._size:
                    raise _YamlLimitError("an alias refers to itself (a value that holds itself)",
                                     mark)
                values, height = self._size[id(node)]
            else:
                values, height = self._measure(node)
                self._size[id(node)] = (values, height)
            if self._level - 1 + height > MAX_YAML_DEPTH:
                raise _YamlLimitError(f"its aliases nest deeper than {MAX_YAML_DEPTH} levels", mark)
            if values > MAX_YAML_VALUES:
                raise _YamlLimitError(f"it holds more than {MAX_YAML_VALUES:,} values once its "
                                 "aliases are expanded", mark)
            return node
        finally:
            self._level -= 1

    def _measure(self, node: yaml.Node) -> tuple[int, int]:
        if isinstance(node, yaml.ScalarNode):
            return 1, 1
        children = (node.value if isinstance(node, yaml.SequenceNode)
                    else [n for pair in node.value for n in pair])
        sizes = [self._size[id(child)] for child in children]
        return (1 + sum(v for v, _ in sizes), 1 + max((h for _, h in sizes), default=0))


def _short(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to a short prefix without formatting all of a big value."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother, _REPR.maxlong = 3, 60, 60, 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6


def _read_yaml(path: Path, model: type[BaseModel] = Scenario, *, echo: bool = True) -> dict:
    """The top-level mapping of ``path``; ``echo=False`` (a ``base:`` file, which may be
    any file at all) keeps every word of its content out of the messages."""
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"cannot read {path}: {exc.strerror}") from None
    if len(raw) > MAX_YAML_BYTES:
        raise ScenarioError(f"{path}: refused: the file is larger than "
                            f"{MAX_YAML_BYTES // 1024} KiB; {_LIMITS}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not a YAML text file (byte {exc.start} is not UTF-8); "
                            f"allowed: YAML with the keys {_keys(model)}") from None
    try:
        data = yaml.load(text, Loader=_LimitedLoader) if text.strip() else None
    except _YamlLimitError as exc:
        raise ScenarioError(f"{path}: refused: {exc}; {_LIMITS}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        said = f": {problem}" if echo else " (a base file's content is not shown)"
        raise ScenarioError(f"{path}: not valid YAML{where}{said}") from None
    if data is None:
        start = "`base: nominal`" if model is Scenario else "`scenarios: [nominal, dusty]`"
        raise ScenarioError(f"{path}: the file is empty (or only comments); write at least "
                            f"{start}. Allowed keys: {_keys(model)}")
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: the top level must be a mapping of keys, got "
                            f"{type(data).__name__}; allowed keys: {_keys(model)}")
    return data


def _read_merged(path: Path, chain: tuple[Path, ...], *, echo: bool = True) -> dict:
    """``path``'s keys over those of its ``base:`` chain. A base file is validated as a
    scenario of its own, and its content is never shown back (``base:`` may name any file,
    and a file that is no scenario would be printed as "unknown keys")."""
    resolved = path.resolve()
    if resolved in chain:
        cycle = " -> ".join(str(p) for p in (*chain, resolved))
        raise ScenarioError(f"{path}: key 'base': scenarios inherit in a cycle: {cycle}")
    data = _read_yaml(path, echo=echo)
    base = data.pop("base", None)
    if base is None:
        return data
    shipped = (f"a shipped scenario ({', '.join(available_scenarios())}) or a path to a "
               ".yaml file")
    if not isinstance(base, str):
        got = f", got {_short(base)}" if echo else ""
        raise ScenarioError(f"{path}: key 'base': expected a scenario name{got}; allowed: "
                            f"{shipped}")
    try:
        base_path = resolve_scenario_path(base if not base.endswith(".yaml")
                                          else str(path.parent / base))
    except ScenarioError as exc:
        detail = exc if echo else f"no such scenario (the value is not shown); allowed: {shipped}"
        raise ScenarioError(f"{path}: key 'base': {detail}") from None
    try:
        base_data = _read_merged(base_path, (*chain, resolved), echo=False)
        _validate(Scenario, {**base_data, "name": base_data.get("name", base_path.stem),
                   "source": str(base_path)}, base_path, echo=False)
    except ScenarioError as exc:  # say which file asked for it
        raise ScenarioError(f"{path}: key 'base': {exc}") from None
    base_data.pop("name", None)
    base_data.pop("description", None)
    return _deep_merge(base_data, data)


def _deep_merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _validate(model: type[BaseModel], data: dict, path: Path, *, echo: bool = True) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_explain(exc, model, path, echo=echo)) from None


def _explain(exc: ValidationError, model: type[BaseModel], path: Path, *,
             echo: bool = True) -> str:
    """One line per problem: file, dotted key, what is wrong and what is allowed.

    With ``echo=False`` no value is shown, nor an unknown key unless it is a near miss
    of an allowed one (a typo, which gives nothing of the file away)."""
    lines = []
    errors = exc.errors()
    for err in errors[:_MAX_PROBLEMS]:
        loc = [str(p) for p in err["loc"] if p != "[key]"]
        key = ".".join(loc) or "(top level)"
        if err["type"] == "extra_forbidden":
            parent = _model_at(model, loc[:-1])
            names = [k for k in parent.model_fields if k != "source"] if parent else []
            close = difflib.get_close_matches(loc[-1], names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            where = ".".join(loc[:-1]) or "the top level"
            named = f"key {_short(key)}{hint}" if echo or close else \
                "key (not shown: a base file's content is not echoed)"
            lines.append(f"{path}: unknown {named}; allowed keys in {where}: "
                         f"{', '.join(names)}")
            continue
        if err["type"] == "missing":
            lines.append(f"{path}: key {key!r} is required; allowed: {_allowed(model, loc)}")
            continue
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] in ("model_type", "dict_type", "model_attributes_type"):
            msg = "expected a mapping of keys"
        elif err["type"] == "invalid_key":
            msg = "keys must be text"
        got = f" (got {_short(err.get('input'))})" if echo else ""
        lines.append(f"{path}: key {_short(key)}: {msg}{got}; allowed: "
                     f"{_allowed(model, loc)}")
    if len(errors) > _MAX_PROBLEMS:
        lines.append(f"{path}: ... and {len(errors) - _MAX_PROBLEMS} more problems")
    return "\n".join(lines)


_MAX_PROBLEMS = 8


def _keys(model: type[BaseModel]) -> str:
    return ", ".join(k for k in model.model_fields if k != "source")


def _model_at(model: type[BaseModel], loc: list[str]) -> type[BaseModel] | None:
    current: Any = model
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None
        field = current.model_fields.get(part)
        if field is None:
            return None
        current = field.annotation
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def _allowed(model: type[BaseModel], loc: list[str]) -> str:
    """What the key at ``loc`` accepts, in words (ranges, bounds, choices, sub-keys)."""
    while loc and loc[-1].isdigit():  # an item of a list: describe the list
        loc = loc[:-1]
    if not loc:
        return f"a mapping with the keys {_keys(model)}"
    parent = _model_at(model, loc[:-1])
    field = parent.model_fields.get(loc[-1]) if parent else None
    if field is None:
        inner = _model_at(model, loc)
        return f"a mapping with the keys {_keys(inner)}" if inner else "see the schema"
    ranges = [m for m in field.metadata if isinstance(m, _RangeInfo)]
    if ranges:
        return ranges[-1].describe()  # an extent wraps a range: the outer one says more
    annotation = field.annotation
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"a mapping with the keys {_keys(annotation)}"
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    optional = type(None) in typing.get_args(annotation)
    if typing.get_origin(annotation) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(annotation))
    base = args[0] if optional and len(args) == 1 else annotation
    bounds = []
    for meta in field.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            value = getattr(meta, attr, None)
            if value is not None:
                bounds.append(f"{sym} {value}")
    words = {int: "an integer", float: "a number", str: "text", bool: "true or false"}
    if typing.get_origin(base) is list:
        what = (f"a list of scenario names ({', '.join(available_scenarios())}) or .yaml paths"
                if loc[-1] == "scenarios" else "a list")
    else:
        what = words.get(base, getattr(base, "__name__", str(base)))
    if bounds:
        what += " " + " and ".join(bounds)
    return what + (" or null (the default)" if optional else "")
