"""Policies that act from observations only: PPC (the reference), the gradient baseline,
zero and random.

Each agent's action comes from that agent's observation alone plus the controller's own
design constants (envelope rates, gains, actuator limits), which the paper transmits
off-line; never from masses, inertias or disturbances.

Every policy offers

* ``act(obs_dict) -> action_dict`` for the PettingZoo env,
* ``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, None)``
  for batched arrays ``(R, obs_size)`` (SB3 style); row ``r`` is agent ``r % N`` (the
  shared-policy VecEnv's agent-major order), or a joint ``(N * obs_size,)`` vector.

Actions are float32, or float64 when the observations are (``obs_dtype=np.float64``):
then PPC through the env reproduces ``simulate(..., method="zoh")`` to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .controllers.gradient import gradient_agent_law, pack_gains
from .controllers.ppc import ppc_desired_velocity, ppc_velocity_law, rho_v0_agent
from .envelopes import rho_exp
from .observation import SLOT_SIZE

__all__ = ["PPCPolicy", "GradientPolicy", "ZeroPolicy", "RandomPolicy", "ppc_actions_from_obs"]


@njit(cache=True)
def _gather(o, own, n_slots, rel_p, eq, e_p, d2, c_col, c_con, rho_p, rho_q):
    ns = 0
    for s in range(n_slots):
        base = own + s * SLOT_SIZE
        if o[base] > 0.5:
            for c in range(3):
                rel_p[ns, c] = o[base + 1 + c]
                eq[ns, c] = o[base + 4 + c]
            d2[ns] = o[base + 7] * o[base + 7]
            e_p[ns] = o[base + 8]
            rho_p[ns] = o[base + 13]
            rho_q[ns] = o[base + 14]
            c_col[ns] = o[base + 15]
            c_con[ns] = o[base + 16]
            ns += 1
    return ns


@njit(cache=True)
def ppc_actions_from_obs(
    obs: np.ndarray,
    own: int,
    n_slots: int,
    agent_of_row: np.ndarray,
    agent_f: np.ndarray,
    rho_v0: np.ndarray,
    gain: float,
    offset: float,
    scale: np.ndarray,
    out: np.ndarray,
) -> None:
    """PPC's action for every row of ``obs`` (R, size), from that row alone.

    agent_f : (N, 8) ``pack_agents``; rho_v0 : (R, 6), set where ``time == 0`` (the
    episode's first observation) or still NaN; scale : (6,) actuator limits (``inf``:
    the action is the force itself); out : (R, 6) actions in ``[-1, 1]`` (or N, N m).
    """
    k = max(n_slots, 1)
    rel_p = np.zeros((k, 3))
    eq = np.zeros((k, 3))
    d2 = np.zeros(k)
    e_p = np.zeros(k)
    c_col = np.ones(k)
    c_con = np.ones(k)
    rho_p = np.ones(k)
    rho_q = np.ones(k)
    v = np.zeros(6)
    vdes = np.zeros(6)
    rho_v = np.zeros(6)
    u = np.zeros(6)
    for r in range(obs.shape[0]):
        o = obs[r]
        a = agent_of_row[r]
        ns = _gather(o, own, n_slots, rel_p, eq, e_p, d2, c_col, c_con, rho_p, rho_q)
        ppc_desired_velocity(ns, rel_p, eq, e_p, c_col, c_con, rho_p, rho_q, o[6], o[7], vdes)
        for c in range(6):
            v[c] = o[c]
        t = o[15]
        if t == 0.0 or rho_v0[r, 0] != rho_v0[r, 0]:
            rho_v0_agent(v, vdes, gain, offset, rho_v0[r])
        for c in range(6):
            rho_v[c] = rho_exp(t, rho_v0[r, c], agent_f[a, 2 + c], agent_f[a, 1])
        ppc_velocity_law(v, vdes, rho_v, agent_f[a, 0], u)
        for c in range(6):
            if math.isinf(scale[c]):
                out[r, c] = u[c]
            else:
                out[r, c] = min(1.0, max(-1.0, u[c] / scale[c]))


@njit(cache=True)
def gradient_actions_from_obs(obs, own, n_slots, gains, scale, out):
    """The gradient baseline's action for every row of ``obs`` (R, size)."""
    k = max(n_slots, 1)
    rel_p = np.zeros((k, 3))
    eq = np.zeros((k, 3))
    d2 = np.zeros(k)
    tmp = np.ones((5, k))
    v = np.zeros(6)
    u = np.zeros(6)
    for r in range(obs.shape[0]):
        o = obs[r]
        ns = _gather(o, own, n_slots, rel_p, eq, tmp[4], d2, tmp[0], tmp[1], tmp[2], tmp[3])
        for c in range(6):
            v[c] = o[c]
        gradient_agent_law(ns, rel_p, eq, d2, v, o[6], o[7], gains, u)
        for c in range(6):
            if math.isinf(scale[c]):
                out[r, c] = u[c]
            else:
                out[r, c] = min(1.0, max(-1.0, u[c] / scale[c]))


