"""Closed-loop rollouts of one team: ``simulate(scenario, controller, seed, duration, method)``.

Methods
-------
``"continuous"``
    The continuous-time closed loop (controller inside every right-hand-side
    evaluation), integrated to ``rtol``/``atol`` by a compiled Dormand-Prince 5(4) with
    domain-aware step rejection; it never holds a normalized error at its bound. When
    the true solution leaves an envelope the run ends there (``stop_on_exit``) and the
    exit (time, edge or agent, level) is in ``roll.exits``. The paper's own setting.
``"rk4"``
    Fixed-step RK4 at the scenario's ``dt`` on the same closed loop: not converged for
    stiff envelopes (stages that leave a domain are held at the bound and counted in
    ``held_at_bound``); kept for comparison with the earlier releases.
``"zoh"``
    Sampled-data control: the controller at every ``control_period``, held for K RK4
    steps (what an environment step does).
``"solve_ivp"``
    scipy's adaptive ``solve_ivp`` (DOP853 by default) on the continuous closed loop, the
    reference; a terminal event stops it when any envelope is left, and its margins are
    tracked at every step scipy takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..controllers import controller as get_controller
from ..controllers.ppc import desired_velocities
from ..core.dynamics import unpack_state
from ..core.envelopes import rho_exp_array, rho_p_floor
from ..core.kinematics import wrap_angles
from ..core.records import MA_T_EXIT_V, ME_T_COLL, ME_T_CONN, ME_T_EXIT_P, ME_T_EXIT_Q, Count
from ..scenario import InitialState, Scenario, load_scenario
from ..sim.work import new_work
from .metrics import rollout_metrics
from .simulator import DEFAULT_ATOL, DEFAULT_RTOL, METHODS, TeamSimulator

__all__ = ["Rollout", "simulate", "SIMULATE_METHODS"]

SIMULATE_METHODS = (*METHODS, "solve_ivp")


@dataclass
class Rollout:
    """A recorded closed-loop trajectory of one team (agent-major arrays, SI units).

    R samples (every ``record_every`` control periods, and the end), N agents, M edges.
    The distance envelope is ``(-C_col rho_p, C_con rho_p)`` (:attr:`lower_p`,
    :attr:`upper_p`).

    Parameters
    ----------
    scenario : Scenario
        The team's scenario.
    controller : str
        The registered controller that acted.
    method : str
        The integration method (see :func:`simulate`).
    seed : int or None
        The episode's seed.
    t : (R,) array
        Sample times [s].
    p, v : (R, N, 3) array
        Positions [m], inertial velocities [m/s].
    q, omega : (R, N, 3) array
        ZYX Euler angles [rad], body rates [rad/s].
    u : (R, N, 6) array
        Generalized force applied (f [N], tau [N m]).
    e_p : (R, M) array
        Squared-distance error ``||p_l - p_m||^2 - d_des^2`` [m^2].
    e_q : (R, M, 3) array
        Wrapped orientation error [rad].
    rho_p, rho_q : (R, M) array
        The distance envelope's normalized value (its bounds are ``-C_col rho_p`` and
        ``C_con rho_p``) and the orientation envelope [rad].
    xi_p : (R, M) array
        ``e_p / rho_p``.
    xi_q : (R, M, 3) array
        ``e_q / rho_q``.
    distance : (R, M) array
        Edge lengths [m].
    e_v, rho_v, xi_v : (R, N, 6) array
        PPC's velocity error, envelope and ratio.
    stats : dict
        Counts from every physics step (holds at a bound, saturation, violations,
        collisions, divergence, integrator steps, first exit times).
    min_margin_p, min_margin_q : (M,) array
        Smallest normalized margin of each edge over every step.
    min_margin_v : (N,) array
        The same, PPC's velocity level.
    exits : list of dict
        First exit of each envelope left: ``time``, ``level`` (p, q, v), ``edge`` or
        ``agent``, ``margin`` reached.
    plant : array, optional
        The team parameters drawn for the episode (N, PLANT.width).
    metrics : dict
        Summary (see :mod:`ppc_marl.rollout.metrics`).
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
    exits: list = field(default_factory=list)
    plant: np.ndarray | None = None
    metrics: dict = field(default_factory=dict)

    @property
    def lower_p(self) -> np.ndarray:
        """Lower distance envelope ``-C_col rho_p`` of ``e_p`` [m^2], shape (R, M)."""
        return -self.scenario.c_col * self.rho_p

    @property
    def upper_p(self) -> np.ndarray:
        """Upper distance envelope ``C_con rho_p`` of ``e_p`` [m^2], shape (R, M)."""
        return self.scenario.c_con * self.rho_p

    @property
    def n_samples(self) -> int:
        """Number of samples R."""
        return len(self.t)

    def to_csv(self, path) -> None:
        """Write the trajectory as CSV: one row per sample, named columns.

        Columns: ``t``; per agent ``p``, ``q``, ``v``, ``omega``, ``u`` and ``e_v``
        (``p_0_x``, ``q_0_phi``, ``u_0_fx``, ...); per edge ``e_p``, ``rho_p``,
        ``dist``, ``e_q`` (3) and ``rho_q``. Values with 9 significant digits.

        Parameters
        ----------
        path : str or Path
            The file written (replaced if it exists).
        """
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


