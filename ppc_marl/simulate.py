"""Closed-loop rollouts of a scenario: ``simulate(scenario, controller, seed, duration, method)``.

Methods
-------
``"continuous"``
    RK4 at the scenario's ``dt`` on the continuous-time closed loop (controller inside
    every right-hand-side evaluation). The paper's own setting.
``"zoh"``
    Sampled-data control: the controller at every ``control_period``, held for K steps.
``"solve_ivp"``
    scipy's adaptive ``solve_ivp`` (DOP853 by default) on the continuous closed loop, a
    reference; a terminal event stops it when any envelope is left.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import closed_loop as cl
from .controllers.gradient import gradient_team
from .controllers.ppc import ppc_team, saturate
from .dynamics import NX, gust_update, rhs_team, unpack_state
from .envelopes import rho_exp_array
from .metrics import rollout_metrics
from .scenario import InitialState, Scenario, load_scenario
from .simulator import CONTROLLERS, TeamSimulator

__all__ = ["Rollout", "simulate"]


@dataclass
class Rollout:
    """A recorded closed-loop trajectory of one team (agent-major arrays, SI units).

    ====================  ===============  ===================================================
    attribute             shape            meaning
    ====================  ===============  ===================================================
    t                     (R,)             sample times [s] (every control period + the end)
    p, v                  (R, N, 3)        positions [m], inertial velocities [m/s]
    q, omega              (R, N, 3)        ZYX Euler angles [rad], body rates [rad/s]
    u                     (R, N, 6)        generalized force (f [N], tau [N m]) applied
    e_p, xi_p             (R, M)           squared-distance error [m^2], e_p / rho_p
    e_q, xi_q             (R, M, 3)        wrapped orientation error [rad], e_q / rho_q
    rho_p, rho_q          (R, M)           normalized distance / orientation envelopes
    distance              (R, M)           edge lengths [m]
    e_v, rho_v, xi_v      (R, N, 6)        PPC's velocity error, envelope, ratio
    stats                 dict             counts from every physics step (closed_loop)
    min_margin_p, _q      (M,)             smallest normalized margin over every step
    min_margin_v          (N,)             same, velocity level (PPC's design)
    metrics               dict             summary (see :mod:`ppc_marl.metrics`)
    ====================  ===============  ===================================================

    The distance envelope is ``(-C_col rho_p, C_con rho_p)`` (``lower_p``, ``upper_p``).
    """

    scenario: Scenario
    controller: str
    method: str
    seed: int | None
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    u: np.ndarray
    e_p: np.ndarray
    e_q: np.ndarray
    rho_p: np.ndarray
    rho_q: np.ndarray
    xi_p: np.ndarray
    xi_q: np.ndarray
    distance: np.ndarray
    e_v: np.ndarray
    rho_v: np.ndarray
    xi_v: np.ndarray
    stats: dict
    min_margin_p: np.ndarray
    min_margin_q: np.ndarray
    min_margin_v: np.ndarray
    team: object = None
    metrics: dict = field(default_factory=dict)

    @property
    def lower_p(self) -> np.ndarray:
        return -self.scenario.c_col * self.rho_p

    @property
    def upper_p(self) -> np.ndarray:
        return self.scenario.c_con * self.rho_p

    @property
    def n_samples(self) -> int:
        return len(self.t)

    def to_csv(self, path) -> None:
        """Write the trajectory as CSV: one row per sample, named columns."""
        n, m = self.scenario.n_agents, self.scenario.n_edges
        cols = [self.t[:, None]]
        names = ["t"]
        for arr, label, comp in (
            (self.p, "p", "xyz"),
            (self.q, "q", ("phi", "theta", "psi")),
            (self.v, "v", "xyz"),
            (self.omega, "omega", "xyz"),
            (self.u, "u", ("fx", "fy", "fz", "tx", "ty", "tz")),
            (self.e_v, "e_v", ("vx", "vy", "vz", "wx", "wy", "wz")),
        ):
            cols.append(arr.reshape(len(self.t), -1))
            names += [f"{label}_{i}_{c}" for i in range(n) for c in comp]
        for arr, label in ((self.e_p, "e_p"), (self.rho_p, "rho_p"), (self.distance, "dist")):
            cols.append(arr)
            names += [f"{label}_{k}" for k in range(m)]
        cols.append(self.e_q.reshape(len(self.t), -1))
        names += [f"e_q_{k}_{c}" for k in range(m) for c in ("phi", "theta", "psi")]
        cols.append(self.rho_q)
        names += [f"rho_q_{k}" for k in range(m)]
        data = np.concatenate(cols, axis=1)
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def _assemble(sim: TeamSimulator, ts, xs, us, controller, method, seed) -> Rollout:
    scn = sim.scenario
    ef = sim.edge_f
    p, q, v, w = unpack_state(xs)
    tails, heads = scn.edges[:, 0], scn.edges[:, 1]
    rel = p[:, tails] - p[:, heads]
    dist2 = (rel**2).sum(-1)
    e_p = dist2 - ef[:, 0]
    e_q = (q[:, tails] - q[:, heads] - scn.q_des + np.pi) % (2 * np.pi) - np.pi
    floor = scn.rho_p_inf / np.maximum(scn.c_col, scn.c_con)
    rho_p = rho_exp_array(ts[:, None], 1.0, floor, scn.l_p)
    rho_q = rho_exp_array(ts[:, None], scn.rho_q0, scn.rho_q_inf, scn.l_q)
    good = np.all(np.isfinite(xs.reshape(len(ts), -1)), axis=1)
    vdes = np.full((len(ts), scn.n_agents, 6), np.nan)
    if good.any():
        vdes[good] = cl.desired_velocity_batch(
            np.ascontiguousarray(xs[good]),
            ts[good],
            sim.edges,
            ef,
            sim.ptr,
            sim.nbr,
            sim.edg,
            sim.sgn,
        )
    e_v = np.concatenate([v, w], axis=-1) - vdes
    rho_v = rho_exp_array(
        ts[:, None, None], sim.rho_v0[0][None], sim.agent_f[None, :, 2:8], scn.l_v[None, :, None]
    )
    s = sim.stats[0]
    stats = {
        "held_p": int(s[cl.STAT_HELD_P]),
        "held_q": int(s[cl.STAT_HELD_Q]),
        "held_v": int(s[cl.STAT_HELD_V]),
        "saturated_components": int(s[cl.STAT_SAT]),
        "saturated_evaluations": int(s[cl.STAT_SAT_EVALS]),
        "controller_evaluations": int(s[cl.STAT_EVALS]),
        "violation_steps": int(s[cl.STAT_VIOL_STEPS]),
        "velocity_violation_steps": int(s[cl.STAT_VVIOL_STEPS]),
        "collision_steps": int(s[cl.STAT_COLL_STEPS]),
        "connectivity_loss_steps": int(s[cl.STAT_CONN_STEPS]),
        "singular_steps": int(s[cl.STAT_SING_STEPS]),
        "diverged": bool(s[cl.STAT_DIVERGED]),
        "integral_u2": float(s[cl.STAT_U2]),
        "physics_steps": int(s[cl.STAT_STEPS]),
        "first_violation_time": float(s[cl.STAT_T_VIOL]),
        "first_collision_time": float(s[cl.STAT_T_COLL]),
        "first_connectivity_loss_time": float(s[cl.STAT_T_CONN]),
    }
    roll = Rollout(
        scenario=scn, controller=controller, method=method, seed=seed, t=ts, p=p, q=q, v=v,
        omega=w, u=us, e_p=e_p, e_q=e_q, rho_p=rho_p, rho_q=rho_q, xi_p=e_p / rho_p,
        xi_q=e_q / rho_q[..., None], distance=np.sqrt(dist2), e_v=e_v, rho_v=rho_v,
        xi_v=e_v / rho_v, stats=stats, min_margin_p=sim.min_mp[0].copy(),
        min_margin_q=sim.min_mq[0].copy(), min_margin_v=sim.min_mv[0].copy(), team=sim.team,
    )  # fmt: skip
    roll.metrics = rollout_metrics(roll)
    return roll


def simulate(
    scenario: Scenario | str = "default",
    controller: str = "ppc",
    seed: int | None = 0,
    duration: float | None = None,
    method: str = "continuous",
    *,
    initial: InitialState | None = None,
    record_every: int = 1,
    gradient_gains: dict | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    ivp_method: str = "DOP853",
    stop_on_exit: bool = True,
) -> Rollout:
    """Simulate one team in closed loop and return a :class:`Rollout`.

    Parameters
    ----------
    scenario : Scenario or str
        A scenario or a name / path for :func:`load_scenario`.
    controller : {"ppc", "gradient", "zero"}
    seed : int or None
        Seeds the generator that draws the initial formation (when sampled), masses,
        inertias, disturbance parameters and gust noise.
    duration : float, optional
        Simulated time [s]; default the scenario's. Rounded to whole control periods.
    method : {"continuous", "zoh", "solve_ivp"}
    initial : InitialState, optional
        Replaces the scenario's initial state (validated).
    record_every : int
        Record every this many control periods (the final state is always recorded).
    gradient_gains : dict, optional
        Gains for ``controller="gradient"``.
    rtol, atol, ivp_method, stop_on_exit
        Options of ``method="solve_ivp"`` (``stop_on_exit``: the terminal envelope event).
    """
    scn = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if controller not in ("ppc", "gradient", "zero"):
        raise ValueError(f"controller must be 'ppc', 'gradient' or 'zero', got {controller!r}")
    if method not in ("continuous", "zoh", "solve_ivp"):
        raise ValueError(f"method must be 'continuous', 'zoh' or 'solve_ivp', got {method!r}")
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, got {record_every}")
    duration = scn.duration if duration is None else float(duration)
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    n_periods = max(1, int(round(duration / scn.control_period)))
    rng = np.random.default_rng(seed)
    sim = TeamSimulator(scn, 1, gradient_gains)
    sim.reset(rng, initial)
    noise = sim.draw_noise(rng, n_periods)
    if method == "solve_ivp":
        ts, xs, us = _run_solve_ivp(
            sim, controller, n_periods, noise, record_every, rtol, atol, ivp_method, stop_on_exit
        )
    else:
        xs, us = sim.advance(n_periods, noise, controller, method, record_every=record_every)
        xs, us = xs[:, 0], us[:, 0]
        period = scn.control_period
        ts = np.arange(len(xs)) * record_every * period
        ts[-1] = n_periods * period
    return _assemble(sim, ts, xs, us, controller, method, seed)


def _run_solve_ivp(sim, controller, n_periods, noise, record_every, rtol, atol, ivp_method, stop):
    """solve_ivp on the continuous closed loop; gusts are held per period as in the RK4 loop."""
    from scipy.integrate import solve_ivp  # here: 20 MB of imports only this path needs

    scn = sim.scenario
    n = scn.n_agents
    ctrl = CONTROLLERS[controller]
    u = np.zeros((n, 6))
    vdes = np.zeros((n, 6))
    counters = np.zeros(3)
    dx = np.zeros((n, NX))
    scratch = sim._scratch
    par = sim.team.params[0]
    gust = sim.gust[0]

    def control(x, t):
        if ctrl == cl.PPC:
            ppc_team(x, t, sim.edges, sim.edge_f, sim.ptr, sim.nbr, sim.edg, sim.sgn, sim.agent_f,
                     sim.rho_v0[0], scratch, vdes, u, counters)  # fmt: skip
        elif ctrl == cl.GRADIENT:
            gradient_team(x, sim.edges, sim.edge_f, sim.ptr, sim.nbr, sim.edg, sim.sgn, sim.gains,
                          scratch, u)  # fmt: skip
        else:
            u[:] = 0.0
        saturate(u, sim.u_max)
        return u

    def rhs(t, y):
        x = y.reshape(n, NX)
        rhs_team(x, control(x, t), t, par, gust, scn.gravity, dx)
        return dx.ravel().copy()

    mp = np.full((1, scn.n_edges), np.inf)
    mq = np.full((1, scn.n_edges), np.inf)
    mv = np.full((1, n), np.inf)

    def margin(t, y):
        x = np.ascontiguousarray(y.reshape(1, n, NX))
        mp[:] = np.inf
        mq[:] = np.inf
        mv[:] = np.inf
        _margins(sim, x, t, mp, mq, mv)
        val = min(mp.min(), mq.min())
        return val if controller != "ppc" else min(val, mv.min())

    margin.terminal = stop
    margin.direction = -1

    period = scn.control_period
    rec_t = [0.0]
    rec_x = [sim.x[0].copy()]
    y = sim.x[0].ravel().copy()
    chunk = 1 if sim.gust_on else n_periods
    nfev = 0
    stopped = False
    t0 = 0.0
    p0 = 0
    while p0 < n_periods and not stopped:
        p1 = min(n_periods, p0 + chunk)
        t1 = p1 * period
        grid = np.arange((p0 // record_every + 1) * record_every, p1 + 1, record_every) * period
        sol = solve_ivp(rhs, (t0, t1), y, method=ivp_method, rtol=rtol, atol=atol,
                        t_eval=grid if len(grid) else None, events=margin)  # fmt: skip
        nfev += sol.nfev
        sol_t = np.atleast_1d(np.asarray(sol.t, dtype=float))
        sol_y = np.asarray(sol.y, dtype=float).reshape(n * NX, -1)
        if len(grid):
            for k in range(sol_t.size):
                rec_t.append(float(sol_t[k]))
                rec_x.append(sol_y[:, k].reshape(n, NX).copy())
        y = sol_y[:, -1].copy() if sol_t.size else y
        if sol.status == 1:  # terminal event
            stopped = True
            te = float(sol.t_events[0][0])
            y = sol.y_events[0][0].copy()
            if rec_t[-1] < te:
                rec_t.append(te)
                rec_x.append(y.reshape(n, NX).copy())
            t1 = te
        elif sol.status < 0:
            raise RuntimeError(f"solve_ivp failed at t = {t0}: {sol.message}")
        if sim.gust_on and not stopped:
            gust_update(gust, sim.team.gust_sigma[0], sim.gust_decay, noise[p0, 0],
                        sim.team.gust_clip)  # fmt: skip
        t0 = t1
        p0 = p1
    if rec_t[-1] < t0 - 1e-12:
        rec_t.append(t0)
        rec_x.append(y.reshape(n, NX).copy())
    ts = np.asarray(rec_t)
    xs = np.stack(rec_x)
    # unit-norm quaternions for reporting (the integrator itself does not project)
    xs[..., 3:7] /= np.linalg.norm(xs[..., 3:7], axis=-1, keepdims=True)
    us = np.stack([control(np.ascontiguousarray(x), t).copy() for t, x in zip(ts, xs, strict=True)])
    # statistics of the recorded samples (the adaptive steps are not tracked one by one)
    sim.x[0] = xs[-1]
    sim.min_mp[:] = np.inf
    sim.min_mq[:] = np.inf
    sim.min_mv[:] = np.inf
    for t, x in zip(ts, xs, strict=True):
        _margins(sim, np.ascontiguousarray(x[None]), t, sim.min_mp, sim.min_mq, sim.min_mv)
    sim.stats[0, cl.STAT_EVALS] = nfev
    sim.stats[0, cl.STAT_STEPS] = len(ts) - 1
    return ts, xs, us


def _margins(sim, x, t, mp, mq, mv):
    """Minimum normalized margins at one state (B=1), via the loop's bookkeeping kernel."""
    scn = sim.scenario
    stats = cl.new_stats(1)
    n, m = scn.n_agents, scn.n_edges
    kmax = max(1, sim.scenario.graph.max_degree)
    cl._track(
        x[0], t, sim.edges, sim.edge_f, sim.ptr, sim.nbr, sim.edg, sim.sgn, sim.agent_f,
        sim.rho_v0[0], np.zeros((n + m + 3 * kmax, 6)), np.zeros((n, 6)), np.zeros(m),
        np.zeros((m, 3)), np.zeros((n, 3)), sim.d_col2, sim.d_con2, sim.theta_max, mp[0], mq[0],
        mv[0], np.full(m, np.inf), np.full(m, -np.inf), stats[0], np.zeros(3), True,
    )  # fmt: skip
    return stats
