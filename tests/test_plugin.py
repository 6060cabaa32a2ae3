"""The pytest plugin: scenario files become test items (checked with pytest's pytester)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from _ppc_marl_pytestplugin import ENV_GROUPS

pytest_plugins = ["pytester"]
ROOT = Path(__file__).resolve().parents[1]

GOOD = """\
extends = "default"
name = "good"
n_agents = 3

[simulation]
duration = 0.4
"""
BROKEN = """\
extends = "default"
name = "broken"
n_agents = 3

[agents]
radius = -0.5
"""
FAST = ["--ppc-marl-episodes", "1", "--ppc-marl-env-cycles", "10"]


@pytest.fixture(autouse=True)
def _this_checkout_first(monkeypatch):
    # pytester's subprocesses run in a temporary folder: import this checkout's sources
    monkeypatch.setenv("PYTHONPATH", str(ROOT))


@pytest.fixture
def scenarios(pytester):
    folder = pytester.mkdir("scenarios")
    (folder / "good.toml").write_text(GOOD)
    (folder / "broken.toml").write_text(BROKEN)
    return folder


def test_a_folder_of_one_good_and_one_broken_scenario(pytester, scenarios):
    result = pytester.runpytest_subprocess(
        "--ppc-marl", str(scenarios), *FAST, "-p", "no:cacheprovider"
    )
    # good: validate, closed_loop and every env group pass; broken: validate fails, the rest skip
    result.assert_outcomes(passed=2 + len(ENV_GROUPS), failed=1, skipped=1 + len(ENV_GROUPS))
    text = result.stdout.str()
    assert "broken.toml [validate]" in text and "radius" in text
    assert "Traceback" not in text and "pytest_plugin.py" not in text


def test_a_single_file_and_the_failure_of_a_contract(pytester, scenarios):
    result = pytester.runpytest_subprocess(
        "--ppc-marl", str(scenarios / "good.toml"), *FAST, "-p", "no:cacheprovider", "-v"
    )
    result.assert_outcomes(passed=2 + len(ENV_GROUPS))
    for g in ENV_GROUPS:
        assert f"good.toml::env[{g}]" in result.stdout.str() or f"env[{g}]" in result.stdout.str()


def test_the_fixture_checks_what_a_test_builds(pytester):
    pytester.makepyfile(
        textwrap.dedent(
            """
            import ppc_marl

            def test_good(formation_check):
                scn = ppc_marl.load_scenario("default", n_agents=3, duration=0.4)
                formation_check(scn, episodes=1, env_cycles=10)

            def test_env(formation_check):
                formation_check(ppc_marl.parallel_env("default", max_cycles=10),
                                groups=["reward", "spaces"])

            def test_broken(formation_check):
                formation_check("no/such/file.toml")
            """
        )
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, failed=1)
    text = result.stdout.str()
    assert "scenario did not load" in text and "no/such/file.toml" in text


def test_the_plugin_is_a_pytest11_entry_point():
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="pytest11") if e.name == "ppc_marl"]
    assert ep.value == "_ppc_marl_pytestplugin"


def test_the_plugins_groups_are_the_checkers():
    from ppc_marl.checker import ENV_GROUPS as CHECKER_GROUPS

    assert ENV_GROUPS == CHECKER_GROUPS


def test_without_the_option_the_plugin_imports_nothing_heavy(pytester):
    pytester.makepyfile(
        """
        import sys

        def test_nothing_heavy_was_imported(request):
            assert request.config.pluginmanager.has_plugin("ppc_marl")  # the plugin is loaded
            heavy = [m for m in ("ppc_marl", "numba", "numpy", "gymnasium") if m in sys.modules]
            assert heavy == []
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-p", "no:hypothesispytest")
    result.assert_outcomes(passed=1)
