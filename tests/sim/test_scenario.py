"""Scenario files: every shipped one validates; every kind of bad input explains itself."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim
from sim.errors import ScenarioError
from sim.scenario import load_suite

REQUIRED = {"nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast"}


def test_shipped_scenarios_and_default_suite():
    assert REQUIRED <= set(sim.available_scenarios())
    suite = load_suite("default")
    assert {s.name for s in suite} == REQUIRED
    for name in sim.available_scenarios():
        assert sim.load_scenario(name).name == name


def test_presets_and_inheritance():
    nominal = sim.load_scenario("nominal")
    high = sim.load_scenario("high_mast")
    assert nominal.navcam.resolved() == {"height_m": 1.0, "baseline_m": 0.20, "tilt_deg": 35.0}
    assert high.navcam.resolved()["height_m"] == 2.0
    assert high.navcam.resolved()["baseline_m"] == 0.40
    assert sim.load_scenario("low_sun").sun.elevation_deg == (5.0, 15.0)
    dusty = sim.load_scenario("dusty")
    assert dusty.tubes.burial == (0.2, 0.6)
    assert dusty.terrain == nominal.terrain  # only what it is about changes
    assert sim.load_scenario("multi_tube").tubes.count == (3, 5)


def _write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "expect"), [
    ("name: x\ntubes:\n  dusty: 0.5\n", ["'tubes.dusty'", "allowed keys in tubes:", "dust",
                                          "burial", "occlusion"]),
    ("name: x\nsunn: {}\n", ["'sunn'", "allowed keys in the top level:", "sun"]),
    ("name: x\ntubes:\n  count: three\n", ["'tubes.count'", "expected an integer or [min, max]"]),
    ("name: x\nnavcam:\n  width: 12.5\n", ["'navcam.width'"]),
    ("name: x\nnavcam:\n  width: true\n", ["'navcam.width'"]),
    ("name: x\nsun:\n  elevation_deg: [40, 20]\n", ["'sun.elevation_deg'", "min > max"]),
    ("name: x\nsun:\n  elevation_deg: [-5, 20]\n",
     ["'sun.elevation_deg'", "outside the allowed [1, 90]"]),
    ("name: x\ntubes:\n  dust: [0.1, 1.5]\n", ["'tubes.dust'", "[0, 1]"]),
    ("name: x\nnavcam:\n  preset: medium\n", ["'navcam.preset'", "'low'", "'high'"]),
    ("name: x\nnavcam:\n  height_m: 9\n",
     ["'navcam.height_m'", "allowed: a number >= 0.6 and <= 3.0"]),
    ("name: x\nterrain:\n  x_range_m: [3, 3]\n", ["'terrain.x_range_m'", "start < end"]),
    ("name: x\ntubes:\n  count: [1.5, 2]\n", ["'tubes.count'", "integers"]),
    ("name: x\nsun:\n  azimuth_deg: .nan\n", ["'sun.azimuth_deg'", "finite"]),
    ("- just\n- a list\n", ["top level must be a mapping"]),
    ("name: x\ntubes: [1, 2\n", ["not valid YAML", "line"]),
    ("name: x\nbase: nowhere\n", ["key 'base'", "unknown scenario 'nowhere'", "nominal"]),
])
def test_bad_scenario_names_file_key_and_allowed(tmp_path, text, expect):
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        sim.load_scenario(path)
    message = str(err.value)
    assert str(path) in message
    for fragment in expect:
        assert fragment in message, message


def test_missing_files_and_unknown_names(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        sim.load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="unknown scenario 'lunar'.*Shipped scenarios: dusty"):
        sim.load_scenario("lunar")
    with pytest.raises(ScenarioError, match="unknown suite 'nightly'"):
        load_suite("nightly")


def test_inheritance_cycle_is_reported(tmp_path):
    a = _write(tmp_path, "name: a\nbase: b.yaml\n", "a.yaml")
    _write(tmp_path, "name: b\nbase: a.yaml\n", "b.yaml")
    with pytest.raises(ScenarioError, match="cycle"):
        sim.load_scenario(a)


def test_suite_with_bad_entry_names_suite_and_entry(tmp_path):
    suite = _write(tmp_path, "name: s\nscenarios: [nominal, lunar]\n", "s.yaml")
    with pytest.raises(ScenarioError, match=r"s\.yaml: key 'scenarios': entry 'lunar'"):
        load_suite(suite)


def test_scene_that_cannot_be_realised_fails_before_building(tmp_path):
    path = _write(tmp_path, "name: crowded\ntubes:\n  count: 8\n  region_x_m: [1.2, 1.25]\n"
                  "  region_y_m: [0, 0.05]\n")
    with pytest.raises(sim.SceneBuildError, match="cannot place tube"):
        sim.build_scene(sim.load_scenario(path), 0)


_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-1000, 1000), st.floats(allow_nan=True),
    st.text(max_size=8), st.lists(st.floats(-100, 100), max_size=3),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=2))
_KEYS = st.sampled_from([
    ("sun", "elevation_deg"), ("sun", "azimuth_deg"), ("tubes", "count"), ("tubes", "dust"),
    ("tubes", "burial"), ("tubes", "region_x_m"), ("navcam", "preset"), ("navcam", "width"),
    ("terrain", "roughness_m"), ("terrain", "x_range_m"), ("rocks", "size_m"),
    ("render", "shadow_size"), ("tubes", "geometry"), ("terrain", "ripples"), ("bogus", "key"),
])


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(_KEYS, _VALUES), min_size=1, max_size=3))
def test_any_edit_either_validates_or_explains(tmp_path, edits):
    data: dict = {"name": "fuzz", "base": "nominal"}
    for (section, key), value in edits:
        data.setdefault(section, {})
        if isinstance(data[section], dict):
            data[section][key] = value
    path = tmp_path / "fuzz.yaml"
    path.write_text(yaml.safe_dump(data))
    try:
        sim.load_scenario(path)
    except ScenarioError as exc:
        message = str(exc)
        assert str(path) in message
        assert "key '" in message or "not valid YAML" in message
        assert "Traceback" not in message


def test_the_fast_render_profile_coarsens_the_scene_and_keeps_what_is_coarser(tmp_path):
    from sim.scenario import FAST_PROFILE, override

    full = sim.load_scenario("nominal")
    assert full.render.profile == "full" and full.render.shadow_size == 4096
    fast = override(full, {"render.profile": "fast"})
    assert (fast.render.shadow_size, fast.render.msaa_samples) == (1024, 0)
    assert (fast.terrain.resolution_m, fast.terrain.texture_px) == (0.06, 1024)
    assert fast.terrain.detail_texture_px == full.terrain.detail_texture_px  # the workspace's
    assert fast.name == full.name and fast.rocks == full.rocks  # the same draws per seed
    assert override(fast, {"render.profile": "fast"}) == fast  # applied twice: the same
    assert set(FAST_PROFILE) == {"render.shadow_size", "render.msaa_samples",
                                 "terrain.resolution_m", "terrain.texture_px"}
    # A file's coarser value is kept; the profile is read from the file as well.
    path = tmp_path / "coarse.yaml"
    path.write_text("base: nominal\nname: coarse\nrender: {profile: fast, shadow_size: 512}\n"
                    "terrain: {resolution_m: 0.1}\n")
    coarse = sim.load_scenario(path)
    assert (coarse.render.shadow_size, coarse.terrain.resolution_m) == (512, 0.1)
    assert coarse.terrain.texture_px == 1024
    with pytest.raises(ScenarioError, match=r"render.profile.*'full', 'fast'"):
        override(full, {"render.profile": "quick"})
