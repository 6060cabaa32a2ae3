"""A batched env for parameter sharing: one entry per (copy, agent), no framework needed.

``FormationBatchEnv("default", n_copies=1024)`` runs 1024 independent teams natively
batched in the compiled step (no SuperSuit, no per-team Python environments), with
stable-baselines3's ``VecEnv`` calling convention but without importing it (or torch):
``reset() -> obs``, ``step(actions) -> (obs, rewards, dones, infos)``, arrays over
entries. :class:`~ppc_marl.rl.vec_env.SharedPolicyVecEnv` is the same env as an SB3
``VecEnv``.

``num_envs = n_copies * n_agents``; entry ``b * N + i`` is agent ``i`` of copy ``b``
(agent-major within a copy). A single shared policy acting on the entries is
decentralized execution: each entry's observation is that agent's local one.

Semantics (SB3's): autoreset (a finished copy is reset at once and the new first
observation returned; ``infos[e]["terminal_observation"]`` holds the last one);
``infos[e]["TimeLimit.truncated"]`` when the copy ended at ``max_cycles`` without
terminating; ``seed(s)`` gives copy ``b`` the seed ``s + b``: its first episode equals
``parallel_env(...).reset(seed=s + b)`` with the same actions, and each autoreset
continues the copy's stream as the single env's unseeded ``reset()`` continues it.
Every copy draws from its own stream (NumPy's PCG64, bit for bit, held in an array:
:mod:`ppc_marl.core.rng`), so one copy's resets never change another's trajectory.

One compiled call steps every copy (:func:`ppc_marl.environments.step.step_parallel`:
actions, gust noise, physics, task, observations), in parallel over chunks of copies,
and one more starts the episodes of the copies that finished; Python only builds the
``infos`` of those copies.

For speed, ``infos`` of entries whose copy did not finish share one empty dict (SB3's
wrappers copy before they write). Per-step arrays, (copies, agents) or (copies,
edges), are attributes: ``last_costs``, ``last_terms`` (B, N_TERMS, N), ``last_flags``
(B, M, 3: envelope left, collided, disconnected), ``last_margins``, ``last_e_p``,
``last_e_q``, ``last_u`` [N, N m], ``last_saturated``, ``last_done``,
``last_terminated``, ``last_reason_codes``.
"""

from __future__ import annotations

import numpy as np

from ..scenario import Scenario
from ..task.termination import REASONS
from .engine import StepEngine
from .options import validate_seed
from .parallel import FormationParallelEnv
from .step import (
    A_COST,
    A_REWARD,
    A_SATURATED,
    C_DONE,
    C_FAILED,
    C_REASON,
    C_TRUNCATED,
    O_EP,
    O_EQ,
    O_MARGIN,
)

__all__ = ["FormationBatchEnv", "validated_actions"]


