"""The formation task: per-agent reward terms, safety costs and episode end.

Knows nothing of integrators: it reads what the simulator reports for one control
period (edge errors at the period's end, and the worst margins and edge lengths over
every physics step inside it) and the actions taken.

Reward of agent ``i`` (``E_i``: its incident edges; every term is averaged over ``E_i``)::

    distance    = -w_distance    mean_k |e_p,k| / rho_p_inf,k
    orientation = -w_orientation mean_k mean_n |e_q,k,n| / rho_q_inf,k
    effort      = -w_effort      mean_c a_i,c^2              (normalized action)
    envelope    = -w_envelope    #{k in E_i: an envelope of k was left in the period}
    constraint  = -w_constraint  #{k in E_i: k collided or lost connectivity}
    band        = +w_band        fraction of E_i inside the steady-state band

``reward = sum of the terms`` (exactly; tested). With ``team_reward`` every agent gets
the team mean of each term. The Safety-Gymnasium style ``cost`` of agent ``i`` counts
its edges whose envelope was left plus its edges that collided or lost connectivity.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

__all__ = [
    "RewardWeights",
    "FormationTask",
    "StepOutcome",
    "TERMINATION_REASONS",
    "REASON_CODES",
    "end_reason",
]

TERMINATION_REASONS = ("collision", "connectivity", "singularity", "envelope")
#: Codes of :func:`end_reason` (0: the episode goes on), in order of precedence.
REASON_CODES = (None, "diverged", *TERMINATION_REASONS)
TERM_NAMES = ("distance", "orientation", "effort", "envelope", "constraint", "band")


@njit(cache=True)
def _score(e_p, e_q, actions, min_mp, min_mq, min_d2, max_d2, d_col2, d_con2, rho_p_inf,
           rho_q_inf, ptr, edg, w, team, terms, costs, flags, viol_count):  # fmt: skip
    """Per-edge flags (M, 3: violated, collided, disconnected), terms (6, N), costs (N,)."""
    m = e_p.shape[0]
    n = ptr.shape[0] - 1
    err_p = np.empty(m)
    err_q = np.empty(m)
    band = np.empty(m)
    for k in range(m):
        flags[k, 0] = 1.0 if (min_mp[k] <= 0.0 or min_mq[k] <= 0.0) else 0.0
        flags[k, 1] = 1.0 if min_d2[k] <= d_col2[k] else 0.0
        flags[k, 2] = 1.0 if max_d2[k] >= d_con2[k] else 0.0
        ep = abs(e_p[k])
        eq = (abs(e_q[k, 0]) + abs(e_q[k, 1]) + abs(e_q[k, 2])) / 3.0
        qmax = max(abs(e_q[k, 0]), abs(e_q[k, 1]), abs(e_q[k, 2]))
        finite = np.isfinite(ep) and np.isfinite(eq)
        err_p[k] = ep / rho_p_inf[k] if finite else 0.0
        err_q[k] = eq / rho_q_inf[k] if finite else 0.0
        band[k] = 1.0 if (finite and ep <= rho_p_inf[k] and qmax <= rho_q_inf[k]) else 0.0
    for i in range(n):
        deg = ptr[i + 1] - ptr[i]
        sp = sq = sv = sc = sb = 0.0
        for idx in range(ptr[i], ptr[i + 1]):
            k = edg[idx]
            sp += err_p[k]
            sq += err_q[k]
            sv += flags[k, 0]
            sc += 1.0 if (flags[k, 1] > 0 or flags[k, 2] > 0) else 0.0
            sb += band[k]
        a2 = 0.0
        for c in range(6):
            a2 += actions[i, c] * actions[i, c]
        viol_count[i] = sv
        terms[0, i] = -w[0] * sp / deg
        terms[1, i] = -w[1] * sq / deg
        terms[2, i] = -w[2] * a2 / 6.0
        terms[3, i] = -w[3] * sv
        terms[4, i] = -w[4] * sc
        terms[5, i] = w[5] * sb / deg
        c_i = 0.0
        for idx in range(ptr[i], ptr[i + 1]):
            k = edg[idx]
            c_i += flags[k, 0] + flags[k, 1] + flags[k, 2]
        costs[i] = c_i
    if team:
        for r in range(6):
            mean = 0.0
            for i in range(n):
                mean += terms[r, i]
            mean /= n
            for i in range(n):
                terms[r, i] = mean


@njit(cache=True)
def _any_flag(flags, col) -> bool:
    for k in range(flags.shape[0]):
        if flags[k, col] > 0:
            return True
    return False


@njit(cache=True)
def end_reason(diverged, flags, singular, term_on) -> int:
    """Why the episode ends, as an index of ``REASON_CODES`` (0: it goes on).

    flags : (M, 3) from ``_score``; term_on : (4,) bool, ``TERMINATION_REASONS`` enabled.
    Divergence always ends it; then collision, connectivity, singularity, envelope.
    """
    if diverged:
        return 1
    if term_on[0] and _any_flag(flags, 1):
        return 2
    if term_on[1] and _any_flag(flags, 2):
        return 3
    if term_on[2] and singular:
        return 4
    if term_on[3] and _any_flag(flags, 0):
        return 5
    return 0


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring); all must be >= 0."""

    distance: float = 1.0
    orientation: float = 0.5
    effort: float = 0.05
    envelope: float = 1.0
    constraint: float = 10.0
    band: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"reward weight {f.name} must be a finite number >= 0, got {v!r}")

    @classmethod
    def from_dict(cls, d: dict | None) -> RewardWeights:
        d = dict(d or {})
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise TypeError(f"unknown reward weight(s) {unknown}; valid: {valid}")
        return cls(**{k: float(v) for k, v in d.items()})


