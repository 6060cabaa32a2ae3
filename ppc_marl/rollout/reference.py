"""The reference: scipy's ``solve_ivp`` on the continuous closed loop of one team.

The right-hand side is the compiled plant and controller
(:func:`~ppc_marl.core.dynamics.rhs_at_time`, :func:`~ppc_marl.sim.closed_loop.team_eval`);
scipy chooses the steps. The gust is held per control period, as in the compiled loop, so the run is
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
    """Integrate copy 0 of ``sim`` for ``n_periods`` periods with scipy's ``solve_ivp``.

    Parameters
    ----------
    sim : TeamSimulator
        Reset; copy 0 is integrated and its state, counts and monitor are updated.
    controller : str
        A registered controller's name.
    n_periods : int
        Control periods to integrate.
    record_every : int
        Sample every ``record_every`` periods.
    options : dict
        The controller's options.
    rtol, atol : float
        ``solve_ivp``'s tolerances.
    ivp_method : str
        ``solve_ivp``'s method (``"RK45"``, ``"DOP853"``, ...).
    stop : bool
        End the run when an envelope is left (a terminal event).

    Returns
    -------
    t : (S,) float array [s]
        Sample times, from 0; the exit time is the last when an event ended the run.
    x : (S, N, NX) float array
        States (unit quaternions).
    u : (S, N, 6) float array [N, N m]
        The saturated control at each sample.

    Raises
    ------
    RuntimeError
        If ``solve_ivp`` fails.
    """
    from scipy.integrate import solve_ivp  # here: 20 MB of imports only this path needs

    scn = sim.scenario
    n = scn.n_agents
    loop = _ReferenceLoop(sim, controller, options)

    def margin_event(t, y):  # scipy reads its options off the function
        return loop.margins(t, y)

    margin_event.terminal = stop
    margin_event.direction = -1
    rng = np.random.default_rng()
    gusts = sim.setup.physics.gust_decay >= 0
    period = scn.control_period
    rec_t = [0.0]
    rec_x = [sim.x[0].copy()]
    y = sim.x[0].ravel().copy()
    chunk = 1 if gusts else n_periods  # the held gust changes every period
    loop.margins(0.0, y)
    stopped = False
    t0, p0 = 0.0, 0
    while p0 < n_periods and not stopped:
        p1 = min(n_periods, p0 + chunk)
        t1 = p1 * period
        grid = np.arange((p0 // record_every + 1) * record_every, p1 + 1, record_every) * period
        sol = solve_ivp(
            loop.rhs,
            (t0, t1),
            y,
            method=ivp_method,
            rtol=rtol,
            atol=atol,
            t_eval=grid if len(grid) else None,
            events=margin_event,
        )
        loop.counts[Count.RHS_EVALS] += sol.nfev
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
            loop.record_exit(te, y.reshape(n, NX))
            if rec_t[-1] < te:
                rec_t.append(te)
                rec_x.append(y.reshape(n, NX).copy())
            t1 = te
        elif sol.status < 0:
            raise RuntimeError(f"solve_ivp failed at t = {t0}: {sol.message}")
        if gusts and not stopped:
            _next_gust(sim, rng)
        t0, p0 = t1, p1
    if rec_t[-1] < t0 - 1e-12:
        rec_t.append(t0)
        rec_x.append(y.reshape(n, NX).copy())
    ts, xs, us = loop.samples(rec_t, rec_x)
    sim.x[0] = xs[-1]
    loop.counts[Count.STEPS] = len(ts) - 1
    return ts, xs, us


class _ReferenceLoop:
    """Copy 0's continuous closed loop as scipy's callables.

    ``rhs`` (the controller in every evaluation, holds and saturation counted) and
    ``margins`` (the event function: the smallest normalized margin, bookkept in the
    monitor).
    """

    def __init__(self, sim, controller, options):
        scn = sim.scenario
        n, m = scn.n_agents, scn.n_edges
        law = sim.law(controller, options)
        self.n = n
        self.params, self.mem_b = law.params, law.mem[0]
        self.own_envelope = law.mem.shape[2] > 0
        self.setup = sim.setup
        self.plant, self.gust = sim.plant[0], sim.gust[0]
        self.counts = sim.counts[0]
        self.me, self.ma = sim.batch.monitor.edge[0], sim.batch.monitor.agent[0]
        self.w = new_work(n, m, max(scn.graph.max_degree, 1))
        self.u = np.zeros((n, 6))
        self.dx = np.zeros((n, NX))
        self.mp, self.mq = np.zeros(m), np.zeros(m)
        self.own = np.zeros((n, 6))
        # the law's memory at t = 0
        team_eval(0, sim.x[0], 0.0, self.params, self.mem_b, self.setup, self.w, self.u)

    def control(self, x, t):
        team_eval(1, x, t, self.params, self.mem_b, self.setup, self.w, self.u)
        counts, held = self.counts, self.w.held[0]
        counts[Count.HELD_P] += held[0]
        counts[Count.HELD_Q] += held[1]
        counts[Count.HELD_V] += held[2]
        nsat = saturate(self.u, self.setup.physics.u_max)
        counts[Count.SAT_COMPONENTS] += nsat
        counts[Count.SAT_EVALS] += nsat > 0
        counts[Count.EVALS] += 1
        return self.u

    def rhs(self, t, y):
        x = y.reshape(self.n, NX)
        gravity = self.setup.physics.gravity
        rhs_at_time(x, self.control(x, t), t, self.plant, self.gust, gravity, self.dx)
        return self.dx.ravel().copy()

    def margins(self, t, y):
        x = np.ascontiguousarray(y.reshape(self.n, NX))
        me, mp, mq = self.me, self.mp, self.mq
        margins_at(x, t, self.setup, self.w, mp, mq)
        np.minimum(me[:, ME_MIN_MP], mp, out=me[:, ME_MIN_MP])
        np.minimum(me[:, ME_MIN_MQ], mq, out=me[:, ME_MIN_MQ])
        val = min(mp.min(), mq.min())
        if self.own_envelope:
            team_eval(2, x, t, self.params, self.mem_b, self.setup, self.w, self.own)
            np.minimum(self.ma[:, MA_MIN_MV], self.own[:, 0], out=self.ma[:, MA_MIN_MV])
            val = min(val, self.own[:, 0].min())
        return val

    def record_exit(self, te, x) -> None:
        """Mark the envelope closest to its bound at the event state as left at ``te``."""
        self.margins(te, x.ravel())
        mp, mq, own, me, ma, counts = self.mp, self.mq, self.own, self.me, self.ma, self.counts
        cand = [(mp[k], "p", k) for k in range(len(mp))]
        cand += [(mq[k], "q", k) for k in range(len(mq))]
        if self.own_envelope:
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

    def samples(self, rec_t, rec_x):
        """The recorded ``(t, x, u)``.

        Unit quaternions for reporting (the integrator itself does not project) and the
        saturated control at each sample.
        """
        ts = np.asarray(rec_t)
        xs = np.stack(rec_x)
        xs[..., 3:7] /= np.linalg.norm(xs[..., 3:7], axis=-1, keepdims=True)
        us = np.empty((len(ts), self.n, 6))
        for k, (t, x) in enumerate(zip(ts, xs, strict=True)):
            x = np.ascontiguousarray(x)
            team_eval(1, x, t, self.params, self.mem_b, self.setup, self.w, self.u)
            saturate(self.u, self.setup.physics.u_max)
            us[k] = self.u
        return ts, xs, us


def _next_gust(sim, rng) -> None:
    """The next period's held gust from copy 0's stream, in the compiled loop's order."""
    physics = sim.setup.physics
    plant, gust = sim.plant[0], sim.gust[0]
    st = sim.batch.state.stream[0]
    store_state(rng, st)
    noise = rng.standard_normal((plant.shape[0], 6))
    st[:] = state_from(rng)
    gust_update(
        gust,
        np.ascontiguousarray(plant[:, P_GUST_SIGMA]),
        physics.gust_decay,
        noise,
        physics.gust_clip,
    )
