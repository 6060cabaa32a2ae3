"""Envelope bookkeeping at every physics step: what the judge knows of a trajectory.

:func:`track` updates a copy's :class:`~ppc_marl.core.records.Monitor` (columns
``MON_EDGE``, ``MON_AGENT``, ``Count``) from its state at time ``t``: the distance and
orientation margins of every edge (against the envelopes of ``eq:ppc ineq``), the
extreme edge lengths (collisions at ``d_col``, lost links at ``d_con``), the Euler
singularity, first-exit times and step counts. It knows no controller: the
controller's own envelope (PPC's velocity level) is tracked by
:func:`ppc_marl.sim.closed_loop.track_own` with the controller's margin function.
"""

from __future__ import annotations

import math

from ..core.envelopes import edge_margins
from ..core.formation import edge_errors, edge_errors_given
from ..core.jit import kernel
from ..core.records import (
    D_C_COL,
    D_C_CON,
    D_D2,
    D_D_COL2,
    D_D_CON2,
    E_EP,
    E_EQ,
    E_RHO_P,
    E_RHO_Q,
    MA_MIN_MV,
    MA_T_EXIT_V,
    ME_MAX_D2,
    ME_MIN_D2,
    ME_MIN_MP,
    ME_MIN_MQ,
    ME_T_COLL,
    ME_T_CONN,
    ME_T_EXIT_P,
    ME_T_EXIT_Q,
    ME_WIN_D2_MAX,
    ME_WIN_D2_MIN,
    ME_WIN_MP,
    ME_WIN_MQ,
    Count,
)

__all__ = ["track", "reset_window", "reset_monitor", "mark_diverged", "margins_at"]


@kernel(inline=True)
def reset_window(me) -> None:
    """Start a new control period's window in one copy's edge rows ``me`` (M, MON_EDGE)."""
    for k in range(me.shape[0]):
        me[k, ME_WIN_MP] = math.inf
        me[k, ME_WIN_MQ] = math.inf
        me[k, ME_WIN_D2_MIN] = math.inf
        me[k, ME_WIN_D2_MAX] = -math.inf


@kernel(internal=True)
def reset_monitor(monitor, b) -> None:
    """Fresh bookkeeping for copy ``b``'s new episode."""
    me, ma, c = monitor.edge[b], monitor.agent[b], monitor.counts[b]
    for k in range(me.shape[0]):
        for col in range(me.shape[1]):
            me[k, col] = math.inf
        me[k, ME_WIN_D2_MAX] = -math.inf
        me[k, ME_MAX_D2] = -math.inf
    for i in range(ma.shape[0]):
        for col in range(ma.shape[1]):
            ma[i, col] = math.inf
    for col in range(c.shape[0]):
        c[col] = 0.0


@kernel(internal=True)
def track(x, t, b, setup, monitor, w, euler_known) -> bool:
    """Bookkeeping of copy ``b`` at state ``x`` (N, NX) and time ``t`` [s].

    Leaves the edge errors, envelopes and Euler angles of ``x`` in the work arrays
    (``w.err``, ``w.euler``) for the caller to reuse; ``euler_known``: ``w.euler``
    already holds the angles of ``x``. Returns whether a distance or orientation
    envelope is left at ``x``.
    """
    design = setup.design
    err = w.err
    if euler_known:
        edge_errors_given(x, t, setup.topo, design, w.euler, err)
    else:
        edge_errors(x, t, setup.topo, design, w.euler, err)
    me = monitor.edge[b]
    viol = coll = conn = False
    for k in range(err.shape[0]):
        mp, mq = edge_margins(
            err[k, E_EP],
            err[k, E_EQ],
            err[k, E_EQ + 1],
            err[k, E_EQ + 2],
            err[k, E_RHO_P],
            err[k, E_RHO_Q],
            design[k, D_C_COL],
            design[k, D_C_CON],
        )
        me[k, ME_WIN_MP] = min(me[k, ME_WIN_MP], mp)
        me[k, ME_WIN_MQ] = min(me[k, ME_WIN_MQ], mq)
        me[k, ME_MIN_MP] = min(me[k, ME_MIN_MP], mp)
        me[k, ME_MIN_MQ] = min(me[k, ME_MIN_MQ], mq)
        if mp <= 0.0:
            viol = True
            me[k, ME_T_EXIT_P] = min(me[k, ME_T_EXIT_P], t)
        if mq <= 0.0:
            viol = True
            me[k, ME_T_EXIT_Q] = min(me[k, ME_T_EXIT_Q], t)
        d2 = err[k, E_EP] + design[k, D_D2]
        me[k, ME_WIN_D2_MIN] = min(me[k, ME_WIN_D2_MIN], d2)
        me[k, ME_WIN_D2_MAX] = max(me[k, ME_WIN_D2_MAX], d2)
        me[k, ME_MIN_D2] = min(me[k, ME_MIN_D2], d2)
        me[k, ME_MAX_D2] = max(me[k, ME_MAX_D2], d2)
        if d2 <= design[k, D_D_COL2]:
            coll = True
            me[k, ME_T_COLL] = min(me[k, ME_T_COLL], t)
        if d2 >= design[k, D_D_CON2]:
            conn = True
            me[k, ME_T_CONN] = min(me[k, ME_T_CONN], t)
    sing = False
    for i in range(x.shape[0]):
        if abs(w.euler[i, 1]) >= setup.physics.theta_max:
            sing = True
    c = monitor.counts[b]
    if viol:
        c[Count.VIOL_STEPS] += 1
    if coll:
        c[Count.COLL_STEPS] += 1
    if conn:
        c[Count.CONN_STEPS] += 1
    if sing:
        c[Count.SING_STEPS] += 1
    return viol


@kernel(inline=True)
def mark_diverged(monitor, b, t) -> None:
    """Copy ``b``'s state became non-finite or degenerate at time ``t``: it failed.

    It failed every envelope from here on (its margins are minus infinity).
    """
    me = monitor.edge[b]
    monitor.counts[b, Count.DIVERGED] = 1.0
    for k in range(me.shape[0]):
        for col in (ME_WIN_MP, ME_WIN_MQ, ME_MIN_MP, ME_MIN_MQ):
            me[k, col] = -math.inf
        me[k, ME_T_EXIT_P] = min(me[k, ME_T_EXIT_P], t)
        me[k, ME_T_EXIT_Q] = min(me[k, ME_T_EXIT_Q], t)
    ma = monitor.agent[b]
    for i in range(ma.shape[0]):
        ma[i, MA_MIN_MV] = -math.inf
        ma[i, MA_T_EXIT_V] = min(ma[i, MA_T_EXIT_V], t)
    monitor.counts[b, Count.VIOL_STEPS] += 1


@kernel
def margins_at(x, t, setup, w, mp, mq) -> None:
    """Every edge's distance and orientation margins at ``(x, t)`` into ``mp``, ``mq`` (M,).

    No bookkeeping; for callers outside the loop.
    """
    design = setup.design
    err = w.err
    edge_errors(x, t, setup.topo, design, w.euler, err)
    for k in range(err.shape[0]):
        mp[k], mq[k] = edge_margins(
            err[k, E_EP],
            err[k, E_EQ],
            err[k, E_EQ + 1],
            err[k, E_EQ + 2],
            err[k, E_RHO_P],
            err[k, E_RHO_Q],
            design[k, D_C_COL],
            design[k, D_C_CON],
        )
