"""check_env on every shipped scenario and on envs that break one contract each;
check_scenario and ``ppc-marl check`` on scenario files.
"""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl
from ppc_marl.checker import EnvCheckError, check_scenario
from ppc_marl.cli import main as cli_main
from ppc_marl.core.records import X_P, X_V
from ppc_marl.environments.parallel import FormationParallelEnv

# every shipped scenario is checked by the plugin (tests/conftest.py adds --ppc-marl envs)


def test_check_env_runs_the_groups_asked_and_names_them():
    env = ppc_marl.parallel_env("star_n5", max_cycles=30)
    summary = ppc_marl.check_env(env, groups=["reward", "locality"])
    assert set(summary) == {"scenario", "reward", "locality"}
    assert "30 steps" in summary["reward"] and "pairs checked" in summary["locality"]
    with pytest.raises(ValueError, match=r"unknown group\(s\) \['rewards'\].*'reward'"):
        ppc_marl.check_env(env, groups=["rewards"])


def test_check_env_accepts_only_ppc_marl_envs():
    with pytest.raises(TypeError, match="FormationParallelEnv"):
        ppc_marl.check_env(object())


def test_check_env_sees_through_the_aec_form():
    aec = ppc_marl.env("star_n5", max_cycles=60)
    assert ppc_marl.check_env(aec, num_cycles=10, render=False)["scenario"] == "star_n5"


# ---------------------------------------------------------------------------- breaches
# Each env below breaks one contract by post-processing what the public reset/step of a
# correct env return (the observations are built in the compiled step, out of reach).
class EditsObservations(FormationParallelEnv):
    """Applies ``edit`` to every observation dict returned by reset and step."""

    def edit(self, obs: dict) -> dict:
        return obs

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed=seed, options=options)
        return self.edit(obs), infos

    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        return self.edit(obs), rew, term, trunc, infos


