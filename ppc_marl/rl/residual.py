"""Residual learning on top of PPC: ``a = clip(a_ppc(obs) + beta * clip(a_rl, -1, 1), -1, 1)``.

The learned part is bounded by ``beta`` (a fraction of the actuator limits), so to the
closed loop it is a bounded disturbance in the sense of the paper's theorem: PPC's
envelope guarantee should survive it (``ppc-marl evaluate`` checks that it does).
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnvWrapper

from ..policies import PPCPolicy

__all__ = ["ResidualVecEnv", "residual_action"]


def residual_action(a_ppc: np.ndarray, a_rl: np.ndarray, beta: float) -> np.ndarray:
    """``clip(a_ppc + beta * clip(a_rl, -1, 1), -1, 1)``, elementwise (float32).

    Parameters
    ----------
    a_ppc : array_like
        PPC's normalized actions.
    a_rl : array_like
        The learned residual, broadcastable to ``a_ppc``'s shape; clipped to [-1, 1].
    beta : float
        The residual's bound, as a fraction of the actuator limits.

    Returns
    -------
    float32 array
        The combined action, in [-1, 1].

    Examples
    --------
    >>> from ppc_marl.rl.residual import residual_action
    >>> residual_action([0.5, 0.95], [2.0, 1.0], 0.2).tolist()
    [0.699999988079071, 1.0]
    """
    a = np.asarray(a_ppc, dtype=np.float64) + beta * np.clip(np.asarray(a_rl, np.float64), -1, 1)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class ResidualVecEnv(VecEnvWrapper):
    """Wrap a :class:`SharedPolicyVecEnv`: the agent's action is PPC's plus a bounded residual.

    Parameters
    ----------
    venv : SharedPolicyVecEnv
        The env (possibly inside VecMonitor).
    beta : float in (0, 1]
        Bound of the residual as a fraction of the actuator limits.

    Raises
    ------
    ValueError
        If ``beta`` is not in (0, 1].
    """

    def __init__(self, venv, beta: float = 0.2):
        if not 0 < float(beta) <= 1:
            raise ValueError(f"beta must be in (0, 1], got {beta}")
        super().__init__(venv)
        self.beta = float(beta)
        self.ppc = PPCPolicy(venv.unwrapped if hasattr(venv, "unwrapped") else venv)
        self._obs = None

    def reset(self):
        """SB3 VecEnv.reset: the wrapped env's (its observations kept for PPC).

        Returns
        -------
        ndarray, shape (num_envs, size)
            The first observations.
        """
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions) -> None:
        """SB3 VecEnv.step_async: PPC's action on the last observations plus the residual.

        Parameters
        ----------
        actions : (num_envs, 6) array
            The learned residuals (:func:`residual_action`'s ``a_rl``).
        """
        a_ppc, _ = self.ppc.predict(self._obs)
        self.venv.step_async(residual_action(a_ppc, actions, self.beta))

    def step_wait(self):
        """SB3 VecEnv.step_wait: the wrapped env's (its observations kept for PPC).

        Returns
        -------
        obs, rewards, dones, infos
            As the wrapped env's.
        """
        obs, rew, done, infos = self.venv.step_wait()
        self._obs = obs
        return obs, rew, done, infos