def _stats(sim: TeamSimulator) -> dict:
    c = sim.counts[0]
    me = sim.batch.monitor.edge[0]
    return {
        "held_p": int(c[Count.HELD_P]),
        "held_q": int(c[Count.HELD_Q]),
        "held_v": int(c[Count.HELD_V]),
        "saturated_components": int(c[Count.SAT_COMPONENTS]),
        "saturated_evaluations": int(c[Count.SAT_EVALS]),
        "controller_evaluations": int(c[Count.EVALS]),
        "violation_steps": int(c[Count.VIOL_STEPS]),
        "velocity_violation_steps": int(c[Count.VVIOL_STEPS]),
        "collision_steps": int(c[Count.COLL_STEPS]),
        "connectivity_loss_steps": int(c[Count.CONN_STEPS]),
        "singular_steps": int(c[Count.SING_STEPS]),
        "diverged": bool(c[Count.DIVERGED]),
        "exited": bool(c[Count.EXITED]),
        "integral_u2": float(c[Count.U2]),
        "physics_steps": int(c[Count.STEPS]),
        "rejected_steps": int(c[Count.REJECTED]),
        "domain_rejected_steps": int(c[Count.DOMAIN_REJECTED]),
        "rhs_evaluations": int(c[Count.RHS_EVALS]),
        "first_violation_time": float(min(me[:, ME_T_EXIT_P].min(), me[:, ME_T_EXIT_Q].min())),
        "first_collision_time": float(me[:, ME_T_COLL].min()),
        "first_connectivity_loss_time": float(me[:, ME_T_CONN].min()),
    }


def exits_of(sim: TeamSimulator, b: int = 0) -> list[dict]:
    """Copy ``b``'s first exit from every envelope it left, in time order."""
    me, ma = sim.batch.monitor.edge[b], sim.batch.monitor.agent[b]
    out = []
    for k in range(me.shape[0]):
        for level, col, margin in (
            ("p", ME_T_EXIT_P, sim.min_mp[b, k]),
            ("q", ME_T_EXIT_Q, sim.min_mq[b, k]),
        ):
            if np.isfinite(me[k, col]):
                out.append(
                    {
                        "time": float(me[k, col]),
                        "level": level,
                        "edge": k,
                        "agent": None,
                        "margin": float(margin),
                    }
                )
    for i in range(ma.shape[0]):
        if np.isfinite(ma[i, MA_T_EXIT_V]):
            out.append(
                {
                    "time": float(ma[i, MA_T_EXIT_V]),
                    "level": "v",
                    "edge": None,
                    "agent": i,
                    "margin": float(sim.min_mv[b, i]),
                }
            )
    return sorted(out, key=lambda e: e["time"])


