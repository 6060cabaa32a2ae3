"""A stable-baselines3 ``VecEnv`` for parameter sharing: one entry per (copy, agent).

``SharedPolicyVecEnv("default", n_copies=1024)`` runs 1024 independent teams natively
batched in the compiled loop (no SuperSuit, no per-team Python environments).
``num_envs = n_copies * n_agents``; entry ``b * N + i`` is agent ``i`` of copy ``b``
(agent-major within a copy). A single shared policy acting on the entries is
decentralized execution: each entry's observation is that agent's local one.

Semantics (SB3's): autoreset (a finished copy is reset at once and the new first
observation returned; ``infos[e]["terminal_observation"]`` holds the last one);
``infos[e]["TimeLimit.truncated"]`` when the copy ended at ``max_cycles`` without
terminating; ``seed(s)`` gives copy ``b`` the seed ``s + b``: its first episode equals
``parallel_env(...).reset(seed=s + b)`` with the same actions. Every copy draws from its
own generator, so one copy's resets never change another's trajectory.

For speed, ``infos`` of entries whose copy did not finish share one empty dict (SB3's
wrappers copy before they write). Per-step arrays, (copies, agents) or (copies, edges),
are attributes: ``last_costs``, ``last_terms`` (B, 6, N), ``last_flags`` (B, M, 3:
envelope left, collided, disconnected), ``last_margins``, ``last_e_p``, ``last_e_q``,
``last_u`` [N, N m], ``last_saturated``, ``last_done``, ``last_terminated``.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .closed_loop import STAT_DIVERGED, STAT_SING_STEPS
from .controllers.ppc import team_errors_batch
from .env import FormationParallelEnv
from .observation import build_observations
from .scenario import Scenario
from .simulator import TeamSimulator

__all__ = ["SharedPolicyVecEnv", "NOISE_BLOCK"]

#: Control periods of gust noise drawn per copy at once.
NOISE_BLOCK = 16


class SharedPolicyVecEnv(VecEnv):
    """``n_copies`` teams of a scenario as one SB3 VecEnv with an entry per agent.

    Parameters
    ----------
    scenario : str or Scenario
    n_copies : int
    seed : int, optional
        Seeds copy ``b`` with ``seed + b`` at the first ``reset()``.
    autoreset : bool
        ``False`` freezes a finished copy (for evaluation: one episode per copy); its
        entries keep returning ``done=True`` and zero reward.
    **env_kwargs
        As :class:`FormationParallelEnv` (``max_cycles``, ``reward_weights``,
        ``team_reward``, ``terminate_on``, ``observe_position``, scenario overrides).
    """

    def __init__(self, scenario: str | Scenario = "default", n_copies: int = 1,
                 seed: int | None = None, autoreset: bool = True, **env_kwargs):  # fmt: skip
        if int(n_copies) < 1:
            raise ValueError(f"n_copies must be >= 1, got {n_copies}")
        if env_kwargs.get("render_mode") not in (None, "rgb_array"):
            raise ValueError("SharedPolicyVecEnv renders copy 0 as rgb_array only")
        # one template env holds the validated options, spaces, task and layout
        self.template = FormationParallelEnv(scenario, **env_kwargs)
        t = self.template
        self.scenario = t.scenario
        self.layout = t.layout
        self.task = t.task
        self.action_scale = t.action_scale
        self.possible_agents = t.possible_agents
        self.render_mode = t.render_mode
        self.n_copies = int(n_copies)
        self.n_agents = t.scenario.n_agents
        self.max_cycles = t.max_cycles
        self.autoreset = bool(autoreset)
        self.sim = TeamSimulator(t.scenario, self.n_copies)
        super().__init__(self.n_copies * self.n_agents, t.observation_space("agent_0"),
                         t.action_space("agent_0"))  # fmt: skip
        self._copy_seeds: list[int | None] = (
            [seed + b for b in range(self.n_copies)] if seed is not None else [None] * self.n_copies
        )
        self._rngs = [np.random.default_rng(s) for s in self._copy_seeds]
        # gust noise is drawn per copy in blocks of NOISE_BLOCK periods (one Python call
        # per copy every NOISE_BLOCK steps); at a reset the copy's generator is rewound to
        # just after the rows it used, so its stream is exactly the one-env stream
        self._nbuf = np.zeros((self.n_copies, NOISE_BLOCK, t.scenario.n_agents, 6))
        self._nused = np.full(self.n_copies, NOISE_BLOCK)
        self._nstate: list = [None] * self.n_copies
        self._low = t._low
        self._high = t._high
        self._limit = t.action_scale_is_limit
        b, n, m = self.n_copies, self.n_agents, t.scenario.n_edges
        self._obs64 = np.zeros((b, n, self.layout.size))
        self._e_p = np.zeros((b, m))
        self._e_q = np.zeros((b, m, 3))
        self._done_copies = np.zeros(b, bool)
        self._actions = None
        self._empty_info: dict = {}
        self.last_costs = np.zeros((b, n))
        self.last_terms = np.zeros((b, 6, n))
        self._started = False

    # ------------------------------------------------------------------ SB3 API
    def seed(self, seed: int | None = None):
        """Copy ``b`` gets ``seed + b`` at the next ``reset()``; returns per-entry seeds."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._copy_seeds = [seed + b for b in range(self.n_copies)]
        return [s for s in self._copy_seeds for _ in range(self.n_agents)]

    def reset(self):
        for b, s in enumerate(self._copy_seeds):
            if s is None:
                self._rewind_noise([b])  # a continuing generator: back to its used rows
            else:
                self._rngs[b] = np.random.default_rng(s)
                self._nstate[b] = None
                self._nused[b] = NOISE_BLOCK
        self._copy_seeds = [None] * self.n_copies
        if not self._started:
            # allocate with a throwaway generator; every copy is then reset from its own
            self.sim.reset(np.random.default_rng(0))
            self._started = True
        self.sim.reset_copies(range(self.n_copies), self._rngs)
        self._done_copies[:] = False
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._observe()

    def _observe(self) -> np.ndarray:
        s = self.sim
        build_observations(s.x, s.t, s.edges, s.edge_f, s.ptr, s.nbr, s.edg, s.sgn,
                           self.layout.n_slots, self.layout.observe_position,
                           self._obs64)  # fmt: skip
        return self._obs64.reshape(self.num_envs, -1).astype(np.float32)

    def step_async(self, actions) -> None:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 6):
            raise ValueError(f"actions must have shape ({self.num_envs}, 6), got {a.shape}")
        if a.dtype.kind not in "fiu":
            raise ValueError(f"actions must be numeric, got dtype {a.dtype}")
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if len(bad):
            e = int(bad[0])
            raise ValueError(
                f"entry {e} (copy {e // self.n_agents}, agent_{e % self.n_agents}) has a "
                f"non-finite action {a[e].tolist()}"
            )
        self._actions = a.reshape(self.n_copies, self.n_agents, 6).astype(np.float64)
        self._raw = self._actions

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        if not self._started:
            raise RuntimeError("reset() must be called before step()")
        sim = self.sim
        clipped = np.clip(self._actions, self._low, self._high)
        self._actions = None
        frozen = self._done_copies.copy()
        clipped[frozen] = 0.0
        u = clipped * self.action_scale
        sing_before = sim.stats[:, STAT_SING_STEPS].copy()
        for arr, val in ((sim.min_mp, np.inf), (sim.min_mq, np.inf),
                         (sim.min_d2, np.inf), (sim.max_d2, -np.inf)):  # fmt: skip
            arr.fill(val)
        noise = self._draw_noise()
        x_frozen = sim.x[frozen].copy() if frozen.any() else None
        periods_frozen = sim.periods[frozen].copy() if frozen.any() else None
        sim.step_external(u, noise)
        if x_frozen is not None:
            sim.x[frozen] = x_frozen
            sim.periods[frozen] = periods_frozen
        team_errors_batch(sim.x, sim.edges, sim.edge_f, self._e_p, self._e_q)
        singular = sim.stats[:, STAT_SING_STEPS] > sing_before
        diverged = sim.stats[:, STAT_DIVERGED] > 0
        rewards, terms, costs, flags, terminated, _reasons = self.task.evaluate_batch(
            self._e_p,
            self._e_q,
            clipped * self._limit,
            sim.min_mp,
            sim.min_mq,
            sim.min_d2,
            sim.max_d2,
            singular,
            diverged,
        )
        truncated = (sim.periods >= self.max_cycles) & ~terminated
        done = (terminated | truncated) & ~frozen
        rewards[frozen] = 0.0
        terms[frozen] = 0.0
        costs[frozen] = 0.0
        self.last_costs = costs
        self.last_terms = terms
        # per-step bookkeeping for evaluation (copies x agents / edges), before any reset
        self.last_flags = flags
        self.last_margins = np.minimum(sim.min_mp, sim.min_mq)
        self.last_e_p = self._e_p.copy()
        self.last_e_q = self._e_q.copy()
        self.last_u = u
        self.last_saturated = np.any(clipped != np.where(frozen[:, None, None], 0.0,
                                                         self._raw), axis=2)  # fmt: skip
        self.last_done = done
        self.last_terminated = terminated & ~frozen
        self.last_reasons = _reasons
        obs = self._observe()
        if diverged.any():
            obs[np.repeat(diverged, self.n_agents)] = 0.0
        infos = [self._empty_info] * self.num_envs
        n = self.n_agents
        finished = np.flatnonzero(done)
        for b in finished:
            for i in range(n):
                e = b * n + i
                infos[e] = {
                    "terminal_observation": obs[e].copy(),
                    "TimeLimit.truncated": bool(truncated[b]),
                    "termination_reason": _reasons[b],
                    "cost": float(costs[b, i]),
                }
        if len(finished):
            if self.autoreset:
                self._rewind_noise(finished)
                self.sim.reset_copies(finished, self._rngs)
                fresh = self._observe()
                rows = np.concatenate([np.arange(b * n, b * n + n) for b in finished])
                obs[rows] = fresh[rows]
            else:
                self._done_copies[finished] = True
        dones = np.repeat(done | frozen, n)
        return obs, rewards.reshape(-1).astype(np.float32), dones, infos

    def _draw_noise(self) -> np.ndarray:
        """This period's gust noise (1, B, N, 6), row ``k`` of each copy's own stream."""
        if not self.sim.gust_on:
            return np.zeros((1, 1, 1, 6))
        for b in np.flatnonzero(self._nused >= NOISE_BLOCK):
            rng = self._rngs[b]
            self._nstate[b] = rng.bit_generator.state
            self._nbuf[b] = rng.standard_normal((NOISE_BLOCK, self.n_agents, 6))
            self._nused[b] = 0
        noise = self._nbuf[np.arange(self.n_copies), self._nused][None]
        self._nused += 1
        return noise

    def _rewind_noise(self, copies) -> None:
        """Put each copy's generator just after the noise rows it actually used."""
        for b in copies:
            if self._nstate[b] is not None and self._nused[b] < NOISE_BLOCK:
                rng = self._rngs[b]
                rng.bit_generator.state = self._nstate[b]
                rng.standard_normal((int(self._nused[b]), self.n_agents, 6))
            self._nstate[b] = None
            self._nused[b] = NOISE_BLOCK

    def close(self) -> None:
        self.template.close()

    def render(self, mode: str | None = None):
        """Frame of copy 0 (``rgb_array``)."""
        t = self.template
        t.sim.x = self.sim.x[:1]
        t.sim.periods = self.sim.periods[:1]
        if t.render_mode is None:
            t.render_mode = "rgb_array"
        return t.render()

    def get_images(self):
        return [self.render()]

    # attribute plumbing SB3 expects; every entry shares the same scenario and options
    def get_attr(self, attr_name, indices=None):
        return [getattr(self.template, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.template, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        fn = getattr(self.template, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
