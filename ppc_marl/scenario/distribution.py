"""Team distributions: which team each copy of a batched env runs, episode by episode.

A :class:`TeamDistribution` is one of two forms (issue 24, item 1):

* **a list of scenarios** (``scenarios=[...]``): copy ``b`` runs ``scenarios[b % K]``
  for the env's whole life (the copies spread over the list in turn);
* **trees drawn per episode** (``n_agents=(lo, hi)``, ``max_degree=(lo, hi)``, a
  ``base`` scenario): copy ``b`` has ``n_agents`` fixed for the env's life (the sizes
  spread over the copies in turn, ``lo, lo + 1, ..., hi, lo, ...``: an SB3 ``VecEnv``
  has a fixed number of entries), and every episode draws a new tree of that size, its
  ``max_degree`` and tree seed drawn from the episode's seed (:meth:`episode_team`); the
  formation is drawn per episode as in every scenario.

Every team shares the observation size: ``n_slots`` (default: the largest degree any
team can have, at least 4) slots per agent. The env that runs a distribution is
:class:`ppc_marl.environments.teams.TeamBatchEnv`.

Reproducibility: episode ``k`` of a copy whose stream was seeded ``s`` runs
``episode_team(size, s, k)``; its first episode (``k = 0``) is that of
``parallel_env(scenario=episode_team(size, s, 0)).reset(seed=s)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .loading import load_scenario, random_tree_scenario
from .model import Scenario

__all__ = ["TeamDistribution", "DEFAULT_SLOTS", "TREE_SALT"]

#: Slots per agent at least (the env's default).
DEFAULT_SLOTS = 4
#: Mixed into an episode's seed for its tree draw (the formation's stream is untouched).
TREE_SALT = 0x7EA3_0024


def _pair(name: str, value, minimum: int) -> tuple[int, int]:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        value = (value, value)
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an integer or a (lo, hi) pair, got {value!r}") from None
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must hold integers, got {value!r}")
    lo, hi = int(lo), int(hi)
    if not minimum <= lo <= hi:
        raise ValueError(f"{name} must satisfy {minimum} <= lo <= hi, got ({lo}, {hi})")
    return lo, hi


@dataclass(frozen=True)
class TeamDistribution:
    """The teams of a batched env's copies (module docstring).

    Parameters
    ----------
    scenarios : sequence of str or Scenario, optional
        The list form: copy ``b`` runs ``scenarios[b % len(scenarios)]``.
    n_agents : int or (int, int), optional
        The per-episode form: team sizes, inclusive (at least 2).
    max_degree : int or (int, int)
        The per-episode form: the tree's largest allowed degree, drawn per episode,
        inclusive (at least 2; capped at ``n_agents - 1`` for small teams). Default (2, 4).
    base : str or Scenario
        The per-episode form: every other parameter of the team (default ``"default"``).
    n_slots : int, optional
        Neighbour slots per agent (default: the largest degree a team can have, at
        least ``DEFAULT_SLOTS``).

    Raises
    ------
    ValueError, TypeError
        Naming the field: neither or both forms, a bad range, a base with an explicit
        formation, ``n_slots`` below a team's largest degree.
    """

    scenarios: tuple = ()
    n_agents: tuple | int | None = None
    max_degree: tuple | int = (2, 4)
    base: str | Scenario = "default"
    n_slots: int | None = None
    _base: Scenario | None = field(default=None, init=False, repr=False, compare=False)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        s = object.__setattr__
        scenarios = tuple(
            load_scenario(x) if not isinstance(x, Scenario) else x for x in self.scenarios
        )
        s(self, "scenarios", scenarios)
        if bool(scenarios) == (self.n_agents is not None):
            raise ValueError("TeamDistribution: give either scenarios=[...] or n_agents=(lo, hi)")
        if scenarios:
            degree = max(int(x.graph.max_degree) for x in scenarios)
        else:
            s(self, "n_agents", _pair("n_agents", self.n_agents, 2))
            s(self, "max_degree", _pair("max_degree", self.max_degree, 2))
            base = self.base if isinstance(self.base, Scenario) else load_scenario(self.base)
            if base.positions is not None:
                raise ValueError(
                    f"TeamDistribution: base {base.name!r} gives its formation; trees drawn "
                    "per episode need a base that samples it (distance_range)"
                )
            s(self, "_base", base)
            degree = min(self.max_degree[1], self.n_agents[1] - 1)
        if self.n_slots is None:
            s(self, "n_slots", max(DEFAULT_SLOTS, degree))
        elif isinstance(self.n_slots, bool) or not isinstance(self.n_slots, (int, np.integer)):
            raise TypeError(f"n_slots must be an integer, got {self.n_slots!r}")
        elif self.n_slots < degree:
            raise ValueError(
                f"n_slots must be >= the largest degree a team can have ({degree}), "
                f"got {self.n_slots}"
            )

    @classmethod
    def from_spec(cls, spec: dict) -> TeamDistribution:
        """From a config mapping (``baselines/configs``' ``teams`` key).

        Parameters
        ----------
        spec : dict
            The class's parameters by name (lists are taken as tuples).

        Returns
        -------
        TeamDistribution
            ``TeamDistribution(**spec)``.

        Raises
        ------
        ValueError
            If ``spec`` has a key that is not a parameter (and as the class raises).
        TypeError
            As the class raises.
        """
        known = {"scenarios", "n_agents", "max_degree", "base", "n_slots"}
        bad = sorted(set(spec) - known)
        if bad:
            raise ValueError(f"teams: unknown keys {bad}; valid: {sorted(known)}")
        spec = dict(spec)
        for k in ("scenarios", "n_agents", "max_degree"):
            if isinstance(spec.get(k), list):
                spec[k] = tuple(spec[k])
        return cls(**spec)

    # ------------------------------------------------------------------ the copies
    @property
    def per_episode(self) -> bool:
        """Whether every episode draws a new tree (the per-episode form)."""
        return not self.scenarios

    def copy_sizes(self, n_copies: int) -> list[int]:
        """Team size of each of ``n_copies`` copies (fixed for the env's life).

        Parameters
        ----------
        n_copies : int
            Number of copies B.

        Returns
        -------
        list of int
            The list form: the size of copy ``b``'s scenario ``scenarios[b % K]``; the
            per-episode form: ``lo, lo + 1, ..., hi, lo, ...``.
        """
        if self.scenarios:
            k = len(self.scenarios)
            return [self.scenarios[b % k].n_agents for b in range(n_copies)]
        lo, hi = self.n_agents
        return [lo + b % (hi - lo + 1) for b in range(n_copies)]

    def copy_scenario(self, b: int) -> Scenario:
        """The list form: copy ``b``'s scenario.

        Parameters
        ----------
        b : int
            Copy index.

        Returns
        -------
        Scenario
            ``scenarios[b % len(scenarios)]``.

        Raises
        ------
        ValueError
            If the distribution draws its trees per episode.
        """
        if not self.scenarios:
            raise ValueError("copy_scenario: trees are drawn per episode (use episode_team)")
        return self.scenarios[b % len(self.scenarios)]

    def episode_team(self, n_agents: int, seed: int, episode: int) -> Scenario:
        """The per-episode form: the team of one episode of one copy.

        The team of episode ``episode`` (0, 1, ...) of a copy of ``n_agents`` agents
        whose stream was seeded ``seed``. The tree's ``max_degree`` (uniform in the range,
        capped at ``n_agents - 1``) and tree seed come from ``SeedSequence([TREE_SALT,
        seed, episode])``: the same team for the same arguments in every process, drawn
        apart from the formation's stream.

        Parameters
        ----------
        n_agents : int
            The copy's team size, in the ``n_agents`` range.
        seed : int
            The seed of the copy's stream.
        episode : int
            The episode's index in that stream, from 0.

        Returns
        -------
        Scenario
            A :func:`~ppc_marl.scenario.loading.random_tree_scenario` on ``base``, named
            ``tree_nN_dD_sS`` (kept built for later calls).

        Raises
        ------
        ValueError
            If the distribution is a list of scenarios, or ``n_agents`` is out of range.
        """
        if not self.per_episode:
            raise ValueError("episode_team: this distribution is a list of scenarios")
        lo, hi = self.n_agents
        if not lo <= n_agents <= hi:
            raise ValueError(f"n_agents must be in [{lo}, {hi}], got {n_agents}")
        words = np.random.SeedSequence([TREE_SALT, int(seed), int(episode)]).generate_state(2)
        d_lo, d_hi = self.max_degree
        d_hi = max(min(d_hi, n_agents - 1), 1)
        d_lo = min(d_lo, d_hi)
        degree = d_lo + int(words[0]) % (d_hi - d_lo + 1)
        key = (int(n_agents), int(words[1]) % 2**31, max(degree, 2))
        cache = self._cache
        if key not in cache:
            if len(cache) >= _CACHE_SIZE:
                cache.pop(next(iter(cache)))
            n, tree_seed, max_degree = key
            cache[key] = random_tree_scenario(
                n,
                seed=tree_seed,
                base=self._base,
                max_degree=max_degree,
                name=f"tree_n{n}_d{max_degree}_s{tree_seed}",
            )
        return cache[key]


#: Teams kept built per distribution (a tree scenario is validated once).
_CACHE_SIZE = 4096
