"""PPO-Lagrangian on the shared batched env: the safety cost against a limit.

The limit is held with a learned multiplier.

The constrained problem is ``max J_r  s.t.  J_c <= d``, with ``J_c`` the expected cost
per episode of one agent (``infos["cost"]``, summed over its steps) and ``d`` the
``cost_limit`` (0 by default: no envelope left, no collision, no lost link). Its
Lagrangian ``J_r - lambda (J_c - d)`` is optimized by PPO on the penalized reward
``(r - lambda c) / (1 + lambda)`` (the ``1 / (1 + lambda)`` keeps the reward's scale as
``lambda`` grows), one critic on that reward, while ``lambda >= 0`` ascends the dual by
projected gradient steps after every rollout::

    lambda <- max(0, lambda + lr_lambda * (J_c_hat - d))

``J_c_hat`` is the rollout's mean cost per agent-step times the episode length
(``max_cycles``): every step of the rollout counts, so the estimate needs no finished
episode. (A second critic for the cost, as in Safety Gym's PPO-Lagrangian, is the
variant not built here; see the README's baselines.)
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnvWrapper

__all__ = ["LagrangianVecEnv", "multiplier_callback"]


class LagrangianVecEnv(VecEnvWrapper):
    """A :class:`SharedPolicyVecEnv` with reward ``(r - lambda c) / (1 + lambda)``.

    Parameters
    ----------
    venv : SharedPolicyVecEnv
        The env (possibly inside VecMonitor, which then logs the true reward).
    cost_limit : float
        ``d``: allowed cost per episode per agent (>= 0).
    lr_lambda : float
        Step size of the multiplier's ascent (> 0).
    lambda_init : float
        The multiplier at the start (>= 0).

    Raises
    ------
    ValueError
        If a value is not finite or below its bound (``lr_lambda`` must be > 0).
    """

    def __init__(self, venv, cost_limit=0.0, lr_lambda=0.05, lambda_init=0.0):
        for name, v, low in (
            ("cost_limit", cost_limit, 0.0),
            ("lambda_init", lambda_init, 0.0),
            ("lr_lambda", lr_lambda, 0.0),
        ):
            if not np.isfinite(float(v)) or float(v) < low or (name == "lr_lambda" and v <= 0):
                raise ValueError(f"{name} must be a finite number >= {low}, got {v!r}")
        super().__init__(venv)
        self.cost_limit = float(cost_limit)
        self.lr_lambda = float(lr_lambda)
        self.multiplier = float(lambda_init)
        self._env = venv.unwrapped  # the SharedPolicyVecEnv: its last_costs
        self._cost_sum = 0.0
        self._count = 0

    def reset(self):
        """SB3 VecEnv.reset: the wrapped env's.

        Returns
        -------
        ndarray, shape (num_envs, size)
            The first observations.
        """
        return self.venv.reset()

    def step_wait(self):
        """SB3 VecEnv.step_wait: the wrapped env's step, its reward penalized by the cost.

        The step's costs are added to the running sum of :meth:`episode_cost_estimate`.

        Returns
        -------
        obs : ndarray, shape (num_envs, size)
            The observations.
        rewards : ndarray of float32, shape (num_envs,)
            ``(r - lambda c) / (1 + lambda)`` with the current multiplier.
        dones : ndarray of bool, shape (num_envs,)
            As the wrapped env's.
        infos : list of dict
            As the wrapped env's.
        """
        obs, rew, done, infos = self.venv.step_wait()
        cost = self._env.last_costs.reshape(-1)
        self._cost_sum += float(cost.sum())
        self._count += cost.size
        lam = self.multiplier
        return obs, ((rew - lam * cost) / (1.0 + lam)).astype(np.float32), done, infos

    def episode_cost_estimate(self) -> float:
        """``J_c_hat`` since the last update: mean cost per agent-step times ``max_cycles``.

        Returns
        -------
        float
            The estimated cost per episode per agent; 0 before any step.
        """
        if self._count == 0:
            return 0.0
        return self._cost_sum / self._count * self._env.max_cycles

    def update_multiplier(self) -> float:
        """One projected ascent step on ``lambda``; returns the ``J_c_hat`` it used.

        ``lambda <- max(0, lambda + lr_lambda * (J_c_hat - d))``; the cost sum restarts.

        Returns
        -------
        float
            :meth:`episode_cost_estimate` before the step.
        """
        jc = self.episode_cost_estimate()
        self.multiplier = max(0.0, self.multiplier + self.lr_lambda * (jc - self.cost_limit))
        self._cost_sum, self._count = 0.0, 0
        return jc


def multiplier_callback(env: LagrangianVecEnv):
    """An SB3 callback: the dual step after every rollout, logged as ``lagrangian/*``.

    Parameters
    ----------
    env : LagrangianVecEnv
        The training env whose multiplier is updated.

    Returns
    -------
    stable_baselines3.common.callbacks.BaseCallback
        Calls :meth:`LagrangianVecEnv.update_multiplier` at each rollout's end and logs
        ``lagrangian/episode_cost`` and ``lagrangian/multiplier``.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class Multiplier(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            jc = env.update_multiplier()
            self.logger.record("lagrangian/episode_cost", jc)
            self.logger.record("lagrangian/multiplier", env.multiplier)

    return Multiplier()
