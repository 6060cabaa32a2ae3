"""A batched env for parameter sharing: one entry per (copy, agent), no framework needed.

``FormationBatchEnv("default", n_copies=1024)`` runs 1024 independent teams natively
batched in the compiled loop (no SuperSuit, no per-team Python environments), with
stable-baselines3's ``VecEnv`` calling convention but without importing it (or torch):
``reset() -> obs``, ``step(actions) -> (obs, rewards, dones, infos)``, arrays over
entries. :class:`~ppc_marl.vec_env.SharedPolicyVecEnv` is the same env as an SB3
``VecEnv``.

``num_envs = n_copies * n_agents``; entry ``b * N + i`` is agent ``i`` of copy ``b``
(agent-major within a copy). A single shared policy acting on the entries is
decentralized execution: each entry's observation is that agent's local one.

Semantics (SB3's): autoreset (a finished copy is reset at once and the new first
observation returned; ``infos[e]["terminal_observation"]`` holds the last one);
``infos[e]["TimeLimit.truncated"]`` when the copy ended at ``max_cycles`` without
terminating; ``seed(s)`` gives copy ``b`` the seed ``s + b``: its first episode equals
``parallel_env(...).reset(seed=s + b)`` with the same actions, and each autoreset
continues the copy's stream as the single env's unseeded ``reset()`` continues its
generator. Every copy draws from its own stream (NumPy's PCG64, bit for bit, held in
an array: :mod:`ppc_marl.rng`), so one copy's resets never change another's trajectory.

One compiled call steps every copy (:func:`ppc_marl.vec_kernel.vec_step`: actions,
gust noise, physics, task, observations, autoresets), in parallel over chunks of copies;
Python only builds the ``infos`` of the copies that finished.

For speed, ``infos`` of entries whose copy did not finish share one empty dict (SB3's
wrappers copy before they write). Per-step arrays, (copies, agents) or (copies, edges),
are attributes: ``last_costs``, ``last_terms`` (B, 6, N), ``last_flags`` (B, M, 3:
envelope left, collided, disconnected), ``last_margins``, ``last_e_p``, ``last_e_q``,
``last_u`` [N, N m], ``last_saturated``, ``last_done``, ``last_terminated``.
"""

from __future__ import annotations

import numpy as np

from .env import FormationParallelEnv
from .observation import build_observations
from .rng import seeded_states
from .scenario import Scenario
from .simulator import TeamSimulator
from .task import REASON_CODES
from .vec_kernel import vec_step

__all__ = ["FormationBatchEnv"]


