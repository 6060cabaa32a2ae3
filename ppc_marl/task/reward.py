"""The formation task's per-agent reward terms and safety cost.

Knows nothing of integrators: it reads what the monitor reports for one control period
(edge errors at the period's end, the worst margins and edge lengths over every physics
step inside it) and the actions taken. ``TERMS`` is the one list of terms: the
weights' dataclass, the names in infos, the term count and the columns of the compiled
scorer are derived from it.

Reward of agent ``i`` (``E_i``: its incident edges; every term is averaged over ``E_i``):

===============  =======  ==========================================================
term             default  value
===============  =======  ==========================================================
``distance``     1.0      ``-w mean_k |e_p,k| / rho_p_inf,k``
``orientation``  0.5      ``-w mean_k mean_n |e_q,k,n| / rho_q_inf,k``
``effort``       0.05     ``-w mean_c a_i,c^2`` (normalized action)
``envelope``     1.0      ``-w #{k in E_i: an envelope of k was left in the period}``
``constraint``   10.0     ``-w #{k in E_i: k collided or lost its link}``
``band``         0.5      ``+w`` fraction of ``E_i`` inside the steady-state band
===============  =======  ==========================================================

``reward = sum of the terms`` (exactly; tested). With ``team_reward`` every agent gets
the team mean of each term. The Safety-Gymnasium style ``cost`` of agent ``i`` sums three
flags over its edges: the envelope was left during the step, the edge collided, it lost
its link (so one edge costs 0 to 3).

A **diverged** copy (non-finite or degenerate state) fails everything: every edge counts
as left, collided and disconnected, and its errors as the worst a collision can have
(``|e_p| = d_des^2 + C_con``, ``|e_q| = pi``), so a blow-up costs at least as much as a
collision and never pays better.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core.envelopes import in_band
from ..core.jit import kernel
from ..core.records import (
    D_C_CON,
    D_D2,
    D_D_COL2,
    D_D_CON2,
    D_RHO_P_INF,
    D_RHO_Q_INF,
    E_EP,
    E_EQ,
    ME_WIN_D2_MAX,
    ME_WIN_D2_MIN,
    ME_WIN_MP,
    ME_WIN_MQ,
)

__all__ = [
    "TERMS",
    "TERM_NAMES",
    "N_TERMS",
    "RewardWeights",
    "score",
    "FLAG_NAMES",
    "terms_from_info",
]

#: (name, default weight) of every reward term, in the order of the compiled scorer.
TERMS = (
    ("distance", 1.0),
    ("orientation", 0.5),
    ("effort", 0.05),
    ("envelope", 1.0),
    ("constraint", 10.0),
    ("band", 0.5),
)
TERM_NAMES = tuple(name for name, _ in TERMS)
N_TERMS = len(TERMS)
T_DISTANCE, T_ORIENTATION, T_EFFORT, T_ENVELOPE, T_CONSTRAINT, T_BAND = (
    TERM_NAMES.index(k)
    for k in ("distance", "orientation", "effort", "envelope", "constraint", "band")
)
#: Per-edge flags of a period (columns of ``flags``).
FLAG_NAMES = ("envelope_left", "collided", "disconnected")
F_LEFT, F_COLLIDED, F_DISCONNECTED = 0, 1, 2


def _validate(self) -> None:
    for f in dataclasses.fields(self):
        v = getattr(self, f.name)
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"reward weight {f.name} must be a finite number >= 0, got {v!r}")


def _from_dict(cls, d: dict | None):
    """Weights from a mapping of term names to weights; absent terms keep their default.

    Parameters
    ----------
    d : dict or None
        ``{term: weight}``; None or empty: every default.

    Returns
    -------
    RewardWeights
        The validated weights.

    Raises
    ------
    TypeError
        If ``d`` names a term that does not exist.
    ValueError
        If a weight is not a finite number >= 0.
    """
    d = dict(d or {})
    unknown = sorted(set(d) - set(TERM_NAMES))
    if unknown:
        raise TypeError(f"unknown reward weight(s) {unknown}; valid: {list(TERM_NAMES)}")
    return cls(
        **{
            k: float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
            for k, v in d.items()
        }
    )


def _as_array(self) -> np.ndarray:
    """The weights as one array, in the order of ``TERM_NAMES``.

    Returns
    -------
    (N_TERMS,) float array
        The compiled scorer's weights.
    """
    return np.array([getattr(self, k) for k in TERM_NAMES], dtype=float)


_WEIGHTS_DOC = (
    """Weights of the reward terms (see :mod:`ppc_marl.task.reward`); >= 0.

    Parameters
    ----------
