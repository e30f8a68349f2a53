"""Estimators users bring (fetch_tasks.plugins): found, checked before a run, and an
estimator that raises makes only its episode an error."""

from __future__ import annotations

import json
import textwrap

import pytest

from fetch_tasks.cli import main
from fetch_tasks.plugins import EstimatorPluginError, check_estimator, installed, load_estimator

PLUGIN = textwrap.dedent('''
    class Estimator:
        """An estimator that sees nothing."""
        wrist_looks = 1
        def estimate(self, observation):
            return []

    class Raising:
        def estimate(self, observation):
            raise RuntimeError("the plug-in broke on purpose")

    class NoEstimate:
        pass

    class TooManyLooks(Estimator):
        wrist_looks = 5

    def make():
        """Sees nothing, on purpose."""
        return Estimator()

    def make_raising():
        return Raising()

    def make_wrong():
        return NoEstimate()

    def make_too_many_looks():
        return TooManyLooks()

    def make_fails():
        raise OSError("no weights here")

    not_a_function = 3
''')


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    (tmp_path / "fb_test_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "fb_test_plugin"


def test_the_built_ins_are_listed_first():
    names = [p.name for p in installed()]
    assert names[:2] == ["learned", "oracle"]


def test_a_module_function_loads_and_is_checked(plugin_module):
    est = load_estimator(f"{plugin_module}:make")
    assert est.estimate(None) == [] and est.wrist_looks == 1


@pytest.mark.parametrize("attr, reason, words", [
    ("make_wrong", "wrong_type", "has no estimate(observation) method"),
    ("make_too_many_looks", "wrong_type", "wrist_looks 5"),
    ("make_fails", "factory_raised", "OSError: no weights here"),
    ("not_a_function", "not_callable", "is not callable"),
    ("missing", "no_attribute", "has no 'missing'"),
])
def test_a_bad_plugin_is_refused_with_its_reason(plugin_module, attr, reason, words):
    with pytest.raises(EstimatorPluginError) as info:
        load_estimator(f"{plugin_module}:{attr}")
    assert info.value.reason == reason and words in str(info.value)


def test_an_unknown_name_lists_what_is_installed():
    with pytest.raises(EstimatorPluginError) as info:
        load_estimator("no_such_estimator")
    assert info.value.reason == "not_found" and "learned, oracle" in str(info.value)
    with pytest.raises(EstimatorPluginError) as info:
        load_estimator("no_such_module_xyz:make")
    assert info.value.reason == "import"


def test_check_estimator_accepts_the_learned_interface_shape():
    class Near:
        def estimate(self, observation):
            return []

        def estimate_near(self, observation, prior):
            return []

    assert isinstance(check_estimator(Near()), Near)


def test_run_refuses_a_bad_plugin_before_the_first_episode(plugin_module, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "--estimator", f"{plugin_module}:make_wrong", "--scenario", "nominal",
                 "--episodes", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert f"--estimator {plugin_module}:make_wrong" in err and "docs/estimators.md" in err
    code = main(["run", "--estimator", "nope", "--out", str(out)])
    assert code == 2 and "fetchbench estimators" in capsys.readouterr().err
    code = main(["run", "--estimator", f"{plugin_module}:make", "--oracle-noise", "1,1",
                 "--out", str(out)])
    assert code == 2 and "--oracle-noise applies to --estimator oracle only" in \
        capsys.readouterr().err


@pytest.mark.renderer
def test_a_raising_plugin_makes_its_episodes_errors_and_the_run_goes_on(plugin_module,
                                                                        tmp_path):
    out = tmp_path / "run"
    code = main(["run", "--estimator", f"{plugin_module}:make_raising", "--scenario",
                 "nominal", "--episodes", "2", "--seed", "100000", "--workers", "1",
                 "--out", str(out)])
    assert code == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in records] == [100000, 100001]
    assert all(r["failure"] == "error" and r["estimator"] == f"{plugin_module}:make_raising"
               for r in records)
    assert "the plug-in broke on purpose" in records[0]["detail"]
    assert "RuntimeError" in records[0]["traceback"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenarios"]["all"]["failures"] == {"error": 2}


def test_estimators_lists_the_built_ins(capsys):
    assert main(["estimators"]) == 0
    text = capsys.readouterr().out
    assert "learned" in text and "oracle" in text and "built-in" in text
