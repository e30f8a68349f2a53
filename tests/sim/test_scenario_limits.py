"""Hostile scenario files are refused quickly, in bounded memory, without echoing content.

Every YAML file fetchbench reads from a user (scenario, suite, ``base:``) is held to
64 KiB, 32 levels of nesting and 10,000 values after alias expansion, checked before
anything is constructed; a ``base:`` file that is no scenario is never shown back.
"""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim
from sim.errors import ScenarioError
from sim.scenario import MAX_YAML_BYTES, MAX_YAML_DEPTH, MAX_YAML_VALUES, load_suite

SETTINGS = settings(max_examples=15, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _laughs(levels: int = 9) -> str:
    """A billion laughs: ``*a9`` expands to 9**9 (387 million) strings."""
    lines = ['a0: &a0 "lol"']
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]")
    return "\n".join(lines) + "\n"


def _refused(load, path: Path) -> str:
    """The refusal's message; it must come within a second and under 200 MB."""
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError) as err:
        load(path)
    assert time.perf_counter() - t0 < 1.0
    tracemalloc.start()  # again, traced (tracing slows everything down several times)
    try:
        with pytest.raises(ScenarioError):
            load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 200e6, peak
    message = str(err.value)
    assert str(path) in message and len(message) < 2000, message[:2000]
    return message


@pytest.mark.parametrize("where", ["description", "tubes", "base", "suite"])
def test_an_alias_bomb_is_refused_before_it_expands(tmp_path, where):
    bomb = tmp_path / "bomb.yaml"
    if where == "description":
        bomb.write_text("name: x\n" + _laughs() + "description: *a9\n")
        load, path = sim.load_scenario, bomb
    elif where == "tubes":
        bomb.write_text("name: x\n" + _laughs() + "tubes: {dust: *a9}\n")
        load, path = sim.load_scenario, bomb
    elif where == "base":
        bomb.write_text("name: x\n" + _laughs() + "description: *a9\n")
        path = tmp_path / "child.yaml"
        path.write_text("name: child\nbase: bomb.yaml\n")
        load = sim.load_scenario
    else:
        bomb.write_text("name: s\n" + _laughs() + "scenarios: *a9\n")
        load, path = load_suite, bomb
    message = _refused(load, path)
    assert str(bomb) in message and f"{MAX_YAML_VALUES:,} values" in message, message


@SETTINGS
@given(depth=st.integers(MAX_YAML_DEPTH + 1, 10_000),
       kind=st.sampled_from(["list", "map", "block list"]),
       where=st.sampled_from(["description", "base", "suite"]))
def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path, depth, kind, where):
    if kind == "list":
        deep = "[" * depth + "]" * depth
    elif kind == "block list":
        deep = "\n" + "- " * depth + "x"
    else:
        deep = "{a: " * depth + "1" + "}" * depth
    assert len(deep) < MAX_YAML_BYTES
    bad = tmp_path / "deep.yaml"
    bad.write_text(("name: s\nscenarios: " if where == "suite" else "name: x\ndescription: ")
                   + deep + "\n")
    path, load = bad, load_suite if where == "suite" else sim.load_scenario
    if where == "base":
        path = tmp_path / "child.yaml"
        path.write_text("name: child\nbase: deep.yaml\n")
    message = _refused(load, path)
    assert str(bad) in message and f"{MAX_YAML_DEPTH} levels" in message, message


def test_an_alias_that_holds_itself_is_refused(tmp_path):
    path = tmp_path / "loop.yaml"
    path.write_text("name: x\ndescription: &a [*a]\n")
    assert "refers to itself" in _refused(sim.load_scenario, path)


@pytest.mark.parametrize("which", ["scenario", "suite", "base"])
def test_a_file_over_64_kib_is_refused_unread(tmp_path, which):
    big = tmp_path / "big.yaml"
    big.write_text(("name: s\nscenarios: [nominal]\n" if which == "suite" else "name: x\n")
                   + "# padding\n" * (MAX_YAML_BYTES // 10 + 1))
    path = big
    if which == "base":
        path = tmp_path / "child.yaml"
        path.write_text("name: child\nbase: big.yaml\n")
    message = _refused(load_suite if which == "suite" else sim.load_scenario, path)
    assert str(big) in message and "64 KiB" in message, message


def test_shipped_files_are_well_inside_the_limits():
    for name in sim.available_scenarios():
        sim.load_scenario(name)
    load_suite("default")


@pytest.mark.parametrize("key", ["tubes: {dust: VALUE}", "base: VALUE", "description: VALUE",
                                 "VALUE: 1"])
def test_an_echoed_value_is_a_short_prefix(tmp_path, key):
    path = tmp_path / "long.yaml"
    value = "[" + ", ".join(["x" * 40] * 40) + "]" if "VALUE:" not in key else "x" * 1000
    path.write_text("name: x\n" + key.replace("VALUE", value) + "\n")
    with pytest.raises(ScenarioError) as err:
        sim.load_scenario(path)
    assert "x" * 80 not in str(err.value) and len(str(err.value)) < 1000, str(err.value)


SECRET = "hunter2-Zq9"


@pytest.mark.parametrize("content", [
    f"root:{SECRET}:19000:0:99999:7:::\nbin:*:19000:0:99999:7:::\n",  # /etc/shadow
    f"password: {SECRET}\n", f"tubes: {SECRET}\n", f"sun: {{elevation_deg: {SECRET}}}\n",
    f"{SECRET}: 1\n", f"tubes: {{{SECRET}: 1}}\n", f"a: *{SECRET}\n", f"base: {SECRET}\n",
    f"sunn: [{SECRET}]\n", f"- {SECRET}\n", f"{SECRET} is the password\n",
    f"token = '{SECRET}'\nuser: admin\n",
])
def test_a_base_file_that_is_no_scenario_is_not_shown_back(tmp_path, content, capsys):
    other = tmp_path / "secret.txt"
    other.write_text(content)
    child = tmp_path / "child.yaml"
    child.write_text(f"name: child\nbase: {other}\n")
    with pytest.raises(ScenarioError) as err:
        sim.load_scenario(child)
    message = str(err.value)
    assert SECRET not in message, message
    assert str(child) in message and str(other) in message and "key 'base'" in message
    from fetch_tasks.cli import main

    assert main(["render", "--scenario", str(child), "--out", str(tmp_path / "o")]) == 2
    assert SECRET not in capsys.readouterr().err


def test_a_typo_in_a_base_file_is_still_named(tmp_path):
    (tmp_path / "base.yaml").write_text("name: b\nsunn: {elevation_deg: 40}\n")
    child = tmp_path / "child.yaml"
    child.write_text("name: child\nbase: base.yaml\n")
    with pytest.raises(ScenarioError, match=r"base\.yaml: unknown key 'sunn' \(did you mean "
                                            r"'sun'\?\)"):
        sim.load_scenario(child)