def _out_dtype(obs: np.ndarray):
    """Actions are float32 (the action space's dtype), float64 for float64 observations."""
    return np.float64 if obs.dtype == np.float64 else np.float32


class _ObsPolicy:
    """Shared plumbing: dict <-> rows, joint vectors, SB3-style ``predict``."""

    def __init__(self, env):
        base = getattr(env, "unwrapped", env)
        base = getattr(base, "par_env", base)  # the Gymnasium joint view wraps a ParallelEnv
        if not hasattr(base, "layout") or not hasattr(base, "scenario"):
            raise TypeError(
                f"{type(self).__name__} needs a ppc_marl environment (ParallelEnv, AEC, joint "
                f"view, FormationBatchEnv or SharedPolicyVecEnv), got {type(env).__name__}"
            )
        self.scenario = base.scenario
        self.layout = base.layout
        self.agents = list(base.possible_agents)
        self.scale = np.asarray(base.action_scale, dtype=float)
        self._n = len(self.agents)
        self._all_idx = np.arange(self._n, dtype=np.int64)

    def _rows(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def act(self, observations: dict) -> dict:
        """Actions for every agent in ``observations`` (PettingZoo dict API)."""
        names = list(observations)
        if not names:
            return {}
        if names == self.agents:
            idx = self._all_idx
        else:
            idx = np.array([self.agents.index(a) for a in names], dtype=np.int64)
        raw = np.array([observations[a] for a in names])
        acts = self._compute(raw.astype(np.float64), idx).astype(_out_dtype(raw))
        return dict(zip(names, acts, strict=True))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style: ``(R, size)`` rows (row r is agent ``r % N``) or one joint vector."""
        obs = np.asarray(observation, dtype=np.float64)
        size = self.layout.size
        joint = obs.ndim == 1 and obs.shape[0] == self._n * size
        rows = obs.reshape(-1, size)
        if joint:
            idx = np.arange(self._n, dtype=np.int64)
        else:
            idx = np.arange(rows.shape[0], dtype=np.int64) % self._n
        acts = self._compute(np.ascontiguousarray(rows), idx)
        out = acts.reshape(-1) if joint else acts
        return out.astype(_out_dtype(np.asarray(observation))), None

    def __call__(self, observations: dict) -> dict:
        return self.act(observations)


class PPCPolicy(_ObsPolicy):
    """The paper's protocol (``eq:vel_i_des``, ``eq:u_i``) computed from observations.

    ``rho_v(0) = rho_v0_gain |e_v(0)| + rho_v0_offset`` is set from each agent's first
    observation of an episode (``time == 0``): the policy's only internal state.
    """

    def __init__(self, env):
        super().__init__(env)
        from .controllers.ppc import pack_agents

        self.agent_f = pack_agents(self.scenario)
        self._rho_v0 = np.full((0, 6), np.nan)
        self._rows_idx = None

    def _compute(self, rows: np.ndarray, idx: np.ndarray) -> np.ndarray:
        if idx is not self._rows_idx and (
            self._rho_v0.shape[0] != rows.shape[0] or not np.array_equal(self._rows_idx, idx)
        ):
            self._rho_v0 = np.full((rows.shape[0], 6), np.nan)
            # act() passes its one all-agents index array: kept as is, later calls skip the
            # comparison; other index arrays are callers' and copied
            self._rows_idx = idx if idx is self._all_idx else idx.copy()
        out = np.empty((rows.shape[0], 6))
        s = self.scenario
        lay = self.layout
        ppc_actions_from_obs(rows, lay.own_size, lay.n_slots, idx, self.agent_f, self._rho_v0,
                             s.rho_v0_gain, s.rho_v0_offset, self.scale, out)  # fmt: skip
        return out

    def reset(self) -> None:
        """Forget ``rho_v(0)`` (it is also re-set at every observation with ``time == 0``)."""
        self._rho_v0 = np.full((0, 6), np.nan)


class GradientPolicy(_ObsPolicy):
    """The classic gradient baseline (``controllers.gradient``) from observations."""

    def __init__(self, env, **gains):
        super().__init__(env)
        self.gains = pack_gains(self.scenario, **gains)

    def _compute(self, rows, idx):
        out = np.empty((rows.shape[0], 6))
        gradient_actions_from_obs(rows, self.layout.own_size, self.layout.n_slots, self.gains,
                                  self.scale, out)  # fmt: skip
        return out


class ZeroPolicy(_ObsPolicy):
    """Zero force and torque (the team falls under gravity)."""

    def _compute(self, rows, idx):
        return np.zeros((rows.shape[0], 6))


class RandomPolicy(_ObsPolicy):
    """Uniform random actions in ``[-1, 1]`` from its own seeded generator."""

    def __init__(self, env, seed: int | None = None):
        super().__init__(env)
        self.rng = np.random.default_rng(seed)

    def _compute(self, rows, idx):
        a = self.rng.uniform(-1.0, 1.0, (rows.shape[0], 6))
        return np.where(np.isinf(self.scale), a * 0.0, a)
