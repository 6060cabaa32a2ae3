"""A batched env over a team distribution: copies of different sizes and trees in one env.

``TeamBatchEnv(TeamDistribution(n_agents=(2, 8), max_degree=(2, 4)), n_copies=32)``
holds 32 teams whose sizes spread over 2..8 and whose trees are drawn per episode from
the episode's seed; ``TeamDistribution(scenarios=[...])`` spreads the copies over a list
of scenarios (:mod:`ppc_marl.scenario.distribution`). Same calling convention as
:class:`~ppc_marl.environments.batch.FormationBatchEnv` (SB3's ``VecEnv``: ``reset() ->
obs``, ``step(actions) -> (obs, rewards, dones, infos)``, arrays over entries, autoreset
with ``terminal_observation`` in the infos); every team's observation has the
distribution's ``n_slots`` slots, so one shared policy acts on every entry.

Entries: copy ``b`` has ``N_b`` agents (fixed for the env's life), its entries are rows
``offsets[b] .. offsets[b] + N_b - 1`` (agent-major within a copy, copies in order);
``num_envs = sum N_b``.

Reproducibility: ``seed(s)`` gives copy ``b`` the seed ``s + b``. Its first episode
equals ``parallel_env(scenario=team).reset(seed=s + b)`` with the same actions, ``team``
being ``teams.copy_scenario(b)`` (list form) or ``teams.episode_team(N_b, s + b, 0)``
(per-episode form); later episodes continue the copy's stream as the single env's
unseeded ``reset()`` does, episode ``k`` on ``episode_team(N_b, s + b, k)``.

How (design): the compiled step's records hold one tree for all their copies
(``Setup.topo``, the per-edge design), so the env holds one
:class:`~ppc_marl.environments.batch.FormationBatchEnv` per group of copies that share a
team: one per scenario of a list (one compiled call per scenario and step), one per copy
for trees drawn per episode (one compiled call per copy and step; a copy's env is built
again, its stream carried over, when its episode ends). One compiled call over copies of
different trees would need per-copy topology and design records (padded to the largest
team, edges and agents masked) in ``environments/step.py`` and the kernels it calls.
"""

from __future__ import annotations

import numpy as np

from ..scenario.distribution import TeamDistribution
from .batch import FormationBatchEnv, validated_actions
from .options import validate_seed
from .parallel import FormationParallelEnv

__all__ = ["TeamBatchEnv"]

_RESERVED = ("n_slots", "autoreset", "n_copies", "seed", "scenario")