@dataclass
class StepOutcome:
    """What the task makes of one control period (arrays over agents / edges)."""

    rewards: np.ndarray  # (N,) = terms.sum(axis=0)
    terms: np.ndarray  # (6, N), rows in TERM_NAMES order
    costs: np.ndarray  # (N,)
    edge_violated: np.ndarray  # (M,) bool: an envelope was left during the period
    edge_collided: np.ndarray  # (M,) bool
    edge_disconnected: np.ndarray  # (M,) bool
    agent_violations: np.ndarray  # (N,) edges of each agent whose envelope was left
    terminated: bool
    reason: str | None


class FormationTask:
    """Rewards, costs and termination of a scenario's formation task.

    Parameters
    ----------
    scenario : Scenario
    weights : RewardWeights or dict
    team_reward : bool
        Every agent receives the team mean of each reward term.
    terminate_on : tuple of str
        Any of ``TERMINATION_REASONS``; the episode ends for all agents at the first.
    """

    def __init__(self, scenario, weights=None, team_reward=False,
                 terminate_on=("collision", "connectivity", "singularity")):  # fmt: skip
        self.scenario = scenario
        self.weights = (
            weights if isinstance(weights, RewardWeights) else RewardWeights.from_dict(weights)
        )
        self.team_reward = bool(team_reward)
        bad = sorted(set(terminate_on) - set(TERMINATION_REASONS))
        if bad:
            raise ValueError(f"terminate_on: unknown reason(s) {bad}; valid: {TERMINATION_REASONS}")
        self.terminate_on = tuple(terminate_on)
        ptr, _, edg, _ = scenario.graph.csr
        self._ptr = ptr
        self._edg = edg
        self._d_col2 = scenario.d_col**2
        self._d_con2 = scenario.d_con**2
        self._w = np.array([getattr(self.weights, k) for k in TERM_NAMES], dtype=float)
        #: (4,) bool: which of ``TERMINATION_REASONS`` end an episode
        self.term_on = np.array([r in self.terminate_on for r in TERMINATION_REASONS])

    def evaluate(self, e_p, e_q, actions, min_mp, min_mq, min_d2, max_d2, singular, diverged):
        """Score one control period.

        e_p : (M,) and e_q : (M, 3) at the period's end; actions : (N, 6) normalized
        (clipped) actions; min_mp, min_mq : (M,) worst normalized margins over the
        period's physics steps; min_d2, max_d2 : (M,) extreme squared edge lengths;
        singular, diverged : bool.
        """
        s = self.scenario
        terms = np.zeros((6, s.n_agents))
        costs = np.zeros(s.n_agents)
        flags = np.zeros((s.n_edges, 3))
        viol_count = np.zeros(s.n_agents)
        _score(e_p, e_q, actions, min_mp, min_mq, min_d2, max_d2, self._d_col2, self._d_con2,
               s.rho_p_inf, s.rho_q_inf, self._ptr, self._edg, self._w, self.team_reward, terms,
               costs, flags, viol_count)  # fmt: skip
        rewards = terms.sum(axis=0)
        violated = flags[:, 0] > 0
        collided = flags[:, 1] > 0
        disconnected = flags[:, 2] > 0
        reason = REASON_CODES[end_reason(bool(diverged), flags, bool(singular), self.term_on)]
        return StepOutcome(rewards, terms, costs, violated, collided, disconnected, viol_count,
                           reason is not None, reason)  # fmt: skip

    @property
    def term_names(self) -> tuple[str, ...]:
        return TERM_NAMES
