"""Property tests over the scenario schema: every invalid file explains itself.

Hypothesis writes invalid scenario files (a bad value for any key of the schema,
an unknown key at any level, broken YAML, an unknown base, empty, binary or
non-mapping files) and checks that ``load_scenario`` raises ``ScenarioError``
with one paragraph naming the file, the key and what is allowed, and that
``fetchbench run`` and ``fetchbench render`` turn it into exit status 2 and that
paragraph, never a traceback.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

import sim
from fetch_tasks.cli import main
from sim.errors import ScenarioError
from sim.scenario import Scenario, _RangeInfo

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@dataclass(frozen=True)
class Leaf:
    """One key of the schema and what it accepts."""

    path: tuple[str, ...]
    kind: str  # 'range', 'number', 'integer', 'literal', 'text' or 'section'
    lo: float = -math.inf
    hi: float = math.inf
    integer: bool = False
    extent: bool = False
    choices: tuple[str, ...] = ()
    bounds: tuple[str, ...] = ()  # how the message spells them: ">= 32", "<= 4096"

    @property
    def key(self) -> str:
        return ".".join(self.path)


def _leaves(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[Leaf]:
    out = []
    for name, field in model.model_fields.items():
        if name == "source":
            continue
        path = (*prefix, name)
        ann = field.annotation
        ranges = [m for m in field.metadata if isinstance(m, _RangeInfo)]
        if ranges:
            r = ranges[-1]
            out.append(Leaf(path, "range", r.lo, r.hi, r.integer, r.extent))
        elif isinstance(ann, type) and issubclass(ann, BaseModel):
            out.append(Leaf(path, "section"))
            out += _leaves(ann, path)
        elif typing.get_origin(ann) is typing.Literal:
            out.append(Leaf(path, "literal", choices=typing.get_args(ann)))
        elif ann is str or str in typing.get_args(ann):  # str, or str | None
            out.append(Leaf(path, "text"))
        else:
            base = [a for a in typing.get_args(ann) if a is not type(None)] or [ann]
            lo, hi, bounds = -math.inf, math.inf, []
            for meta in field.metadata:
                for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                    value = getattr(meta, attr, None)
                    if value is not None:
                        bounds.append(f"{sym} {value}")
                        lo, hi = (value, hi) if sym.startswith(">") else (lo, value)
            out.append(Leaf(path, "integer" if base[0] is int else "number", lo, hi,
                            base[0] is int, bounds=tuple(bounds)))
    return out


LEAVES = _leaves(Scenario)
VALUE_LEAVES = [leaf for leaf in LEAVES if leaf.path != ("name",)]
SECTIONS = [()] + [leaf.path for leaf in LEAVES if leaf.kind == "section"]

_NOT_A_NUMBER = st.one_of(st.text(max_size=6), st.booleans(), st.none(),
                          st.dictionaries(st.sampled_from("abc"), st.integers(), min_size=1,
                                          max_size=2))


@st.composite
def invalid_value(draw, leaf: Leaf):
    """A value ``leaf`` must refuse."""
    if leaf.kind == "range":
        lo, hi = leaf.lo, leaf.hi
        options = [
            st.floats(hi + 1e-3, hi + 1e6).map(lambda v: [lo, v]),  # above the range
            st.floats(lo - 1e6, lo - 1e-3).map(lambda v: [v, hi]),  # below it
            st.tuples(st.floats(lo, hi), st.floats(lo, hi)).filter(
                lambda t: t[0] > t[1] + 1e-6).map(lambda t: [t[0], t[1]]),  # [hi, lo]
            st.lists(st.floats(lo, hi), min_size=3, max_size=4),  # not a pair
            st.sampled_from([math.nan, math.inf, -math.inf]).map(lambda v: [lo, v]),
            _NOT_A_NUMBER,
        ]
        if leaf.integer:
            options.append(st.floats(lo + 0.1, hi - 0.1).filter(
                lambda v: v != int(v)).map(lambda v: [v, v]))
        if leaf.extent:
            options.append(st.floats(lo, hi).map(lambda v: [v, v]))  # start == end
        return draw(st.one_of(*options))
    if leaf.kind in ("number", "integer"):
        options = [st.text(min_size=1, max_size=6), st.lists(st.integers(), min_size=1,
                                                               max_size=3)]
        if leaf.kind == "integer":
            options.append(st.floats(-1e3, 1e3).filter(lambda v: v != int(v)))
        if leaf.hi < math.inf:
            options.append(st.integers(int(leaf.hi) + 1, int(leaf.hi) + 10**6))
        if leaf.lo > -math.inf:
            options.append(st.integers(int(math.floor(leaf.lo)) - 10**6,
                                       int(math.floor(leaf.lo)) - 1))
        return draw(st.one_of(*options))
    if leaf.kind == "literal":
        return draw(st.text(min_size=1, max_size=8).filter(lambda v: v not in leaf.choices))
    if leaf.kind == "text":
        return draw(st.one_of(st.integers(), st.lists(st.integers(), min_size=1, max_size=2)))
    return draw(st.one_of(st.integers(), st.text(min_size=1, max_size=5),
                          st.lists(st.integers(), max_size=2)))  # a section that is no mapping


def _nest(path: tuple[str, ...], value) -> dict:
    data: dict = {"name": "fuzz"}
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {})
    node[path[-1]] = value
    return data


def _write(tmp_path: Path, data_or_text) -> Path:
    path = tmp_path / "bad.yaml"
    if isinstance(data_or_text, bytes):
        path.write_bytes(data_or_text)
    elif isinstance(data_or_text, str):
        path.write_text(data_or_text)
    else:
        path.write_text(yaml.safe_dump(data_or_text))
    return path


def _error(path: Path) -> str:
    with pytest.raises(ScenarioError) as err:
        sim.load_scenario(path)
    message = str(err.value)
    assert str(path) in message
    assert "\n\n" not in message and "Traceback" not in message  # one paragraph
    return message


def _expect_allowed(message: str, leaf: Leaf) -> None:
    assert f"key '{leaf.key}'" in message, message
    assert "allowed:" in message, message
    if leaf.kind == "range":
        assert f"within [{leaf.lo:g}, {leaf.hi:g}]" in message, message
    elif leaf.kind in ("number", "integer"):
        for bound in leaf.bounds:
            assert bound in message, message
    elif leaf.kind == "literal":
        for choice in leaf.choices:
            assert repr(choice) in message, message
    elif leaf.kind == "section":
        assert "a mapping with the keys" in message, message


def test_the_walk_covers_the_schema():
    kinds = {leaf.kind for leaf in LEAVES}
    assert kinds == {"range", "number", "integer", "literal", "text", "section"}
    assert len(LEAVES) > 40
    assert any(leaf.extent for leaf in LEAVES) and any(leaf.integer for leaf in LEAVES)


@settings(SETTINGS, max_examples=300)
@given(data=st.data())
def test_any_bad_value_names_file_key_and_allowed_values(tmp_path, data):
    leaf = data.draw(st.sampled_from(VALUE_LEAVES), label="key")
    value = data.draw(invalid_value(leaf), label="value")
    message = _error(_write(tmp_path, _nest(leaf.path, value)))
    _expect_allowed(message, leaf)


@SETTINGS
@given(section=st.sampled_from(SECTIONS),
       name=st.from_regex(r"[a-z][a-z_]{0,10}", fullmatch=True))
def test_unknown_keys_list_the_allowed_ones(tmp_path, section, name):
    parent = sim.scenario._model_at(Scenario, list(section)) if section else Scenario
    assume(name not in parent.model_fields and name not in ("base", "source"))
    message = _error(_write(tmp_path, _nest((*section, name), 1)))
    key = ".".join((*section, name))
    assert f"unknown key '{key}'" in message, message
    where = ".".join(section) or "the top level"
    allowed = ", ".join(k for k in parent.model_fields if k != "source")
    assert f"allowed keys in {where}: {allowed}" in message, message


_BROKEN = st.sampled_from([
    "tubes: [1, 2\n", "sun: {elevation_deg: 3\n", "name: 'open\n", "a: b: c\n",
    "tubes:\n  count: 1\n    dust: 2\n", "terrain:\n\t- x\n", "sun: [}\n", "- a\nb: c\n",
    "name: x\n  y: z\n", "key: @reserved\n", "? [a\n",
])


@SETTINGS
@given(head=st.sampled_from(["", "name: x\n", "base: nominal\n", "# comment\n"]),
       broken=_BROKEN)
def test_malformed_yaml_gives_line_and_column(tmp_path, head, broken):
    message = _error(_write(tmp_path, head + broken))
    assert "not valid YAML at line" in message, message
    assert "column" in message


@SETTINGS
@given(text=st.one_of(st.just(""), st.text(" \n\t", max_size=5),
                      st.from_regex(r"(# [a-z ]{0,12}\n){1,3}", fullmatch=True),
                      st.just("null\n"), st.just("~\n")))
def test_empty_files_say_so_and_list_the_keys(tmp_path, text):
    message = _error(_write(tmp_path, text))
    assert "empty" in message and "base: nominal" in message, message
    assert "Allowed keys: name, description, terrain" in message


@SETTINGS
@given(top=st.one_of(st.lists(st.integers(), min_size=1, max_size=3), st.integers(),
                     st.text(alphabet="abcxyz ", min_size=1, max_size=8).filter(str.strip),
                     st.booleans(), st.floats(allow_nan=False)))
def test_a_top_level_that_is_no_mapping(tmp_path, top):
    message = _error(_write(tmp_path, yaml.safe_dump(top)))
    assert "top level must be a mapping" in message and "allowed keys: name" in message


@SETTINGS
@given(base=st.one_of(st.from_regex(r"[a-z]{3,10}", fullmatch=True),
                      st.integers(), st.lists(st.text(max_size=3), max_size=2)))
def test_unknown_base_lists_the_shipped_scenarios(tmp_path, base):
    assume(base not in sim.available_scenarios())
    message = _error(_write(tmp_path, {"name": "x", "base": base}))
    assert "key 'base'" in message
    assert all(name in message for name in sim.available_scenarios()), message


@settings(SETTINGS, max_examples=20)
@given(blob=st.binary(min_size=1, max_size=40).filter(lambda b: _not_utf8(b)))
def test_binary_files_are_refused_in_a_sentence(tmp_path, blob):
    message = _error(_write(tmp_path, blob))
    assert "not a YAML text file" in message and "allowed:" in message


def _not_utf8(blob: bytes) -> bool:
    try:
        blob.decode("utf-8")
    except UnicodeDecodeError:
        return True
    return False


def test_inconsistent_tube_geometry_is_caught_in_the_file(tmp_path):
    path = _write(tmp_path, {"name": "x", "tubes": {"geometry": {"cap_diameter_m": 0.01}}})
    message = _error(path)
    assert "key 'tubes.geometry'" in message and "cap_diameter_m must be in" in message


_CLI_BAD = st.one_of(
    st.sampled_from(VALUE_LEAVES).flatmap(
        lambda leaf: invalid_value(leaf).map(lambda v: yaml.safe_dump(_nest(leaf.path, v)))),
    _BROKEN, st.just(""), st.just("name: x\nbase: lunar\n"), st.just("name: x\nsunn: 1\n"))


@settings(SETTINGS, max_examples=50)
@given(text=_CLI_BAD, command=st.sampled_from(["run", "render"]))
def test_cli_exits_2_with_the_paragraph_not_a_traceback(tmp_path, capsys, text, command):
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    assert main([command, "--scenario", str(path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith(f"fetchbench {command}: error: {path}")
    assert "Traceback" not in captured.err + captured.out
    assert not out.exists()  # refused before anything was written