class NumpyFloatReward(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        return obs, {a: np.float64(r) for a, r in rew.items()}, term, trunc, infos


class IntegerReward(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        for a, info in infos.items():  # the terms still sum to it
            info["reward_band"] -= rew[a] - round(rew[a])
        return obs, {a: round(r) for a, r in rew.items()}, term, trunc, infos


class IntegerCost(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        for info in infos.values():
            info["cost"] = int(info["cost"])
        return obs, rew, term, trunc, infos


class TermsDoNotSum(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        for info in infos.values():
            info["reward_band"] += 0.25
        return obs, rew, term, trunc, infos


class InfiniteReward(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        if self.cycles >= 3:  # the terms sum to it: only the finite check sees it
            for info in infos.values():
                info["reward_distance"] = -np.inf
            rew = dict.fromkeys(rew, -np.inf)
        return obs, rew, term, trunc, infos


def _leak(env, obs, what: slice):
    # chain 0-1-2-3: agent_2 is no neighbour of agent_0; agent_0's second slot is padding
    o = obs["agent_0"].copy()
    o[env.layout.slot(1, "rel_p")] = env.engine.state.x[0, 2, what]
    return {**obs, "agent_0": o}


class LeaksNonNeighbourVelocity(EditsObservations):
    def edit(self, obs):
        return _leak(self, obs, slice(X_V, X_V + 3))


class LeaksNonNeighbourPosition(EditsObservations):
    def edit(self, obs):
        return _leak(self, obs, slice(X_P, X_P + 3))


class IgnoresTheSeed(FormationParallelEnv):
    _global = np.random.default_rng()

    def reset(self, seed=None, options=None):
        return super().reset(seed=int(self._global.integers(1 << 31)), options=options)


class OneSeedForAll(FormationParallelEnv):
    def reset(self, seed=None, options=None):
        return super().reset(seed=None if seed is None else 0, options=options)


class NaNLater(EditsObservations):
    def edit(self, obs):
        if self.cycles >= 150:  # past PettingZoo's short API tests
            obs = {a: np.full_like(o, np.nan) for a, o in obs.items()}
        return obs


class InfEarly(EditsObservations):
    def edit(self, obs):
        if self.cycles >= 2:  # inf is inside Box(-inf, inf): only the finite check sees it
            first = np.arange(obs["agent_0"].size) == 0
            obs = {a: np.where(first, np.inf, o).astype(o.dtype) for a, o in obs.items()}
        return obs


class NaNEarly(EditsObservations):
    def edit(self, obs):
        if self.cycles >= 2:
            obs = {a: np.full_like(o, np.nan) for a, o in obs.items()}
        return obs


class Float64Observations(EditsObservations):
    def edit(self, obs):
        return {a: o.astype(np.float64) for a, o in obs.items()}


class Float64Later(EditsObservations):
    def edit(self, obs):
        if self.cycles >= 150:  # past PettingZoo's tests: check_env's own space check
            obs = {a: o.astype(np.float64) for a, o in obs.items()}
        return obs


class NumpyBoolTermination(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        return obs, rew, {a: np.bool_(t) for a, t in term.items()}, trunc, infos


class InfoKeyOnlyLater(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        if self.cycles >= 4:
            for info in infos.values():
                info["late"] = 1.0
        return obs, rew, term, trunc, infos


class StringInfo(FormationParallelEnv):
    def step(self, actions):
        obs, rew, term, trunc, infos = super().step(actions)
        for info in infos.values():
            info["termination_code"] = "none"
        return obs, rew, term, trunc, infos


BREACHES = [
    (InfoKeyOnlyLater, r"check_env \[spaces\].*step 4.*info keys or shapes differ.*late"),
    (StringInfo, r"check_env \[spaces\].*info 'termination_code' is a str"),
    (NumpyFloatReward, r"check_env \[spaces\].*reward is float64"),
    (IntegerReward, r"check_env \[spaces\].*reward is int"),
    (IntegerCost, r"check_env \[reward\].*cost is int"),
    (TermsDoNotSum, r"check_env \[reward\].*terms sum to"),
    (InfiniteReward, r"check_env \[spaces\].*step 3.*reward"),
    (LeaksNonNeighbourVelocity, r"check_env \[locality\].*agent_0.*agent_2"),
    (LeaksNonNeighbourPosition, r"check_env \[locality\].*agent_0.*agent_2"),
    (IgnoresTheSeed, r"check_env \[determinism\]"),
    (OneSeedForAll, r"check_env \[determinism\].*different seeds"),
    (NaNLater, r"check_env \[spaces\].*step 150"),
    (InfEarly, r"check_env \[spaces\].*step 2"),
    (Float64Later, r"check_env \[spaces\].*step 150.*float64"),
    # PettingZoo's parallel_api_test sees NaN, and float64 in a float32 Box, first
    (NaNEarly, r"[Oo]bservation"),
    (Float64Observations, r"[Oo]bservation"),
    # and PettingZoo's api_test a numpy bool
    (NumpyBoolTermination, r"terminated"),
]


@pytest.mark.parametrize("cls, match", BREACHES, ids=[c.__name__ for c, _ in BREACHES])
def test_check_env_catches_breaches(cls, match):
    env = cls("default")
    assert type(env.fresh_copy()) is cls
    with pytest.raises(AssertionError, match=match):  # EnvCheckError is an AssertionError
        ppc_marl.check_env(env, num_cycles=20, render=False)


def test_breaches_raise_env_check_error():
    assert issubclass(EnvCheckError, AssertionError)
    with pytest.raises(EnvCheckError):
        ppc_marl.check_env(TermsDoNotSum("default"), num_cycles=20, render=False)


# ---------------------------------------------------------------------------- scenarios
GOOD = """
extends = "default"
name = "mine"
n_agents = 3

[simulation]
duration = 4.0
"""

# the distance envelope shrinks to +-0.05 m^2 within a fraction of a second: no
# controller acting every 20 ms on a team starting up to 0.5 m off can follow
IMPOSSIBLE = """
extends = "default"
name = "too_fast"

[envelope]
rho_p_inf = 0.05
l_p = 20.0

[simulation]
duration = 2.0
"""

INVALID = """
extends = "default"
name = "typo"

[envelope]
rho_p_infinity = 1.0
"""


@pytest.fixture
def toml_files(tmp_path):
    out = {}
    for key, text in (("good", GOOD), ("impossible", IMPOSSIBLE), ("invalid", INVALID)):
        path = tmp_path / f"{key}.toml"
        path.write_text(text)
        out[key] = str(path)
    return out


def test_check_scenario_on_toml_files(toml_files):
    report = check_scenario(toml_files["good"], episodes=3, seed=0)
    assert "N=3" in report and "held every envelope" in report
    with pytest.raises(ValueError, match=r"episode \d+.*distance envelope"):
        check_scenario(toml_files["impossible"], episodes=2, seed=0)
    with pytest.raises(ValueError, match="rho_p_infinity"):
        check_scenario(toml_files["invalid"])
    with pytest.raises(ValueError, match="episodes"):
        check_scenario(toml_files["good"], episodes=0)


def test_cli_check_exit_codes(toml_files, capsys):
    assert cli_main(["check", toml_files["good"]]) == 0
    assert "ok" in capsys.readouterr().out
    assert cli_main(["check", toml_files["impossible"]]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "envelope" in out
    assert cli_main(["check", toml_files["invalid"]]) == 1
    # one failure among several fails the command
    assert cli_main(["check", toml_files["good"], toml_files["impossible"]]) == 1
