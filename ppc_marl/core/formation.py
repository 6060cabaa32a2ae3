"""Formation geometry: edge errors, envelopes at a time, and one agent's local view.

Edge ``k = (l_k, m_k)`` (``eq:e_p_k_deriv`` ff.; the sign of ``e_q`` is the one under
which ``e_dot = Fbar Dbar^T J v`` holds, see PAPER-NOTES)::

    e_p,k = ||p_l - p_m||^2 - d_k^2                 [m^2]
    e_q,k = wrap(q_l - q_m - q_des,k)               [rad], wrapped to (-pi, pi]

Every consumer (the monitor, the controllers' team laws, the observations) computes
them here, so there is one definition.
"""

from __future__ import annotations

from .envelopes import rho_exp, rho_p_at
from .jit import kernel
from .kinematics import euler_from_quat, wrap_angle
from .records import (
    D_C_COL,
    D_C_CON,
    D_D2,
    D_L_P,
    D_L_Q,
    D_Q_DES,
    D_RHO_P_FLOOR,
    D_RHO_Q0,
    D_RHO_Q_INF,
    E_EP,
    E_EQ,
    E_RHO_P,
    E_RHO_Q,
    L_C_COL,
    L_C_CON,
    L_D2,
    L_E_P,
    L_E_Q,
    L_EULER,
    L_REL_P,
    L_RHO_P,
    L_RHO_Q,
    L_VEL,
    X_QUAT,
    X_V,
    X_W,
)

__all__ = ["team_euler", "edge_errors", "edge_errors_given", "gather_view"]


@kernel
def team_euler(x, euler) -> None:
    """ZYX Euler angles of every agent: ``x`` (N, NX) -> ``euler`` (N, 3) [rad]."""
    q = X_QUAT
    for i in range(x.shape[0]):
        euler[i, 0], euler[i, 1], euler[i, 2] = euler_from_quat(
            x[i, q], x[i, q + 1], x[i, q + 2], x[i, q + 3]
        )


@kernel(inline=True)
def _same_rho_p(design, k) -> bool:
    return (
        design[k, D_RHO_P_FLOOR] == design[k - 1, D_RHO_P_FLOOR]
        and design[k, D_L_P] == design[k - 1, D_L_P]
    )


@kernel(inline=True)
def _same_rho_q(design, k) -> bool:
    return (
        design[k, D_RHO_Q0] == design[k - 1, D_RHO_Q0]
        and design[k, D_RHO_Q_INF] == design[k - 1, D_RHO_Q_INF]
        and design[k, D_L_Q] == design[k - 1, D_L_Q]
    )


@kernel(internal=True)
def edge_errors(x, t, topo, design, euler, err) -> None:
    """Every edge's errors and envelopes at state ``x`` and time ``t`` into ``err`` (M, EDGE_ERR).

    ``x`` is (N, NX), ``t`` in [s]; ``err`` gets ``e_p`` [m^2], wrapped ``e_q`` [rad],
    ``rho_p``, ``rho_q``; ``euler`` (N, 3) is written with every agent's ZYX angles.
    """
    team_euler(x, euler)
    edge_errors_given(x, t, topo, design, euler, err)


@kernel(internal=True)
def edge_errors_given(x, t, topo, design, euler, err) -> None:
    """:func:`edge_errors` with ``euler`` (N, 3) already holding the angles of ``x``."""
    for k in range(topo.ends.shape[0]):
        a, b = topo.ends[k, 0], topo.ends[k, 1]
        d = 0.0
        for c in range(3):
            dd = x[a, c] - x[b, c]
            d += dd * dd
        err[k, E_EP] = d - design[k, D_D2]
        for n in range(3):
            err[k, E_EQ + n] = wrap_angle(euler[a, n] - euler[b, n] - design[k, D_Q_DES + n])
        # edges usually share their envelope parameters: the previous edge's envelope is
        # then reused (the same expression, one exp fewer)
        if k > 0 and _same_rho_p(design, k):
            err[k, E_RHO_P] = err[k - 1, E_RHO_P]
        else:
            err[k, E_RHO_P] = rho_p_at(t, design[k, D_RHO_P_FLOOR], design[k, D_L_P])
        if k > 0 and _same_rho_q(design, k):
            err[k, E_RHO_Q] = err[k - 1, E_RHO_Q]
        else:
            err[k, E_RHO_Q] = rho_exp(
                t, design[k, D_RHO_Q0], design[k, D_RHO_Q_INF], design[k, D_L_Q]
            )


@kernel(internal=True)
def gather_view(x, i, topo, design, err, euler, view) -> int:
    """Fill ``view`` with agent ``i``'s local data; returns the number of slots used.

    ``view`` is a :class:`~ppc_marl.core.records.LocalView`; slots in incident-edge order.

    Reads only agent ``i``'s own state, its neighbours' positions, and the errors and
    envelopes of its own edges (``err`` from :func:`edge_errors`).
    """
    lo, hi = topo.ptr[i], topo.ptr[i + 1]
    sl = view.slots
    for s in range(hi - lo):
        j, k, sgn = topo.inc[lo + s, 0], topo.inc[lo + s, 1], float(topo.inc[lo + s, 2])
        for c in range(3):
            sl[s, L_REL_P + c] = x[i, c] - x[j, c]
            sl[s, L_E_Q + c] = sgn * err[k, E_EQ + c]
        sl[s, L_E_P] = err[k, E_EP]
        sl[s, L_D2] = design[k, D_D2]
        sl[s, L_C_COL] = design[k, D_C_COL]
        sl[s, L_C_CON] = design[k, D_C_CON]
        sl[s, L_RHO_P] = err[k, E_RHO_P]
        sl[s, L_RHO_Q] = err[k, E_RHO_Q]
    own = view.own
    for c in range(3):
        own[L_VEL + c] = x[i, X_V + c]
        own[L_VEL + 3 + c] = x[i, X_W + c]
        own[L_EULER + c] = euler[i, c]
    return hi - lo
