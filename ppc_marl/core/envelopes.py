"""Performance functions, normalized errors and transformed errors (paper Sec. 4.2-4.3).

Edge errors (``eq:e_p_k_deriv`` ff.; the sign of ``e_q`` is the one under which
``e_dot = Fbar Dbar^T J v`` holds, ``q_l - q_m``, not the problem statement's ``q_m - q_l``)::

    e_p,k = ||p_l - p_m||^2 - d_k^2                 [m^2]
    e_q,k = wrap(q_l - q_m - q_des,k)               [rad], wrapped to (-pi, pi]

Performance functions (``eq:ppc ineq``)::

    rho_p,k(t) = (1 - rho_p_inf / C_max) exp(-l_p t) + rho_p_inf / C_max   (dimensionless)
    rho_q,k(t) = (rho_q0 - rho_q_inf) exp(-l_q t) + rho_q_inf              [rad]
    rho_v,i(t) = (rho_v0 - rho_v_inf) exp(-l_v t) + rho_v_inf              [m/s or rad/s]

with ``C_max = max(C_col, C_con)``. Prescribed performance means

    -C_col rho_p < e_p < C_con rho_p,   |e_q,n| < rho_q,   |e_v,m| < rho_v.

Normalized errors ``xi = e / rho`` (``eq:ksi_k``) live in ``(-C_col, C_con)`` (distance)
and ``(-1, 1)`` (orientation, velocity). Transformed errors and their derivatives
(``eq:epsilon_p_k``, ``eq:epsilon_q_k``, ``eq:epsilon_v``)::

    eps_p = ln((1 + xi/C_col) / (1 - xi/C_con)),  r_p = (C_col + C_con) / ((C_col + xi)(C_con - xi))
    eps   = ln((1 + xi) / (1 - xi)),              r   = 2 / (1 - xi^2)

At the boundary the transforms are infinite. The controller never evaluates them
there: it holds ``xi`` at ``BOUNDARY_HOLD`` (a fraction of the interval width) inside
the open interval and reports the event (see :func:`clamp_open`).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel

__all__ = [
    "BOUNDARY_HOLD",
    "rho_exp",
    "rho_p_normalized",
    "clamp_open",
    "eps_dist",
    "r_dist",
    "eps_sym",
    "r_sym",
    "margin_dist",
    "margin_sym",
    "rho_p_at",
    "rho_p_floor",
    "edge_margins",
    "in_band",
    "rho_exp_array",
]

#: Relative distance to the bound at which a normalized error is held when it reaches it.
BOUNDARY_HOLD = 1e-6


@kernel(inline=True)
def rho_exp(t: float, rho0: float, rho_inf: float, rate: float) -> float:
    """Exponential performance function ``(rho0 - rho_inf) exp(-rate t) + rho_inf``."""
    return (rho0 - rho_inf) * math.exp(-rate * t) + rho_inf


@kernel(inline=True)
def rho_p_at(t: float, floor: float, l_p: float) -> float:
    """``rho_p,k(t)`` from its precomputed floor ``rho_p_inf / max(C_col, C_con)``."""
    return (1.0 - floor) * math.exp(-l_p * t) + floor


@kernel
def rho_p_normalized(t: float, rho_p_inf: float, c_col: float, c_con: float, l_p: float) -> float:
    """The paper's normalized distance performance function ``rho_p,k(t)``; ``rho_p(0) = 1``.

    ``rho_p_inf`` [m^2] bounds the steady-state squared-distance error: the envelope is
    ``(-C_col rho_p, C_con rho_p)`` and ``max(C_col, C_con) rho_p(inf) = rho_p_inf``.
    """
    return rho_p_at(t, rho_p_inf / max(c_col, c_con), l_p)


def rho_p_floor(rho_p_inf, c_col, c_con) -> np.ndarray:
    """``rho_p(inf) = rho_p_inf / max(C_col, C_con)`` per edge (numpy), the one definition."""
    return np.asarray(rho_p_inf, dtype=float) / np.maximum(c_col, c_con)


@kernel(inline=True)
def clamp_open(xi: float, lo: float, hi: float) -> tuple[float, bool]:
    """Hold ``xi`` inside ``(lo, hi)`` at ``BOUNDARY_HOLD * (hi - lo)`` from a bound.

    Returns the held value and whether holding was needed (the error reached its bound,
    or was NaN, which is held at zero error, i.e. no push, when 0 lies in the interval).
    """
    pad = BOUNDARY_HOLD * (hi - lo)
    if xi != xi:
        return (0.0 if lo < 0.0 < hi else 0.5 * (lo + hi)), True
    if xi < lo + pad:
        return lo + pad, True
    if xi > hi - pad:
        return hi - pad, True
    return xi, False


@kernel(inline=True)
def eps_dist(xi: float, c_col: float, c_con: float) -> float:
    """Transformed distance error ``eps_p(xi)`` (``eq:epsilon_p_k``), ``xi in (-C_col, C_con)``."""
    return math.log((1.0 + xi / c_col) / (1.0 - xi / c_con))


@kernel(inline=True)
def r_dist(xi: float, c_col: float, c_con: float) -> float:
    """``d eps_p / d xi = (C_col + C_con) / ((C_col + xi)(C_con - xi))``."""
    return (c_col + c_con) / ((c_col + xi) * (c_con - xi))


@kernel(inline=True)
def eps_sym(xi: float) -> float:
    """Transformed error ``ln((1 + xi)/(1 - xi))`` (``eq:epsilon_q_k``, ``eq:epsilon_v``)."""
    return math.log((1.0 + xi) / (1.0 - xi))


@kernel(inline=True)
def r_sym(xi: float) -> float:
    """``d eps / d xi = 2 / (1 - xi^2)``."""
    return 2.0 / (1.0 - xi * xi)


@kernel(inline=True)
def margin_dist(xi: float, c_col: float, c_con: float) -> float:
    """Normalized margin ``min(1 + xi/C_col, 1 - xi/C_con)``: 1 at ``e_p = 0``, <= 0 outside."""
    return min(1.0 + xi / c_col, 1.0 - xi / c_con)


@kernel(inline=True)
def margin_sym(xi: float) -> float:
    """Normalized margin ``1 - |xi|``: 1 at zero error, <= 0 outside the envelope."""
    return 1.0 - abs(xi)


@kernel(inline=True)
def edge_margins(e_p, q0, q1, q2, rho_p, rho_q, c_col, c_con):
    """Normalized margins ``(m_p, m_q)`` of one edge.

    ``e_p`` [m^2] and the orientation errors ``q0, q1, q2`` [rad] against the envelopes
    ``rho_p`` (normalized) and ``rho_q`` [rad]; a non-finite error has margin ``-inf`` (it
    is no margin at all).
    """
    mp = margin_dist(e_p / rho_p, c_col, c_con)
    mq = min(margin_sym(q0 / rho_q), margin_sym(q1 / rho_q), margin_sym(q2 / rho_q))
    if not (mp == mp):
        mp = -math.inf
    if not (mq == mq and abs(q0) + abs(q1) + abs(q2) < math.inf):
        mq = -math.inf
    return mp, mq


@kernel(inline=True)
def in_band(e_p, q0, q1, q2, rho_p_inf, rho_q_inf) -> bool:
    """Whether one edge is inside the steady-state band.

    ``|e_p| <= rho_p_inf`` [m^2] and every ``|e_q,n| <= rho_q_inf`` [rad] (False for
    non-finite errors).
    """
    return (
        abs(e_p) <= rho_p_inf
        and abs(q0) <= rho_q_inf
        and abs(q1) <= rho_q_inf
        and abs(q2) <= rho_q_inf
    )


def rho_exp_array(t: np.ndarray, rho0, rho_inf, rate) -> np.ndarray:
    """Vectorized :func:`rho_exp` for plotting and metrics (numpy broadcasting)."""
    t = np.asarray(t, dtype=float)
    return (np.asarray(rho0) - np.asarray(rho_inf)) * np.exp(-np.asarray(rate) * t) + np.asarray(
        rho_inf
    )
