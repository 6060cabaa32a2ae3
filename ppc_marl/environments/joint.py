"""The centralized Gymnasium view of the formation task (``ppc_marl/Formation-v0``)."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from ..scenario import Scenario
from .parallel import FormationParallelEnv

__all__ = ["FormationJointEnv"]


class FormationJointEnv(gymnasium.Env):
    """Centralized Gymnasium view of the formation task (``ppc_marl/Formation-v0``).

    Joint observation ``(N * size,)`` (agent-major concatenation of the local
    observations) to joint action ``(N * 6,)``; reward: the team mean of the agents'
    rewards; ``terminated`` / ``truncated``: the team's; ``info["cost"]``: the team's
    total cost, ``info["agents"]``: every agent's info. Arguments as the ParallelEnv.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(self, scenario: str | Scenario = "default", **kwargs):
        self.par_env = FormationParallelEnv(scenario, **kwargs)
        par = self.par_env
        self.render_mode = par.render_mode
        n = par.scenario.n_agents
        size = par.layout.size
        self.observation_space = spaces.Box(-np.inf, np.inf, (n * size,), dtype=par.obs_dtype)
        self.action_space = spaces.Box(
            np.tile(par._low, n), np.tile(par._high, n), dtype=np.float32
        )
        self._n = n

    @property
    def scenario(self) -> Scenario:
        return self.par_env.scenario

    def _joint(self, obs: dict) -> np.ndarray:
        return np.concatenate([obs[a] for a in self.par_env.possible_agents])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        return self._joint(obs), {"agents": infos}

    def step(self, action):
        a = np.asarray(action)
        if a.shape != (self._n * 6,):
            raise ValueError(f"action must have shape ({self._n * 6},), got {a.shape}")
        acts = {name: a[6 * i : 6 * i + 6] for i, name in enumerate(self.par_env.agents)}
        obs, rew, term, trunc, infos = self.par_env.step(acts)
        reward = float(np.mean(list(rew.values())))
        info = {"cost": float(sum(i["cost"] for i in infos.values())), "agents": infos}
        reasons = {i["termination_reason"] for i in infos.values()} - {None}
        if reasons:
            info["termination_reason"] = reasons.pop()
        return self._joint(obs), reward, bool(any(term.values())), bool(any(trunc.values())), info

    def render(self):
        return self.par_env.render()

    def close(self):
        self.par_env.close()