def _assemble(sim: TeamSimulator, ts, xs, us, controller, method, seed) -> Rollout:
    scn = sim.scenario
    p, q, v, w = unpack_state(xs)
    tails, heads = scn.edges[:, 0], scn.edges[:, 1]
    rel = p[:, tails] - p[:, heads]
    dist2 = (rel**2).sum(-1)
    e_p = dist2 - scn.d_des**2
    e_q = wrap_angles(q[:, tails] - q[:, heads] - scn.q_des)
    rho_p = rho_exp_array(
        ts[:, None], 1.0, rho_p_floor(scn.rho_p_inf, scn.c_col, scn.c_con), scn.l_p
    )
    rho_q = rho_exp_array(ts[:, None], scn.rho_q0, scn.rho_q_inf, scn.l_q)
    good = np.all(np.isfinite(xs.reshape(len(ts), -1)), axis=1)
    vdes = np.full((len(ts), scn.n_agents, 6), np.nan)
    if good.any():
        w_ = new_work(scn.n_agents, scn.n_edges, max(scn.graph.max_degree, 1))
        out = np.zeros((int(good.sum()), scn.n_agents, 6))
        desired_velocities(
            np.ascontiguousarray(xs[good]), np.ascontiguousarray(ts[good]), sim.setup, w_, out
        )
        vdes[good] = out
    e_v = np.concatenate([v, w], axis=-1) - vdes
    ppc_mem = sim.memory("ppc")
    if ppc_mem is not None and np.all(np.isfinite(ppc_mem[0])):
        rho0 = ppc_mem[0]
    else:  # PPC's rule at the initial state, for reporting what its envelope would be
        x0 = sim.batch.state.init[0]
        vel0 = x0[:, 6:12]
        rho0 = scn.rho_v0_gain * np.abs(vel0 - np.nan_to_num(vdes[0])) + scn.rho_v0_offset
    rho_inf = np.concatenate(
        [np.repeat(scn.rho_v_inf[:, None], 3, 1), np.repeat(scn.rho_omega_inf[:, None], 3, 1)],
        axis=1,
    )
    rho_v = rho_exp_array(ts[:, None, None], rho0[None], rho_inf[None], scn.l_v[None, :, None])
    roll = Rollout(
        scenario=scn,
        controller=controller,
        method=method,
        seed=seed,
        t=ts,
        p=p,
        q=q,
        v=v,
        omega=w,
        u=us,
        e_p=e_p,
        e_q=e_q,
        rho_p=rho_p,
        rho_q=rho_q,
        xi_p=e_p / rho_p,
        xi_q=e_q / rho_q[..., None],
        distance=np.sqrt(dist2),
        e_v=e_v,
        rho_v=rho_v,
        xi_v=e_v / rho_v,
        stats=_stats(sim),
        min_margin_p=sim.min_mp[0].copy(),
        min_margin_q=sim.min_mq[0].copy(),
        min_margin_v=sim.min_mv[0].copy(),
        exits=exits_of(sim),
        plant=sim.plant[0].copy(),
    )
    roll.metrics = rollout_metrics(roll)
    return roll


def _periods(scn: Scenario, duration, record_every) -> int:
    """Control periods of a run of ``duration`` seconds (the scenario's when None)."""
    if (
        isinstance(record_every, bool)
        or not isinstance(record_every, (int, np.integer))
        or record_every < 1
    ):
        raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
    duration = scn.duration if duration is None else float(duration)
    if not duration > 0 or not np.isfinite(duration):
        raise ValueError(f"duration must be a finite number > 0 [s], got {duration}")
    if duration < 0.5 * scn.control_period:
        raise ValueError(
            f"duration = {duration} s is shorter than half a control period "
            f"({scn.control_period} s): nothing would be simulated"
        )
    return max(1, int(round(duration / scn.control_period)))


