"""The centralized Gymnasium view of the formation task (``ppc_marl/Formation-v2``)."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from ..scenario import Scenario
from .parallel import FormationParallelEnv

__all__ = ["FormationJointEnv"]


class FormationJointEnv(gymnasium.Env):
    """Centralized Gymnasium view of the formation task (``ppc_marl/Formation-v2``).

    ``Formation-v2`` is the ParallelEnv's ``formation_v2`` (fixed-size observations;
    ``v1``: its ``v1`` ones, ``v0``: its ``v0`` ones).

    Joint observation ``(N * size,)`` (agent-major concatenation of the local
    observations) to joint action ``(N * 6,)``; reward: the team mean of the agents'
    rewards; ``terminated`` / ``truncated``: the team's; ``info["cost"]``: the team's
    total cost, ``info["agents"]``: every agent's info. Arguments as the ParallelEnv.

    Parameters
    ----------
    scenario : str or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    **kwargs
        Env options and scenario overrides, as :class:`FormationParallelEnv`.

    Raises
    ------
    TypeError, ValueError
        As :class:`FormationParallelEnv` for an unknown or invalid argument.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(self, scenario: str | Scenario = "default", **kwargs):
        self.par_env = FormationParallelEnv(scenario, **kwargs)
        par = self.par_env
        self.render_mode = par.render_mode
        n = par.scenario.n_agents
        size = par.layout.size
        self.observation_space = spaces.Box(-np.inf, np.inf, (n * size,), dtype=par.obs_dtype)
        box = par.action_space(par.possible_agents[0])  # every agent's is the same
        self.action_space = spaces.Box(np.tile(box.low, n), np.tile(box.high, n), dtype=np.float32)
        self._n = n

    @property
    def scenario(self) -> Scenario:
        """The wrapped ParallelEnv's :class:`~ppc_marl.scenario.Scenario`."""
        return self.par_env.scenario

    def _joint(self, obs: dict) -> np.ndarray:
        return np.concatenate([obs[a] for a in self.par_env.possible_agents])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Gymnasium Env.reset: start an episode of the team.

        Parameters
        ----------
        seed : int, optional
            Seeds ``np_random`` and the episode, as :meth:`FormationParallelEnv.reset`.
        options : dict, optional
            As :meth:`FormationParallelEnv.reset` (``"initial_state"``).

        Returns
        -------
        observation : ndarray, shape (N * layout.size,)
            The joint observation: the agents' local observations, agent-major.
        info : dict
            ``{"agents": infos}``, every agent's reset info.
        """
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        return self._joint(obs), {"agents": infos}

    def step(self, action):
        """Gymnasium Env.step: advance the team by one control period.

        Parameters
        ----------
        action : array_like, shape (N * 6,)
            The joint action, agent-major: entries ``6 i`` to ``6 i + 5`` are agent ``i``'s
            action, as in :meth:`FormationParallelEnv.step`.

        Returns
        -------
        observation : ndarray, shape (N * layout.size,)
            The joint observation.
        reward : float
            The team mean of the agents' rewards.
        terminated, truncated : bool
            The team's (all agents finish together).
        info : dict
            ``cost`` (float, the team's total), ``termination_code`` (int, 0 while the
            episode goes on; names in ``ppc_marl.REASONS``) and ``agents`` (every agent's
            info).

        Raises
        ------
        ValueError
            If ``action`` has the wrong shape or an agent's part is invalid.
        RuntimeError
            After the episode ended (call ``reset()``).
        """
        a = np.asarray(action)
        if a.shape != (self._n * 6,):
            raise ValueError(f"action must have shape ({self._n * 6},), got {a.shape}")
        acts = {name: a[6 * i : 6 * i + 6] for i, name in enumerate(self.par_env.agents)}
        obs, rew, term, trunc, infos = self.par_env.step(acts)
        reward = float(np.mean(list(rew.values())))
        info = {
            "cost": float(sum(i["cost"] for i in infos.values())),
            "termination_code": max(i["termination_code"] for i in infos.values()),
            "agents": infos,
        }
        return self._joint(obs), reward, bool(any(term.values())), bool(any(trunc.values())), info

    def render(self):
        """Gymnasium Env.render: the ParallelEnv's frame (:meth:`FormationParallelEnv.render`).

        Returns
        -------
        ndarray or None
            The (height, width, 3) uint8 frame with ``render_mode="rgb_array"``, else None.
        """
        return self.par_env.render()

    def close(self):
        """Gymnasium Env.close: close the wrapped ParallelEnv."""
        self.par_env.close()
