"""The suite checks every shipped scenario (``envs/``) through the package's pytest plugin.

Run as a whole (``python -m pytest`` with no path, or the ``tests`` folder), the suite adds
``--ppc-marl envs`` unless paths were given, so every shipped scenario gets its
``validate``, ``closed_loop`` and ``env[...]`` items; running one test file does not.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENVS = ROOT / "envs"
TESTS = ROOT / "tests"


def pytest_configure(config) -> None:
    if config.getoption("ppc_marl_paths", default=None) is None:
        raise RuntimeError(
            "the ppc_marl pytest plugin is not loaded: install the package (pip install '.[test]')"
        )
    whole_suite = all(Path(a).resolve() in (ROOT, TESTS) for a in config.args)
    if whole_suite and not config.getoption("ppc_marl_paths"):
        config.option.ppc_marl_paths = [str(ENVS)]
        # the env checks' episodes: paper_n4 runs 10,000 periods, random_n100 has 100 agents
        if config.getoption("ppc_marl_env_cycles") == 1000:
            config.option.ppc_marl_env_cycles = 200