class TeamBatchEnv:
    """``n_copies`` teams drawn from a :class:`TeamDistribution` (module docstring).

    Parameters
    ----------
    teams : TeamDistribution or dict
        The distribution (a dict: :meth:`TeamDistribution.from_spec`).
    n_copies : int
        Copies (at least 1).
    seed : int, optional
        Seeds copy ``b`` with ``seed + b`` at the first ``reset()``.
    autoreset : bool
        As :class:`FormationBatchEnv` (default True).
    **env_kwargs
        As :class:`FormationParallelEnv` (``max_cycles``, ``reward_weights``,
        ``team_reward``, ``terminate_on``, ``observe_position``, ``obs_dtype``) except
        ``n_slots`` (the distribution's); unknown ones raise.

    Raises
    ------
    TypeError
        If ``teams`` is neither a TeamDistribution nor a dict, ``n_copies`` is not an
        integer, or an env argument is unknown.
    ValueError
        If ``n_copies < 1``, ``env_kwargs`` names ``n_slots``, ``autoreset``,
        ``n_copies``, ``seed`` or ``scenario``, or an argument is invalid.
    """

    def __init__(
        self,
        teams: TeamDistribution | dict,
        n_copies: int = 1,
        seed: int | None = None,
        autoreset: bool = True,
        **env_kwargs,
    ):
        if isinstance(teams, dict):
            teams = TeamDistribution.from_spec(teams)
        if not isinstance(teams, TeamDistribution):
            raise TypeError(f"teams must be a TeamDistribution or a dict, got {type(teams)}")
        if isinstance(n_copies, bool) or not isinstance(n_copies, (int, np.integer)):
            raise TypeError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        if int(n_copies) < 1:
            raise ValueError(f"n_copies must be >= 1, got {n_copies}")
        bad = sorted(set(env_kwargs) & set(_RESERVED))
        if bad:
            raise ValueError(f"TeamBatchEnv: {bad} cannot be given (n_slots is the teams')")
        self.teams = teams
        self.n_copies = b = int(n_copies)
        self.autoreset = bool(autoreset)
        self._kw = dict(env_kwargs, n_slots=teams.n_slots)
        self.sizes = np.asarray(teams.copy_sizes(b), dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.int64)
        self.num_envs = int(self.offsets[-1])
        first = teams.copy_scenario(0) if not teams.per_episode else None
        if first is None:
            first = teams.episode_team(int(self.sizes[0]), 0, 0)
        # the template validates the options and gives the spaces (every team shares them)
        self.template = FormationParallelEnv(first, **self._kw)
        self.layout = self.template.layout
        self.observation_space = self.template.observation_space("agent_0")
        self.action_space = self.template.action_space("agent_0")
        self._rows = [np.arange(self.offsets[c], self.offsets[c + 1]) for c in range(b)]
        if teams.per_episode:
            self._groups = [[c] for c in range(b)]
        else:
            k = len(teams.scenarios)
            self._groups = [list(range(g, b, k)) for g in range(min(k, b))]
        self._group_rows = [np.concatenate([self._rows[c] for c in g]) for g in self._groups]
        self._subs: list[FormationBatchEnv | None] = [None] * len(self._groups)
        self._copy_seeds: list[int | None] = [None] * b
        self._stream_seed = [0] * b  # the seed a copy's stream started from (its teams)
        self._episode = np.zeros(b, np.int64)
        self._started = False
        self._actions = None
        self.reset_infos: list[dict] = [{} for _ in range(self.num_envs)]
        self.last_done = np.zeros(b, bool)
        self.last_costs = np.zeros(self.num_envs)  # per entry [-], as the entries
        self.last_reason_codes = np.zeros(b, np.int64)
        if seed is not None:
            self.seed(seed)

    # ------------------------------------------------------------------ teams
    def team(self, copy: int):
        """The scenario copy ``copy`` runs now (its current episode's).

        Parameters
        ----------
        copy : int
            Copy index in ``[0, n_copies)``.

        Returns
        -------
        Scenario
            The list form: its scenario; the per-episode form: its current episode's tree.

        Raises
        ------
        RuntimeError
            Before the first ``reset()``.
        ValueError
            If ``copy`` is out of range.
        """
        g = self._group_of(copy)
        sub = self._subs[g]
        if sub is None:
            raise RuntimeError("reset() must be called before team()")
        return sub.scenario

    def env_of(self, copy: int) -> tuple[FormationBatchEnv, int]:
        """The batched env running copy ``copy`` now, and the copy's index in it.

        A per-episode copy's env is a new one every episode.

        Parameters
        ----------
        copy : int
            Copy index in ``[0, n_copies)``.

        Returns
        -------
        env : FormationBatchEnv
            The env of the copy's group.
        index : int
            The copy's index among that env's copies.

        Raises
        ------
        RuntimeError
            Before the first ``reset()``.
        ValueError
            If ``copy`` is out of range.
        """
        g = self._group_of(copy)
        if self._subs[g] is None:
            raise RuntimeError("reset() must be called before env_of()")
        return self._subs[g], self._groups[g].index(copy)

    def _group_of(self, copy: int) -> int:
        if not 0 <= copy < self.n_copies:
            raise ValueError(f"copy must be in [0, {self.n_copies}), got {copy}")
        return copy if self.teams.per_episode else copy % len(self.teams.scenarios)

    def _build(self, g: int, scn) -> FormationBatchEnv:
        auto = self.autoreset and not self.teams.per_episode
        return FormationBatchEnv(scn, len(self._groups[g]), autoreset=auto, **self._kw)

    def _next_episode(self, c: int, stream) -> FormationBatchEnv:
        """Copy ``c``'s env for its next episode (per-episode form), ``stream`` carried."""
        self._episode[c] += 1
        scn = self.teams.episode_team(int(self.sizes[c]), self._stream_seed[c], self._episode[c])
        sub = self._build(c, scn)
        sub.engine.state.stream[0] = stream
        return sub

    # ------------------------------------------------------------------ VecEnv API
    @property
    def max_cycles(self) -> int:
        """Steps before truncation, the same for every copy (settable)."""
        return self.template.max_cycles

    @max_cycles.setter
    def max_cycles(self, value) -> None:
        self.template.max_cycles = value
        self._kw["max_cycles"] = self.template.max_cycles
        for sub in self._subs:
            if sub is not None:
                sub.max_cycles = value

    def seed(self, seed: int | None = None):
        """Copy ``b`` gets ``seed + b`` at the next ``reset()``; returns per-entry seeds.

        Parameters
        ----------
        seed : int, optional
            The base seed, >= 0; None draws one from fresh entropy.

        Returns
        -------
        list of int
            The seed of each entry (``num_envs``; copy ``b``'s ``N_b`` entries share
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
        self._copy_seeds = [base + c for c in range(self.n_copies)]
        return [s for c, s in enumerate(self._copy_seeds) for _ in range(int(self.sizes[c]))]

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
            raise ValueError(f"seed_copies needs {self.n_copies} seeds, got {len(seeds)}")
        self._copy_seeds = list(seeds)

    def reset(self) -> np.ndarray:
        """Start a new episode in every copy (seeded copies restart their streams).

        Returns
        -------
        ndarray, shape (num_envs, layout.size)
            The first observations; rows ``offsets[b]:offsets[b + 1]`` are copy ``b``'s.
        """
        obs = np.zeros((self.num_envs, self.layout.size), self.template.obs_dtype)
        for g, copies in enumerate(self._groups):
            obs[self._group_rows[g]] = self._reset_group(g, copies)
        self._started = True
        self._actions = None
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def _reset_group(self, g: int, copies: list[int]) -> np.ndarray:
        """New episodes in group ``g``'s env.

        Seeded copies restart their streams, the others continue theirs (a never-started
        env's streams are fresh entropy).
        """
        old = self._subs[g]
        if self.teams.per_episode:
            (c,) = copies
            if self._copy_seeds[c] is None and old is None:  # as default_rng() would
                self._copy_seeds[c] = int(np.random.SeedSequence().generate_state(1)[0] >> 1)
            if self._copy_seeds[c] is not None:
                self._stream_seed[c], self._episode[c] = self._copy_seeds[c], 0
                scn = self.teams.episode_team(int(self.sizes[c]), self._stream_seed[c], 0)
                sub = self._build(g, scn)
            else:
                sub = self._next_episode(c, old.engine.state.stream[0].copy())
        else:
            sub = old if old is not None else self._build(g, self.teams.copy_scenario(g))
        seeded = [j for j, c in enumerate(copies) if self._copy_seeds[c] is not None]
        if seeded:
            sub.engine.seed(seeded, [self._copy_seeds[copies[j]] for j in seeded])
        for c in copies:
            self._copy_seeds[c] = None
        self._subs[g] = sub
        return sub.reset()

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
            As :meth:`step_async`, or if a formation could not be drawn.
        """
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions) -> None:
        """Validate ``actions`` (num_envs, 6) and hold them for :meth:`step_wait`.

        Parameters
        ----------
        actions : array_like, shape (num_envs, 6)
            One finite normalized action per entry; rows ``offsets[b]:offsets[b + 1]``
            are copy ``b``'s.

        Raises
        ------
        RuntimeError
            Before the first ``reset()``.
        ValueError
            If the shape is wrong, the dtype is not numeric, or an entry's action is
            non-finite (naming the entry, its copy and agent).
        """
        if not self._started:
            raise RuntimeError("reset() must be called before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 6):
            raise ValueError(f"actions must have shape ({self.num_envs}, 6), got {a.shape}")
        try:
            self._actions = validated_actions(a, self.num_envs, 1)
        except ValueError as exc:  # name the copy and agent of the entry
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1)) if a.dtype.kind in "fiu" else []
            if not len(bad):
                raise
            e = int(bad[0])
            c = int(np.searchsorted(self.offsets, e, side="right") - 1)
            raise ValueError(
                f"entry {e} (copy {c}, agent_{e - self.offsets[c]}) has a non-finite action "
                f"{a[e].tolist()}"
            ) from exc

    def step_wait(self):
        """Step every copy by one control period, with the actions of :meth:`step_async`.

        With autoreset a finished copy starts its next episode (the per-episode form: on
        its next team).

        Returns
        -------
        obs : ndarray, shape (num_envs, layout.size)
            The observations; a copy reset at this step gives its new episode's first.
        rewards : ndarray of float32, shape (num_envs,)
            Each entry's reward.
        dones : ndarray of bool, shape (num_envs,)
            True for every entry of a copy that finished at this step (or is frozen).
        infos : list of dict, length num_envs
            As :meth:`FormationBatchEnv.step_wait`, over this env's entries.

        Raises
        ------
        RuntimeError
            Without a pending :meth:`step_async`.
        ValueError
            If a finished copy's next initial formation could not be sampled.
        """
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        a, self._actions = self._actions, None
        obs = np.empty((self.num_envs, self.layout.size), self.template.obs_dtype)
        rewards = np.empty(self.num_envs, np.float32)
        self.last_costs = np.empty(self.num_envs)
        dones = np.empty(self.num_envs, bool)
        infos: list[dict] = [{}] * self.num_envs
        for g, copies in enumerate(self._groups):
            rows, sub = self._group_rows[g], self._subs[g]
            o, r, d, inf = sub.step(a[rows])
            self.last_done[copies] = sub.last_done
            self.last_reason_codes[copies] = sub.last_reason_codes
            self.last_costs[rows] = sub.last_costs.reshape(-1)
            if self.teams.per_episode and self.autoreset and sub.last_done[0]:
                (c,) = copies
                nxt = self._next_episode(c, sub.engine.state.stream[0].copy())
                o = nxt.reset()
                self._subs[g] = nxt
            obs[rows], rewards[rows], dones[rows] = o, r, d
            for j, e in enumerate(rows.tolist()):
                infos[e] = inf[j]
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Close the template env's renderer."""
        self.template.close()
