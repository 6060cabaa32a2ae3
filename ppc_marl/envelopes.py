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
from numba import njit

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
]

#: Relative distance to the bound at which a normalized error is held when it reaches it.
BOUNDARY_HOLD = 1e-6


@njit(cache=True)
def rho_exp(t: float, rho0: float, rho_inf: float, rate: float) -> float:
    """Exponential performance function ``(rho0 - rho_inf) exp(-rate t) + rho_inf``."""
    return (rho0 - rho_inf) * math.exp(-rate * t) + rho_inf


@njit(cache=True)
def rho_p_normalized(t: float, rho_p_inf: float, c_col: float, c_con: float, l_p: float) -> float:
    """The paper's normalized distance performance function ``rho_p,k(t)``; ``rho_p(0) = 1``.

    ``rho_p_inf`` [m^2] bounds the steady-state squared-distance error: the envelope is
    ``(-C_col rho_p, C_con rho_p)`` and ``max(C_col, C_con) rho_p(inf) = rho_p_inf``.
    """
    floor = rho_p_inf / max(c_col, c_con)
    return (1.0 - floor) * math.exp(-l_p * t) + floor


@njit(cache=True)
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


@njit(cache=True)
def eps_dist(xi: float, c_col: float, c_con: float) -> float:
    """Transformed distance error ``eps_p(xi)`` (``eq:epsilon_p_k``), ``xi in (-C_col, C_con)``."""
    return math.log((1.0 + xi / c_col) / (1.0 - xi / c_con))


@njit(cache=True)
def r_dist(xi: float, c_col: float, c_con: float) -> float:
    """``d eps_p / d xi = (C_col + C_con) / ((C_col + xi)(C_con - xi))``."""
    return (c_col + c_con) / ((c_col + xi) * (c_con - xi))


@njit(cache=True)
def eps_sym(xi: float) -> float:
    """Transformed error ``ln((1 + xi)/(1 - xi))`` (``eq:epsilon_q_k``, ``eq:epsilon_v``)."""
    return math.log((1.0 + xi) / (1.0 - xi))


@njit(cache=True)
def r_sym(xi: float) -> float:
    """``d eps / d xi = 2 / (1 - xi^2)``."""
    return 2.0 / (1.0 - xi * xi)


@njit(cache=True)
def margin_dist(xi: float, c_col: float, c_con: float) -> float:
    """Normalized margin ``min(1 + xi/C_col, 1 - xi/C_con)``: 1 at ``e_p = 0``, <= 0 outside."""
    return min(1.0 + xi / c_col, 1.0 - xi / c_con)


@njit(cache=True)
def margin_sym(xi: float) -> float:
    """Normalized margin ``1 - |xi|``: 1 at zero error, <= 0 outside the envelope."""
    return 1.0 - abs(xi)


def rho_exp_array(t: np.ndarray, rho0, rho_inf, rate) -> np.ndarray:
    """Vectorized :func:`rho_exp` for plotting and metrics (numpy broadcasting)."""
    t = np.asarray(t, dtype=float)
    return (np.asarray(rho0) - np.asarray(rho_inf)) * np.exp(-np.asarray(rate) * t) + np.asarray(
        rho_inf
    )