def validated_actions(actions, n_copies: int, n_agents: int) -> np.ndarray:
    """Return ``actions`` as a contiguous float64 array (n_copies * n_agents, 6).

    Parameters
    ----------
    actions : array_like, shape (n_copies * n_agents, 6)
        Row ``b * N + i`` is agent ``i`` of copy ``b``.
    n_copies, n_agents : int
        Copies B and agents N per copy.

    Returns
    -------
    ndarray of float64, shape (n_copies * n_agents, 6)
        C-contiguous (a copy only when needed).

    Raises
    ------
    ValueError
        If the shape is wrong, the dtype is not numeric, or an entry's action is
        non-finite (naming the first such entry, its copy and agent).
    """
    a = np.asarray(actions)
    num = n_copies * n_agents
    if a.shape != (num, 6):
        raise ValueError(f"actions must have shape ({num}, 6), got {a.shape}")
    if a.dtype.kind not in "fiu":
        raise ValueError(f"actions must be numeric, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if len(bad):
        e = int(bad[0])
        raise ValueError(
            f"entry {e} (copy {e // n_agents}, agent_{e % n_agents}) has a "
            f"non-finite action {a[e].tolist()}"
        )
    return a


class FormationBatchEnv:
    """``n_copies`` teams of a scenario as one batched env with an entry per agent.

    Parameters
    ----------
    scenario : str or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    n_copies : int
        Number of independent teams B, at least 1.
    seed : int, optional
        Seeds copy ``b`` with ``seed + b`` at the first ``reset()``.
    autoreset : bool
        ``False`` freezes a finished copy (for evaluation: one episode per copy); its
        entries keep returning ``done=True`` and zero reward.
    **env_kwargs
        As :class:`FormationParallelEnv` (``max_cycles``, ``reward_weights``,
        ``team_reward``, ``terminate_on``, ``observe_position``, ``obs_dtype``, scenario
        overrides).

    Raises
    ------
    TypeError
        If ``n_copies`` is not an integer, or an env argument is unknown.
    ValueError
        If ``n_copies < 1``, ``render_mode`` is other than None or ``"rgb_array"``, an
        env argument is invalid, or ``seed`` is negative.
    """

    def __init__(
        self,
        scenario: str | Scenario = "default",
        n_copies: int = 1,
        seed: int | None = None,
        autoreset: bool = True,
        **env_kwargs,
    ):
        if isinstance(n_copies, bool) or not isinstance(n_copies, (int, np.integer)):
            raise TypeError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        if int(n_copies) < 1:
            raise ValueError(f"n_copies must be >= 1, got {n_copies}")
        if env_kwargs.get("render_mode") not in (None, "rgb_array"):
            raise ValueError(f"{type(self).__name__} renders copy 0 as rgb_array only")
        # one template env holds the validated options, spaces and layout (and renders)
        self.template = FormationParallelEnv(scenario, **env_kwargs)
        t = self.template
        self.scenario = scn = t.scenario
        self.layout = t.layout
        self.action_scale = t.action_scale
        self.action_scale_is_limit = t.action_scale_is_limit
        self.possible_agents = t.possible_agents
        self.render_mode = t.render_mode
        self.n_copies = b = int(n_copies)
        self.n_agents = n = scn.n_agents
        self.autoreset = bool(autoreset)
        o = t.options
        self.engine = StepEngine(
            scn,
            b,
            weights=o.weights,
            team_reward=o.team_reward,
            terminate_on=o.terminate_on,
            max_cycles=o.max_cycles,
            n_slots=t.layout.n_slots,
            observe_position=o.observe_position,
            obs_dtype=o.obs_dtype,
            autoreset=autoreset,
        )
        self.num_envs = b * n
        self.observation_space = t.observation_space("agent_0")
        self.action_space = t.action_space("agent_0")
        self.reset_infos: list[dict] = [{} for _ in range(self.num_envs)]
        self._copy_seeds: list[int | None] = [None] * b
        self._any_seed = False  # some copy has a seed waiting (seed_pending's fast path)
        if seed is not None:
            self.seed(seed)
        self._frozen = np.zeros(b, bool)
        self._actions = None
        self._empty_info: dict = {}
        self._started = False
        m = scn.n_edges
        self.last_costs = np.zeros((b, n))
        self.last_e_p = np.zeros((b, m))
        self.last_e_q = np.zeros((b, m, 3))
        self.last_reason_codes = np.zeros(b, np.int64)

    # ------------------------------------------------------------------ settings
    @property
    def max_cycles(self) -> int:
        """Steps before truncation, the same for every copy.

        Setting it (an integer >= 1) applies to every copy and to the template env.
        """
        return self.engine.task.max_cycles

    @max_cycles.setter
    def max_cycles(self, value) -> None:
        from .options import positive_int

        v = positive_int("max_cycles", value)
        self.engine.task = self.engine.task._replace(max_cycles=v)
        self.template.max_cycles = v

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: int | None = None):
        """Copy ``b`` gets ``seed + b`` at the next ``reset()``; returns per-entry seeds.

        Parameters
        ----------
        seed : int, optional
            The base seed, >= 0; None draws one from fresh entropy.

        Returns
        -------
        list of int
            The seed of each entry (``num_envs``; the entries of copy ``b`` share
            ``seed + b``).

        Raises
        ------
        TypeError
            If ``seed`` is not an integer.
        ValueError
            If ``seed`` is negative.
        """
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        base = validate_seed(seed)
        self._copy_seeds = [base + b for b in range(self.n_copies)]
        self._any_seed = True
        return [s for s in self._copy_seeds for _ in range(self.n_agents)]

    def seed_copies(self, seeds) -> None:
        """Give copy ``b`` the seed ``seeds[b]`` (one per copy) at the next ``reset()``.

        Parameters
        ----------
        seeds : sequence of int
            ``n_copies`` seeds, each >= 0.

        Raises
        ------
        TypeError
            If a seed is not an integer.
        ValueError
            If a seed is negative or there are not ``n_copies`` of them.
        """
        seeds = [validate_seed(s) for s in seeds]
        if len(seeds) != self.n_copies:
            raise ValueError(
                f"seed_copies needs {self.n_copies} seeds (one per copy), got {len(seeds)}"
            )
        self._copy_seeds = list(seeds)
        self._any_seed = True

    def reset(self):
        """SB3 VecEnv.reset: start a new episode in every copy.

        Copies given a seed (the constructor's ``seed``, :meth:`seed` or
        :meth:`seed_copies`) restart their streams from it; the others continue theirs.
        Frozen copies run again, a pending :meth:`step_async` is dropped and
        ``reset_infos`` holds an empty dict per entry.

        Returns
        -------
        ndarray, shape (num_envs, layout.size)
            The first observations (dtype ``obs_dtype``); row ``b * N + i`` is agent ``i``
            of copy ``b``.

        Raises
        ------
        ValueError
            If a copy's initial formation could not be sampled.
        """
        obs = self._start(np.arange(self.n_copies))
        self._started = True
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.reshape(self.num_envs, -1)

    def _start(self, idx: np.ndarray) -> np.ndarray:
        """Start new episodes in copies ``idx``; return the (B, N, size) observations.

        Copies given a seed restart their streams from it, the others continue theirs;
        they run again. Only the rows ``idx`` are filled.
        """
        eng = self.engine
        seeded = [int(b) for b in idx if self._copy_seeds[b] is not None]
        if seeded:
            eng.seed(seeded, [self._copy_seeds[b] for b in seeded])
            for b in seeded:
                self._copy_seeds[b] = None
            self._any_seed = any(s is not None for s in self._copy_seeds)
        self._actions = None  # a pending step_async belongs to the previous episodes
        obs = np.zeros((self.n_copies, self.n_agents, self.layout.size), eng.obs_dtype)
        self._check_failed(eng.start(idx, obs), idx)
        self._frozen[idx] = False
        return obs

    def _copies(self, name: str, copies) -> np.ndarray:
        """``copies`` as int64 indices, or a ValueError naming ``name`` and the range."""
        idx = np.asarray(copies, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_copies):
            raise ValueError(f"{name}: copies must be in [0, {self.n_copies}), got {idx.tolist()}")
        return idx

    @property
    def started(self) -> bool:
        """Whether ``reset()`` has been called."""
        return self._started

    @property
    def seed_pending(self) -> np.ndarray:
        """(n_copies,) bool: the copies given a seed for their next reset."""
        if not self._any_seed:
            return np.zeros(self.n_copies, bool)
        return np.array([s is not None for s in self._copy_seeds])

    def reset_copies(self, copies) -> np.ndarray:
        """Start new episodes in ``copies`` only; the other copies go on undisturbed.

        What a partial reset of a vectorized env does (TorchRL's ``_reset`` mask): the
        copies restart from a seed given to them (:meth:`seed`, :meth:`seed_copies`) or
        continue their streams, and run again if they were frozen. A pending
        :meth:`step_async` is dropped.

        Parameters
        ----------
        copies : array_like of int, shape (K,)
            Distinct copy indices in ``[0, n_copies)``.

        Returns
        -------
        ndarray, shape (K, N, layout.size)
            Their first observations (dtype ``obs_dtype``).

        Raises
        ------
        RuntimeError
            Before the first ``reset()``.
        ValueError
            If an index is out of range or repeated, or a formation could not be drawn.
        """
        if not self._started:
            raise RuntimeError("reset() must be called before reset_copies()")
        idx = self._copies("reset_copies", copies)
        if len(np.unique(idx)) != len(idx):
            raise ValueError(f"reset_copies: repeated copies in {idx.tolist()}")
        return self._start(idx)[idx]

    def freeze(self, copies) -> None:
        """Stop stepping ``copies`` until the next ``reset()``, as if their episodes had ended.

        Only with ``autoreset=False``: their state, monitor and observations stay as they
        are. The judge freezes a copy whose policy failed.

        Parameters
        ----------
        copies : array_like of int
            Copy indices in ``[0, n_copies)``.

        Raises
        ------
        RuntimeError
            With ``autoreset=True``.
        ValueError
            If an index is out of range.
        """
        if self.autoreset:
            raise RuntimeError("freeze() needs autoreset=False (a finished copy would restart)")
        self._frozen[self._copies("freeze", copies)] = True

    def _check_failed(self, failed, copies) -> None:
        if failed.any():
            from ..scenario.feasibility import formation_failure_message

            copy = int(copies[np.argmax(failed)])
            raise ValueError(formation_failure_message(self.scenario, copy))

    def step(self, actions):
        """``(obs, rewards, dones, infos)`` after one control period of every copy.

        :meth:`step_async` then :meth:`step_wait`.

        Parameters
        ----------
        actions : array_like, shape (num_envs, 6)
            One finite normalized action per entry.

        Returns
        -------
        obs, rewards, dones, infos
            As :meth:`step_wait`.

        Raises
        ------
        RuntimeError
            Before the first ``reset()``.
        ValueError
            As :meth:`step_async` and :meth:`step_wait`.
        """
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions) -> None:
        """SB3 VecEnv.step_async: validate the actions and hold them for :meth:`step_wait`.

        Parameters
        ----------
        actions : array_like, shape (num_envs, 6)
            One finite action per entry (row ``b * N + i``: agent ``i`` of copy ``b``),
            force then body torque as fractions of ``force_max`` / ``torque_max``.

        Raises
        ------
        RuntimeError
            Before the first ``reset()``.
        ValueError
            If the shape is wrong, the dtype is not numeric or an entry's action is
            non-finite (the message names the entry, its copy and agent).
        """
        if not self._started:
            raise RuntimeError("reset() must be called before step()")
        a = validated_actions(actions, self.n_copies, self.n_agents)
        self._actions = a.reshape(self.n_copies, self.n_agents, 6)

    def step_wait(self):
        """SB3 VecEnv.step_wait: step every copy by one control period.

        Uses the actions held by :meth:`step_async`. The per-step arrays (``last_costs``,
        ``last_terms``, ``last_flags``, ...) are updated before any reset. With
        ``autoreset`` a finished copy starts its next episode at once; without, it is
        frozen until ``reset()``.

        Returns
        -------
        obs : ndarray, shape (num_envs, layout.size)
            The observations; a copy reset at this step gives its new episode's first.
        rewards : ndarray of float32, shape (num_envs,)
            Each entry's reward (zero for a frozen copy).
        dones : ndarray of bool, shape (num_envs,)
            True for every entry of a copy that finished at this step or is frozen.
        infos : list of dict, length num_envs
            For the entries of a copy that finished at this step: ``terminal_observation``
            (size,), ``TimeLimit.truncated`` (ended at ``max_cycles`` without
            terminating), ``termination_reason`` (a reason or None) and ``cost`` (float);
            every other entry shares one empty dict.

        Raises
        ------
        RuntimeError
            Without a pending :meth:`step_async`.
        ValueError
            If a finished copy's next initial formation could not be sampled.
        """
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        eng = self.engine
        n, size = self.n_agents, self.layout.size
        frozen = self._frozen.copy()
        out = eng.step(frozen, actions, size)
        codes = out.copy[:, C_REASON]
        done = out.copy[:, C_DONE] > 0
        truncated = out.copy[:, C_TRUNCATED] > 0
        # per-step arrays (copies x agents / edges) for evaluation (fresh every step)
        self.last_costs = out.agent[:, :, A_COST]
        self.last_terms = out.terms
        self.last_flags = out.flags
        self.last_margins = out.edge[:, :, O_MARGIN]
        self.last_e_p = out.edge[:, :, O_EP]
        self.last_e_q = out.edge[:, :, O_EQ : O_EQ + 3]
        self.last_u = out.u
        self.last_saturated = out.agent[:, :, A_SATURATED] > 0
        self.last_done = done
        self.last_terminated = codes > 0
        self.last_reason_codes = codes
        rewards = out.agent[:, :, A_REWARD].reshape(-1).astype(np.float32)
        finished = np.flatnonzero(done)
        infos = [self._empty_info] * self.num_envs
        if len(finished):
            if self.autoreset:  # the kernel started their next episodes
                self._check_failed(out.copy[finished, C_FAILED] > 0, finished)
            else:
                self._frozen[finished] = True
            self._fill_end_infos(infos, finished, out.term_obs, codes, truncated)
        dones = np.repeat(done | frozen, n)
        return out.obs.reshape(self.num_envs, size), rewards, dones, infos

    def _fill_end_infos(self, infos, finished, term_obs, codes, truncated) -> None:
        """The infos of every entry of the copies ``finished`` (their episodes ended)."""
        n = self.n_agents
        rows = (finished[:, None] * n + np.arange(n)).reshape(-1)
        ends = list(term_obs.reshape(self.num_envs, -1)[rows])
        costs = self.last_costs[finished].reshape(-1).tolist()
        reasons = [None if c == 0 else REASONS[c] for c in codes[finished].tolist()]
        trunc = truncated[finished].tolist()
        for j, e in enumerate(rows.tolist()):
            c = j // n
            infos[e] = {
                "terminal_observation": ends[j],
                "TimeLimit.truncated": trunc[c],
                "termination_reason": reasons[c],
                "cost": costs[j],
            }

    @property
    def last_reasons(self) -> list:
        """Each copy's termination reason at the last step (None: it went on)."""
        return [None if c == 0 else REASONS[c] for c in self.last_reason_codes.tolist()]

    def close(self) -> None:
        """SB3 VecEnv.close: close the template env's renderer, the only resource held."""
        self.template.close()

    def render(self, mode: str | None = None):
        """Frame of copy 0 (``rgb_array``).

        Parameters
        ----------
        mode : str, optional
            Ignored: the env renders ``rgb_array`` only.

        Returns
        -------
        ndarray of uint8, shape (height, width, 3)
            Copy 0's current state drawn by the template env.
        """
        t = self.template
        t.engine.state.x[0] = self.engine.state.x[0]
        t.engine.state.periods[0] = self.engine.state.periods[0]
        if t.render_mode is None:
            t.render_mode = "rgb_array"
        return t.render()
