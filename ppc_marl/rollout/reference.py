"""The reference: scipy's ``solve_ivp`` on the continuous closed loop of one team.

The right-hand side is the compiled plant and controller (:func:`~ppc_marl.core.
dynamics.rhs_at_time`, :func:`~ppc_marl.sim.closed_loop.team_eval`); scipy chooses the
steps. The gust is held per control period, as in the compiled loop, so the run is
integrated period by period when gusts are on. A terminal event stops the run when any
envelope (distance, orientation, or the controller's own) is left; margins are tracked
at every point scipy evaluates the event at (every step, and the event's root
finding), and the exit that ended the run is recorded like the compiled loop's.
"""

from __future__ import annotations

import numpy as np

from ..core.dynamics import gust_update, rhs_at_time
from ..core.records import (
    MA_MIN_MV,
    MA_T_EXIT_V,
    ME_MIN_MP,
    ME_MIN_MQ,
    ME_T_EXIT_P,
    ME_T_EXIT_Q,
    NX,
    P_GUST_SIGMA,
    Count,
)
from ..core.rng import state_from, store_state
from ..sim.closed_loop import saturate, team_eval
from ..sim.monitor import margins_at
from ..sim.work import new_work

__all__ = ["run_solve_ivp"]


def run_solve_ivp(sim, controller, n_periods, record_every, options, rtol, atol, ivp_method, stop):
    """Integrate copy 0 of ``sim`` for ``n_periods`` periods; return ``(t, x, u)`` samples
    every ``record_every`` periods (plus the exit point when an event ended the run)."""
    from scipy.integrate import solve_ivp  # here: 20 MB of imports only this path needs

    scn = sim.scenario
    n, m = scn.n_agents, scn.n_edges
    law = sim.law(controller, options)
    params, mem_b = law.params, law.mem[0]
    own_envelope = law.mem.shape[2] > 0
    setup = sim.setup
    physics = setup.physics
    plant, gust = sim.plant[0], sim.gust[0]
    counts = sim.counts[0]
    me, ma = sim.batch.monitor.edge[0], sim.batch.monitor.agent[0]
    w = new_work(n, m, max(scn.graph.max_degree, 1))
    u = np.zeros((n, 6))
    dx = np.zeros((n, NX))
    mp, mq = np.zeros(m), np.zeros(m)
    own = np.zeros((n, 6))
    team_eval(0, sim.x[0], 0.0, params, mem_b, setup, w, u)  # the law's memory at t = 0

    def control(x, t):
        team_eval(1, x, t, params, mem_b, setup, w, u)
        counts[Count.HELD_P] += w.held[0, 0]
        counts[Count.HELD_Q] += w.held[0, 1]
        counts[Count.HELD_V] += w.held[0, 2]
        nsat = saturate(u, physics.u_max)
        counts[Count.SAT_COMPONENTS] += nsat
        counts[Count.SAT_EVALS] += nsat > 0
        counts[Count.EVALS] += 1
        return u

    def rhs(t, y):
        x = y.reshape(n, NX)
        rhs_at_time(x, control(x, t), t, plant, gust, physics.gravity, dx)
        return dx.ravel().copy()

    def margins(t, y):
        x = np.ascontiguousarray(y.reshape(n, NX))
        margins_at(x, t, setup, w, mp, mq)
        np.minimum(me[:, ME_MIN_MP], mp, out=me[:, ME_MIN_MP])
        np.minimum(me[:, ME_MIN_MQ], mq, out=me[:, ME_MIN_MQ])
        val = min(mp.min(), mq.min())
        if own_envelope:
            team_eval(2, x, t, params, mem_b, setup, w, own)
            np.minimum(ma[:, MA_MIN_MV], own[:, 0], out=ma[:, MA_MIN_MV])
            val = min(val, own[:, 0].min())
        return val

    margin_event = margins
    margin_event.terminal = stop
    margin_event.direction = -1

    rng = np.random.default_rng()
    period = scn.control_period
    rec_t = [0.0]
    rec_x = [sim.x[0].copy()]
    y = sim.x[0].ravel().copy()
    chunk = 1 if physics.gust_decay >= 0 else n_periods
    margins(0.0, y)
    stopped = False
    t0, p0 = 0.0, 0
    while p0 < n_periods and not stopped:
        p1 = min(n_periods, p0 + chunk)
        t1 = p1 * period
        grid = np.arange((p0 // record_every + 1) * record_every, p1 + 1, record_every) * period
        sol = solve_ivp(
            rhs,
            (t0, t1),
            y,
            method=ivp_method,
            rtol=rtol,
            atol=atol,
            t_eval=grid if len(grid) else None,
            events=margin_event,
        )
        counts[Count.RHS_EVALS] += sol.nfev
        sol_t = np.atleast_1d(np.asarray(sol.t, dtype=float))
        sol_y = np.asarray(sol.y, dtype=float).reshape(n * NX, -1)
        if len(grid):
            for k in range(sol_t.size):
                rec_t.append(float(sol_t[k]))
                rec_x.append(sol_y[:, k].reshape(n, NX).copy())
        y = sol_y[:, -1].copy() if sol_t.size else y
        if sol.status == 1:  # terminal event: the true solution leaves an envelope here
            stopped = True
            te = float(sol.t_events[0][0])
            y = sol.y_events[0][0].copy()
            _record_exit(te, y.reshape(n, NX), margins, mp, mq, own, own_envelope, me, ma, counts)
            if rec_t[-1] < te:
                rec_t.append(te)
                rec_x.append(y.reshape(n, NX).copy())
            t1 = te
        elif sol.status < 0:
            raise RuntimeError(f"solve_ivp failed at t = {t0}: {sol.message}")
        if physics.gust_decay >= 0 and not stopped:
            # the period's noise from the copy's stream, in the compiled loop's order
            st = sim.batch.state.stream[0]
            store_state(rng, st)
            noise = rng.standard_normal((n, 6))
            st[:] = state_from(rng)
            gust_update(
                gust,
                np.ascontiguousarray(plant[:, P_GUST_SIGMA]),
                physics.gust_decay,
                noise,
                physics.gust_clip,
            )
        t0, p0 = t1, p1
    if rec_t[-1] < t0 - 1e-12:
        rec_t.append(t0)
        rec_x.append(y.reshape(n, NX).copy())
    ts = np.asarray(rec_t)
    xs = np.stack(rec_x)
    # unit-norm quaternions for reporting (the integrator itself does not project)
    xs[..., 3:7] /= np.linalg.norm(xs[..., 3:7], axis=-1, keepdims=True)
    us = np.empty((len(ts), n, 6))
    for k, (t, x) in enumerate(zip(ts, xs, strict=True)):
        team_eval(1, np.ascontiguousarray(x), t, params, mem_b, setup, w, u)
        saturate(u, physics.u_max)
        us[k] = u
    sim.x[0] = xs[-1]
    counts[Count.STEPS] = len(ts) - 1
    return ts, xs, us


def _record_exit(te, x, margins, mp, mq, own, own_envelope, me, ma, counts) -> None:
    """Mark the envelope closest to its bound at the event state as left at ``te``."""
    margins(te, x.ravel())
    cand = [(mp[k], "p", k) for k in range(len(mp))] + [(mq[k], "q", k) for k in range(len(mq))]
    if own_envelope:
        cand += [(own[i, 0], "v", i) for i in range(own.shape[0])]
    _, level, idx = min(cand, key=lambda c: c[0])
    if level == "p":
        me[idx, ME_T_EXIT_P] = min(me[idx, ME_T_EXIT_P], te)
        me[idx, ME_MIN_MP] = min(me[idx, ME_MIN_MP], 0.0)
        counts[Count.VIOL_STEPS] += 1
    elif level == "q":
        me[idx, ME_T_EXIT_Q] = min(me[idx, ME_T_EXIT_Q], te)
        me[idx, ME_MIN_MQ] = min(me[idx, ME_MIN_MQ], 0.0)
        counts[Count.VIOL_STEPS] += 1
    else:
        ma[idx, MA_T_EXIT_V] = min(ma[idx, MA_T_EXIT_V], te)
        ma[idx, MA_MIN_MV] = min(ma[idx, MA_MIN_MV], 0.0)
        counts[Count.VVIOL_STEPS] += 1
    counts[Count.EXITED] = 1.0