class FormationBatchEnv:
    """``n_copies`` teams of a scenario as one batched env with an entry per agent.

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
        ``team_reward``, ``terminate_on``, ``observe_position``, ``obs_dtype``, scenario
        overrides).
    """

    def __init__(self, scenario: str | Scenario = "default", n_copies: int = 1,
                 seed: int | None = None, autoreset: bool = True, **env_kwargs):  # fmt: skip
        if int(n_copies) < 1:
            raise ValueError(f"n_copies must be >= 1, got {n_copies}")
        if env_kwargs.get("render_mode") not in (None, "rgb_array"):
            raise ValueError(f"{type(self).__name__} renders copy 0 as rgb_array only")
        # one template env holds the validated options, spaces, task and layout
        self.template = FormationParallelEnv(scenario, **env_kwargs)
        t = self.template
        self.scenario = scn = t.scenario
        self.layout = t.layout
        self.task = t.task
        self.action_scale = t.action_scale
        self.possible_agents = t.possible_agents
        self.render_mode = t.render_mode
        self.n_copies = b = int(n_copies)
        self.n_agents = n = scn.n_agents
        self.max_cycles = t.max_cycles
        self.autoreset = bool(autoreset)
        self.sim = TeamSimulator(scn, b)
        self.num_envs = b * n
        self.observation_space = t.observation_space("agent_0")
        self.action_space = t.action_space("agent_0")
        self.reset_infos: list[dict] = [{} for _ in range(self.num_envs)]
        self._copy_seeds: list[int | None] = (
            [seed + k for k in range(b)] if seed is not None else [None] * b
        )
        self._streams = seeded_states(self._copy_seeds)  # (B, STATE_SIZE), one per copy
        self._obs_dtype = t.obs_dtype
        sim = self.sim
        self._box = t._box
        self._dyn = (scn.substeps, scn.dt, sim.agent_f, sim.gains, sim.u_max, sim.gust_decay,
                     scn.gust_clip, scn.gravity, sim.d_col2, sim.d_con2, sim.theta_max,
                     scn.rho_v0_gain, scn.rho_v0_offset)  # fmt: skip
        task = t.task
        self._task = (scn.rho_p_inf, scn.rho_q_inf, task._ptr, task._edg, task._w,
                      task.team_reward, task.term_on)  # fmt: skip
        self._obs_args = (self.layout.n_slots, self.layout.observe_position)
        self._done_copies = np.zeros(b, bool)
        self._actions = None
        self._empty_info: dict = {}
        m = scn.n_edges
        self.last_costs = np.zeros((b, n))
        self.last_terms = np.zeros((b, 6, n))
        self.last_e_p = np.zeros((b, m))
        self.last_e_q = np.zeros((b, m, 3))
        self._reason = np.zeros(b, np.int64)
        self._started = False

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: int | None = None):
        """Copy ``b`` gets ``seed + b`` at the next ``reset()``; returns per-entry seeds."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._copy_seeds = [seed + b for b in range(self.n_copies)]
        return [s for s in self._copy_seeds for _ in range(self.n_agents)]

    def reset(self):
        # seeded copies restart their streams; the others continue theirs
        seeded = [b for b, s in enumerate(self._copy_seeds) if s is not None]
        if seeded:
            self._streams[seeded] = seeded_states([self._copy_seeds[b] for b in seeded])
        self._copy_seeds = [None] * self.n_copies
        if not self._started:
            # allocate with a throwaway generator; every copy is then reset from its own
            self.sim.reset(np.random.default_rng(0))
            self._started = True
        self.sim.reset_copies(range(self.n_copies), self._streams)
        self._done_copies[:] = False
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._observe()

    def _observe(self) -> np.ndarray:
        s = self.sim
        obs = np.empty((self.n_copies, self.n_agents, self.layout.size), self._obs_dtype)
        build_observations(s.x, s.t, *s.graph_arrays, *self._obs_args, obs)
        return obs.reshape(self.num_envs, -1)

    def step(self, actions):
        """``(obs, rewards, dones, infos)`` after one control period of every copy."""
        self.step_async(actions)
        return self.step_wait()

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
        if a.dtype.kind in "iu":
            a = a.astype(np.float64)
        self._actions = np.ascontiguousarray(a).reshape(self.n_copies, self.n_agents, 6)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        if not self._started:
            raise RuntimeError("reset() must be called before step()")
        actions, self._actions = self._actions, None
        b, n, m = self.n_copies, self.n_agents, self.scenario.n_edges
        size = self.layout.size
        sim = self.sim
        frozen = self._done_copies.copy()
        obs = np.empty((b, n, size), self._obs_dtype)
        term_obs = np.empty((b, n, size), self._obs_dtype)
        rewards = np.empty((b, n))
        terms = np.empty((b, 6, n))
        costs = np.empty((b, n))
        flags = np.empty((b, m, 3))
        reason = self._reason
        truncated = np.empty(b, bool)
        done = np.empty(b, bool)
        u = np.empty((b, n, 6))
        saturated = np.empty((b, n), bool)
        e_p = np.empty((b, m))
        e_q = np.empty((b, m, 3))
        margins = np.empty((b, m))
        failed = np.empty(b, bool)
        vec_step(actions, frozen, *self._box, sim.reset_state, sim.reset_spec, sim.graph_arrays,
                 self._streams, self._dyn, self._task, self._obs_args, self.max_cycles,
                 self.autoreset, obs, term_obs, rewards, terms, costs, flags, reason, truncated,
                 done, u, saturated, e_p, e_q, margins, failed)  # fmt: skip
        if failed.any():
            raise ValueError(
                f"scenario {self.scenario.name!r}: could not sample a valid initial formation "
                f"for copy {int(np.argmax(failed))}"
            )
        terminated = reason > 0
        # per-step arrays (copies x agents / edges) for evaluation, before any reset
        self.last_costs = costs
        self.last_terms = terms
        self.last_flags = flags
        self.last_margins = margins
        self.last_e_p = e_p
        self.last_e_q = e_q
        self.last_u = u
        self.last_saturated = saturated
        self.last_done = done
        self.last_terminated = terminated
        obs = obs.reshape(self.num_envs, size)
        infos = [self._empty_info] * self.num_envs
        finished = np.flatnonzero(done)
        if len(finished):
            ends = term_obs.reshape(self.num_envs, size)
            trunc_l = truncated.tolist()
            reason_l = reason.tolist()
            for c in finished.tolist():
                why = REASON_CODES[reason_l[c]]
                for i in range(n):
                    e = c * n + i
                    infos[e] = {
                        "terminal_observation": ends[e],
                        "TimeLimit.truncated": trunc_l[c],
                        "termination_reason": why,
                        "cost": float(costs[c, i]),
                    }
            if not self.autoreset:
                self._done_copies[finished] = True
        dones = np.repeat(done | frozen, n)
        return obs, rewards.reshape(-1).astype(np.float32), dones, infos

    @property
    def last_reasons(self) -> list:
        """Each copy's termination reason at the last step (None: it went on)."""
        return [REASON_CODES[r] for r in self._reason.tolist()]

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