def simulate(
    scenario: Scenario | str = "default",
    controller: str = "ppc",
    seed: int | None = 0,
    duration: float | None = None,
    method: str = "continuous",
    *,
    initial: InitialState | None = None,
    record_every: int = 1,
    controller_options: dict | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    ivp_method: str = "DOP853",
    stop_on_exit: bool = True,
) -> Rollout:
    """Simulate one team in closed loop and return a :class:`Rollout`.

    Parameters
    ----------
    scenario : Scenario or str
        A scenario or a name / path for :func:`load_scenario`.
    controller : str
        A registered controller (:data:`ppc_marl.controllers.CONTROLLERS`): ``"ppc"``,
        ``"gradient"``, ``"zero"``.
    seed : int or None
        Seeds the stream that draws the initial formation (when sampled), masses,
        inertias, disturbance parameters and gust noise (None: a fresh random seed).
    duration : float, optional
        Simulated time [s]; default the scenario's. Rounded to whole control periods.
    method : {"continuous", "rk4", "zoh", "solve_ivp"}
        See the module docstring.
    initial : InitialState, optional
        Replaces the scenario's initial state (validated).
    record_every : int
        Record every this many control periods (the final state is always recorded).
    controller_options : dict, optional
        The controller's options (the gradient law's gains).
    rtol, atol : float, optional
        Tolerances of ``"continuous"`` (defaults ``DEFAULT_RTOL``, ``DEFAULT_ATOL``) and
        ``"solve_ivp"`` (defaults 1e-8).
    ivp_method : str
        scipy's method for ``"solve_ivp"``.
    stop_on_exit : bool
        ``"continuous"`` and ``"solve_ivp"``: end the run when an envelope is left.

    Returns
    -------
    Rollout
        The recorded trajectory, its stats, exits and :attr:`~Rollout.metrics`
        (:func:`~ppc_marl.rollout.metrics.rollout_metrics`; with ``rtol``/``atol`` for
        the adaptive methods).

    Raises
    ------
    TypeError
        If ``scenario`` is not a Scenario, a name or a path.
    ValueError
        If ``method`` or ``controller`` is unknown, the scenario or ``initial`` is
        invalid, or ``duration``/``record_every`` is out of range.
    RuntimeError
        If ``solve_ivp`` fails.

    Examples
    --------
    >>> from ppc_marl import simulate
    >>> roll = simulate("default", controller="ppc", seed=0, duration=0.1, method="zoh")
    >>> roll.p.shape == (roll.n_samples, roll.scenario.n_agents, 3)
    True
    """
    scn = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if not isinstance(scn, Scenario):
        raise TypeError(f"scenario must be a Scenario, a name or a path, got {scenario!r}")
    ctrl = get_controller(controller)
    if method not in SIMULATE_METHODS:
        raise ValueError(f"method must be one of {SIMULATE_METHODS}, got {method!r}")
    n_periods = _periods(scn, duration, record_every)
    if seed is None:
        seed = int(np.random.SeedSequence().generate_state(1)[0])
    sim = TeamSimulator(scn, 1)
    sim.reset([seed], initial=initial)
    opts = dict(controller_options or {})
    if method == "solve_ivp":
        from .reference import run_solve_ivp

        ts, xs, us = run_solve_ivp(
            sim,
            ctrl.name,
            n_periods,
            record_every,
            opts,
            rtol or 1e-8,
            atol or 1e-8,
            ivp_method,
            stop_on_exit,
        )
    else:
        rec = sim.advance(
            n_periods,
            ctrl.name,
            method,
            record_every=record_every,
            options=opts,
            rtol=rtol or DEFAULT_RTOL,
            atol=atol or DEFAULT_ATOL,
            stop_on_exit=stop_on_exit,
        )
        keep = np.isfinite(rec.t[:, 0])
        ts, xs, us = rec.t[keep, 0], rec.x[keep, 0], rec.u[keep, 0]
    roll = _assemble(sim, ts, xs, us, ctrl.name, method, seed)
    if method in ("continuous", "solve_ivp"):
        default = (DEFAULT_RTOL, DEFAULT_ATOL) if method == "continuous" else (1e-8, 1e-8)
        roll.metrics["rtol"] = float(rtol or default[0])
        roll.metrics["atol"] = float(atol or default[1])
    return roll