"""
    + "".join(
        f"    {name} : float\n        Weight of the ``{name}`` term (default {w:g}).\n"
        for name, w in TERMS
    )
    + """
    Raises
    ------
    ValueError
        If a weight is not a finite number >= 0 (a bool is not a number here).
    """
)

#: Weights of the reward terms (fields and defaults from ``TERMS``; all must be >= 0).
RewardWeights = dataclasses.make_dataclass(
    "RewardWeights",
    [(name, float, dataclasses.field(default=w)) for name, w in TERMS],
    frozen=True,
    namespace={
        "__post_init__": _validate,
        "from_dict": classmethod(_from_dict),
        "as_array": _as_array,
        "__doc__": _WEIGHTS_DOC,
        "__module__": __name__,
    },
)


@kernel(internal=True)
def score(
    err, norm_actions, me, design, topo, weights, team, diverged, terms, costs, flags
) -> None:
    """Score one control period of one copy.

    err (M, EDGE_ERR): errors at the period's end; norm_actions (N, 6); me (M, MON_EDGE):
    the copy's monitor rows (its window is the period); weights (N_TERMS,). Writes flags
    (M, 3) (``FLAG_NAMES``), terms (N_TERMS, N) and costs (N,).
    """
    m = err.shape[0]
    n = topo.ptr.shape[0] - 1
    for k in range(m):
        if diverged:
            flags[k, F_LEFT] = flags[k, F_COLLIDED] = flags[k, F_DISCONNECTED] = 1.0
            continue
        flags[k, F_LEFT] = 1.0 if (me[k, ME_WIN_MP] <= 0.0 or me[k, ME_WIN_MQ] <= 0.0) else 0.0
        flags[k, F_COLLIDED] = 1.0 if me[k, ME_WIN_D2_MIN] <= design[k, D_D_COL2] else 0.0
        flags[k, F_DISCONNECTED] = 1.0 if me[k, ME_WIN_D2_MAX] >= design[k, D_D_CON2] else 0.0
    for i in range(n):
        deg = topo.ptr[i + 1] - topo.ptr[i]
        sp = sq = sv = sc = sb = cost = 0.0
        for idx in range(topo.ptr[i], topo.ptr[i + 1]):
            k = topo.inc[idx, 1]
            q0, q1, q2 = err[k, E_EQ], err[k, E_EQ + 1], err[k, E_EQ + 2]
            ep = abs(err[k, E_EP])
            eq = (abs(q0) + abs(q1) + abs(q2)) / 3.0
            if diverged or not (math.isfinite(ep) and math.isfinite(eq)):
                ep, eq = design[k, D_D2] + design[k, D_C_CON], math.pi
            elif in_band(err[k, E_EP], q0, q1, q2, design[k, D_RHO_P_INF], design[k, D_RHO_Q_INF]):
                sb += 1.0
            sp += ep / design[k, D_RHO_P_INF]
            sq += eq / design[k, D_RHO_Q_INF]
            sv += flags[k, F_LEFT]
            sc += 1.0 if (flags[k, F_COLLIDED] > 0 or flags[k, F_DISCONNECTED] > 0) else 0.0
            cost += flags[k, F_LEFT] + flags[k, F_COLLIDED] + flags[k, F_DISCONNECTED]
        a2 = 0.0
        for c in range(6):
            a2 += norm_actions[i, c] * norm_actions[i, c]
        terms[T_DISTANCE, i] = -weights[T_DISTANCE] * sp / deg
        terms[T_ORIENTATION, i] = -weights[T_ORIENTATION] * sq / deg
        terms[T_EFFORT, i] = -weights[T_EFFORT] * a2 / 6.0
        terms[T_ENVELOPE, i] = -weights[T_ENVELOPE] * sv
        terms[T_CONSTRAINT, i] = -weights[T_CONSTRAINT] * sc
        terms[T_BAND, i] = weights[T_BAND] * sb / deg
        costs[i] = cost
    if team:
        for r in range(terms.shape[0]):
            mean = 0.0
            for i in range(n):
                mean += terms[r, i]
            mean /= n
            for i in range(n):
                terms[r, i] = mean


def terms_from_info(info: dict) -> dict:
    """The reward terms of an env info (its ``reward_<term>`` entries) as ``{term: value}``.

    Parameters
    ----------
    info : dict
        One agent's info of a step (it has a ``reward_<term>`` entry per term).

    Returns
    -------
    dict of str to float
        The value of every term of ``TERM_NAMES``, by name.

    Raises
    ------
    KeyError
        If ``info`` lacks a term's entry.
    """
    return {name: info[f"reward_{name}"] for name in TERM_NAMES}
