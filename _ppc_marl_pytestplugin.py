"""The ppc_marl checker as a pytest plugin: scenario files become test items.

Installed with ppc_marl (the ``pytest11`` entry point ``ppc_marl``). A top-level module,
not ``ppc_marl.pytest_plugin``, so that pytest loading it does not import ``ppc_marl`` (and
numba, gymnasium, ...): it imports nothing beyond pytest until asked.

``pytest --ppc-marl PATH [PATH ...]``
    Every ``.toml`` file under the paths (files or folders) becomes a group of items:

    * ``validate``: the scenario loads (every field checked);
    * ``closed_loop``: PPC holds every envelope on seeded episodes (``check_scenario``);
    * ``env[GROUP]``: one item per contract group of ``check_env`` (``pettingzoo``,
      ``determinism``, ``spaces``, ``reward``, ``locality``), so a failure names what broke.

    A failure shows the checker's own message (the field, agent, edge or contract), not a
    traceback. When ``validate`` fails the other items of that file are skipped.
    ``--ppc-marl-episodes`` (5), ``--ppc-marl-seed`` (0) and ``--ppc-marl-env-cycles``
    (1000: the env checks' episode length, the scenario's own when shorter) are the
    defaults of ``ppc-marl check``.

The ``formation_check`` fixture runs the same checks on what a test builds in code::

    def test_my_team(formation_check):
        formation_check(my_scenario)                      # validate, closed loop, env
        formation_check(ppc_marl.parallel_env(my_scenario), groups=["reward"])
"""

from __future__ import annotations

from pathlib import Path

import pytest

__all__ = ["pytest_addoption", "formation_check"]

#: Contract groups of ``ppc_marl.checker.check_env``, one item each (a copy, so that
#: collecting imports nothing; a test holds the two equal).
ENV_GROUPS = ("pettingzoo", "determinism", "spaces", "reward", "locality")


def pytest_addoption(parser) -> None:
    """Add ``--ppc-marl PATH...`` and the options of its checks."""
    group = parser.getgroup("ppc_marl", "formation scenario checks (ppc_marl)")
    group.addoption(
        "--ppc-marl",
        action="extend",
        nargs="+",
        default=[],
        metavar="PATH",
        dest="ppc_marl_paths",
        help="check every .toml scenario file under PATH (files or folders)",
    )
    options = (
        ("episodes", 5, "seeded PPC episodes per scenario (default 5)"),
        ("seed", 0, "first seed of the checks (default 0)"),
        ("env-cycles", 1000, "episode length of the env checks, capped by the scenario's"),
    )
    for name, default, text in options:
        dest = "ppc_marl_" + name.replace("-", "_")
        group.addoption(f"--ppc-marl-{name}", type=int, default=default, dest=dest, help=text)


def _scenario_files(paths) -> list[Path]:
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.rglob("*.toml"))
        elif p.is_file():
            out.append(p)
        else:
            raise pytest.UsageError(f"--ppc-marl: no such file or folder: {p}")
    return out


@pytest.hookimpl(tryfirst=True)  # before -k / -m deselect, so they apply to these items too
def pytest_collection_modifyitems(session, config, items) -> None:
    """Append the items of every scenario file under ``--ppc-marl`` paths."""
    paths = config.getoption("ppc_marl_paths")
    if not paths:
        return
    for path in _scenario_files(paths):
        items.extend(ScenarioFile.from_parent(session, path=path.resolve()).collect())


class CheckFailure(Exception):
    """A check's own message (shown without a traceback)."""


class ScenarioFile(pytest.File):
    """One scenario file: its ``validate``, ``closed_loop`` and ``env[...]`` items."""

    def collect(self):
        self.loaded = None  # the Scenario, once ``validate`` ran
        self.load_error = None
        yield ScenarioItem.from_parent(self, name="validate", check="validate")
        yield ScenarioItem.from_parent(self, name="closed_loop", check="closed_loop")
        for g in ENV_GROUPS:
            yield ScenarioItem.from_parent(self, name=f"env[{g}]", check=g)

    def scenario(self):
        if self.loaded is None and self.load_error is None:
            from ppc_marl import load_scenario

            try:
                self.loaded = load_scenario(self.path)
            except (ValueError, TypeError, FileNotFoundError) as exc:
                self.load_error = exc
        return self.loaded


class ScenarioItem(pytest.Item):
    """One check of one scenario file."""

    def __init__(self, *, check: str, **kwargs):
        super().__init__(**kwargs)
        self.check = check

    def runtest(self) -> None:
        cfg = self.config
        scn = self.parent.scenario()
        if self.check == "validate":
            if scn is None:
                raise CheckFailure(str(self.parent.load_error))
            return
        if scn is None:
            pytest.skip("the scenario did not load (see its validate item)")
        options = ("ppc_marl_episodes", "ppc_marl_seed", "ppc_marl_env_cycles")
        _run(scn, self.check, *(cfg.getoption(o) for o in options))

    def repr_failure(self, excinfo, style=None):
        from ppc_marl.checker import EnvCheckError

        if excinfo.errisinstance((CheckFailure, EnvCheckError, ValueError, TypeError)):
            return f"{self.parent.path.name} [{self.name}]: {excinfo.value}"
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self):
        return self.parent.path, None, f"{self.parent.path.name}::{self.name}"


def _run(scn, check: str, episodes: int, seed: int, env_cycles: int) -> None:
    """One check of a loaded scenario; raises with the checker's message."""
    import contextlib
    import io

    from ppc_marl.checker import check_env, check_scenario
    from ppc_marl.environments.parallel import parallel_env

    if check == "closed_loop":
        try:
            check_scenario(scn, episodes=episodes, seed=seed)
        except ValueError as exc:
            raise CheckFailure(str(exc)) from None
        return
    env = parallel_env(scn, max_cycles=min(scn.n_steps, env_cycles))
    with contextlib.redirect_stdout(io.StringIO()):  # PettingZoo prints as it goes
        check_env(env, seed=seed, groups=[check])


class _FormationCheck:
    """Callable of the ``formation_check`` fixture (see the module docstring)."""

    def __call__(
        self, target, *, groups=None, episodes: int = 5, seed: int = 0, env_cycles: int = 1000
    ) -> None:
        from ppc_marl import FormationParallelEnv, Scenario, load_scenario

        base = getattr(target, "unwrapped", target)
        if isinstance(base, FormationParallelEnv):
            import contextlib
            import io

            from ppc_marl.checker import check_env

            with contextlib.redirect_stdout(io.StringIO()):
                check_env(base, seed=seed, groups=groups)
            return
        try:
            scn = target if isinstance(target, Scenario) else load_scenario(target)
        except (ValueError, TypeError, FileNotFoundError) as exc:
            pytest.fail(f"scenario did not load: {exc}", pytrace=False)
        for check in ("closed_loop", *ENV_GROUPS) if groups is None else groups:
            try:
                _run(scn, check, episodes, seed, env_cycles)
            except Exception as exc:  # the checker's message, as a test failure
                pytest.fail(f"{scn.name} [{check}]: {exc}", pytrace=False)


@pytest.fixture
def formation_check():
    """Run the scenario checks and the env contracts on a scenario or env built in code."""
    return _FormationCheck()
