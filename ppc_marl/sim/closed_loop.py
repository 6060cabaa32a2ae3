"""The compiled closed loop of one copy: plant, controller and bookkeeping.

Three ways to integrate (:class:`~ppc_marl.sim.work.Method`):

* ``ZOH``: sampled-data control. The controller runs at the start of each control
  period and its (saturated) output is held for K fixed RK4 steps of ``dt``; what an
  environment step does with a policy's action (:func:`held_period`).
* ``RK4``: fixed-step RK4 at ``dt`` with the controller evaluated at every stage: the
  continuous-time closed loop, *not* converged for stiff envelopes (PAPER-NOTES); a
  stage that leaves a transform's domain is held at its bound, and every hold is counted.
* ``ADAPTIVE``: Dormand-Prince 5(4) with error control (``rtol``, ``atol``) and
  domain-aware rejection: a step any of whose stages needs a normalized error held at
  its bound is rejected and retried smaller, so the integrator never holds. Steps land
  on every control-period boundary (the gust changes there), which makes the recorded
  samples exact. Within a period the last stage, ``f(x1, t + h)``, is the next step's
  first (FSAL): the quaternions are renormalized at the period's end only (the true
  solution keeps them unit; the error control keeps the drift at the tolerance). When a
  step would have to be smaller than ``h_min``, the true solution leaves an envelope:
  the copy's run ends there (``stop_on_exit``) with the exit time,
  the edge or agent and the level recorded in the monitor.

The controller is a *law* reached through :mod:`ppc_marl.sim.laws` (``law_init``,
``law_act``, ``law_margin``), resolved at compile time by the type of its parameter
record: every kernel here is written once and compiled (and cached) per controller,
and a call compiles only the controller it uses.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..core.arrays import copy1, copy2, fill1
from ..core.dynamics import (
    EULER_GIVEN,
    EULER_NEAR,
    euler_rows,
    euler_rows_near,
    finish_step,
    gust_update,
    rhs_given,
    sinusoid_factors,
)
from ..core.envelopes import edge_margins
from ..core.formation import edge_errors, gather_view
from ..core.jit import kernel
from ..core.records import (
    D_C_COL,
    D_C_CON,
    E_EP,
    E_EQ,
    E_RHO_P,
    E_RHO_Q,
    MA_MIN_MV,
    MA_T_EXIT_V,
    ME_MIN_MP,
    ME_MIN_MQ,
    ME_T_EXIT_P,
    ME_T_EXIT_Q,
    NX,
    P_AMP,
    P_FREQ,
    P_GUST_SIGMA,
    Batch,
    Count,
    Law,
    Setup,
)
from ..core.rng import standard_normal
from .laws import law_act, law_init, law_margin
from .monitor import mark_diverged, track
from .work import (
    A_COS,
    A_COS_H,
    A_SCRATCH,
    A_SIN,
    A_SIN_H,
    NOISE,
    U0,
    X1,
    XS,
    Method,
    U,
    make_work,
)

__all__ = [
    "saturate",
    "count_evaluation",
    "count_saturated",
    "draw_gust",
    "held_period",
    "held_step",
    "team_act",
    "team_init",
    "track_own",
    "closed_loop",
    "closed_loop_parallel",
    "team_eval",
]

# Dormand-Prince 5(4): nodes, stage coefficients (row s-1 for stage s; row 5 = the
# 5th-order weights), error weights (5th minus 4th order).
_C = np.array([0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0])
_A = np.array(
    [
        [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
        [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
        [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
        [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
        [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
        [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
    ]
)
_E = np.array(
    [
        71.0 / 57600.0,
        0.0,
        -71.0 / 16695.0,
        71.0 / 1920.0,
        -17253.0 / 339200.0,
        22.0 / 525.0,
        -1.0 / 40.0,
    ]
)
#: Growth and shrink limits of the adaptive step, and its safety factor.
_FAC_MAX, _FAC_MIN, _SAFETY = 5.0, 0.2, 0.9
#: A step rejected because a stage left a domain is retried this much smaller.
_DOMAIN_SHRINK = 0.25


@kernel
def saturate(u, u_max) -> int:
    """Clip ``u`` (N, 6) to ``+-u_max`` (6,) in place; return the clipped component count."""
    count = 0
    for i in range(u.shape[0]):
        for c in range(6):
            if u[i, c] > u_max[c]:
                u[i, c] = u_max[c]
                count += 1
            elif u[i, c] < -u_max[c]:
                u[i, c] = -u_max[c]
                count += 1
    return count


@kernel(inline=True)
def count_evaluation(u, held, u_max, counts) -> None:
    """Saturate one evaluation's ``u`` (N, 6) in place and count it in one copy's ``counts``.

    See :func:`count_saturated`.
    """
    count_saturated(saturate(u, u_max), held, counts)


@kernel(inline=True)
def count_saturated(nsat, held, counts) -> None:
    """Count one controller evaluation in one copy's ``counts``.

    Its ``nsat`` clipped components and the errors its law held at a bound (``held`` (3,):
    distance, orientation, own).
    """
    counts[Count.SAT_COMPONENTS] += nsat
    counts[Count.EVALS] += 1
    if nsat > 0:
        counts[Count.SAT_EVALS] += 1
    counts[Count.HELD_P] += held[0]
    counts[Count.HELD_Q] += held[1]
    counts[Count.HELD_V] += held[2]


@kernel(inline=True)
def _add_u2(u, dt, counts) -> None:
    """``int sum_i |u_i|^2 dt`` over a step of ``dt`` with ``u`` (N, 6) at its start."""
    u2 = 0.0
    for i in range(u.shape[0]):
        for c in range(6):
            u2 += u[i, c] * u[i, c]
    counts[Count.U2] += u2 * dt


@kernel(inline=True)
def draw_gust(state, b, plant, physics, noise) -> None:
    """Advance copy ``b``'s held gust over one period, noise (N, 6) from its own stream.

    ``plant`` (N, PLANT.width) are the copy's parameters.
    """
    if physics.gust_decay < 0.0:
        return
    st = state.stream[b]
    for i in range(noise.shape[0]):
        for c in range(6):
            noise[i, c] = standard_normal(st)
    gust_update(state.gust[b], plant[:, P_GUST_SIGMA], physics.gust_decay, noise, physics.gust_clip)


@kernel(internal=True)
def _start_sinusoid(plant, t0, dt, amp) -> None:
    """Sinusoid factors ``A sin(omega_c t)`` of a period of held RK4 steps.

    Row 0 at ``t0``, and the rotation state ``sin, cos`` of ``omega_c t0`` (rows ``A_SIN``,
    ``A_COS``) and of half a step (``A_SIN_H``, ``A_COS_H``) from which
    :func:`_advance_sinusoid` steps the later half-step times by the angle-addition formula:
    four trigonometric calls per agent and period instead of two per step.
    """
    for i in range(amp.shape[1]):
        w_c = plant[i, P_FREQ]
        amp[A_SIN, i] = math.sin(w_c * t0)
        amp[A_COS, i] = math.cos(w_c * t0)
        amp[A_SIN_H, i] = math.sin(0.5 * w_c * dt)
        amp[A_COS_H, i] = math.cos(0.5 * w_c * dt)
        amp[0, i] = plant[i, P_AMP] * amp[A_SIN, i]


@kernel(inline=True)
def _advance_sinusoid(plant, amp, row) -> None:
    """Half a step on: rotate the sinusoid's state, its factors into ``amp[row]``."""
    for i in range(amp.shape[1]):
        s, c = amp[A_SIN, i], amp[A_COS, i]
        sh, ch = amp[A_SIN_H, i], amp[A_COS_H, i]
        amp[A_SIN, i] = s * ch + c * sh
        amp[A_COS, i] = c * ch - s * sh
        amp[row, i] = plant[i, P_AMP] * amp[A_SIN, i]


@kernel(inline=True)
def _rk4_held(x, t, dt, plant, gust, physics, w, have_euler) -> None:
    """One classical RK4 step of ``x`` with the action ``w.act[U]`` held.

    Stage 1 reuses ``w.euler`` when ``have_euler`` (else fills it), stages 2-4 derive their
    angles from it; ``w.amp[0]`` holds the factors at ``t``. The result is left in ``x``,
    not normalized, and the step's start in ``w.stage[XS]``.
    """
    k, xs, u = w.stage, w.stage[XS], w.act[U]
    g = physics.gravity
    _advance_sinusoid(plant, w.amp, 1)
    _advance_sinusoid(plant, w.amp, 2)
    if not have_euler:
        euler_rows(x, w.euler)
    rhs_given(x, u, w.amp[0], w.euler, EULER_GIVEN, x, plant, gust, g, k[0])
    for st in range(1, 4):
        h = dt if st == 3 else 0.5 * dt
        for i in range(x.shape[0]):
            for c in range(NX):
                xs[i, c] = x[i, c] + h * k[st - 1, i, c]
        amp = w.amp[2 if st == 3 else 1]
        rhs_given(xs, u, amp, w.euler, EULER_NEAR, x, plant, gust, g, k[st])
    for i in range(x.shape[0]):
        for c in range(NX):
            xs[i, c] = x[i, c]
            x[i, c] += dt / 6.0 * (k[0, i, c] + 2.0 * k[1, i, c] + 2.0 * k[2, i, c] + k[3, i, c])
    copy1(w.amp[0], w.amp[2])


# ---------------------------------------------------------------------- the law, per team
@kernel(internal=True)
def team_act(x, t, params, mem_b, setup, w) -> None:
    """Every agent's law at state ``x`` (N, NX) and time ``t``: ``w.act[U]`` (N, 6).

    Each from its local view alone; ``w.held[0]`` counts the errors held at a bound.
    """
    edge_errors(x, t, setup.topo, setup.design, w.euler, w.err)
    held = w.held[0]
    fill1(held, 0.0)
    u = w.act[U]
    for i in range(x.shape[0]):
        ns = gather_view(x, i, setup.topo, setup.design, w.err, w.euler, w.local)
        law_act(ns, w.local, t, params, i, mem_b[i], u[i], held)


@kernel(internal=True)
def team_init(x, t, params, mem_b, setup, w) -> None:
    """Every agent's law memory at the start of an episode (PPC: ``rho_v(0)``)."""
    edge_errors(x, t, setup.topo, setup.design, w.euler, w.err)
    for i in range(x.shape[0]):
        ns = gather_view(x, i, setup.topo, setup.design, w.err, w.euler, w.local)
        law_init(ns, w.local, t, params, i, mem_b[i])


@kernel(internal=True)
def _own_margins(x, t, params, mem_b, setup, w, out) -> None:
    """The controller's own margin of every agent at ``(x, t)`` into ``out`` (N,).

    From the errors of ``x`` already in ``w``.
    """
    for i in range(x.shape[0]):
        ns = gather_view(x, i, setup.topo, setup.design, w.err, w.euler, w.local)
        m = law_margin(ns, w.local, t, params, i, mem_b[i])
        out[i] = m if m == m else -math.inf


@kernel(internal=True)
def track_own(x, t, b, law, setup, monitor, w) -> bool:
    """Bookkeeping of the controller's own envelope (PPC: the velocity level) at ``x``.

    After :func:`~ppc_marl.sim.monitor.track` left ``x``'s errors in ``w``. Returns whether
    it is left at ``x``.
    """
    ma = monitor.agent[b]
    m = w.amp[A_SCRATCH]  # scratch (N,)
    _own_margins(x, t, law.params, law.mem[b], setup, w, m)
    left = False
    for i in range(x.shape[0]):
        ma[i, MA_MIN_MV] = min(ma[i, MA_MIN_MV], m[i])
        if m[i] <= 0.0:
            left = True
            ma[i, MA_T_EXIT_V] = min(ma[i, MA_T_EXIT_V], t)
    if left:
        monitor.counts[b, Count.VVIOL_STEPS] += 1
    return left


# ---------------------------------------------------------------------- fixed steps
@kernel(internal=True)
def held_step(x, t, plant, gust, setup, monitor, b, w, have_euler) -> bool:
    """One physics step ``[t, t + dt]`` of copy ``b``'s state ``x``, then its bookkeeping.

    The action ``w.act[U]`` is held; False when the state diverged (the copy is then marked
    and stops). ``have_euler``: ``w.euler`` holds the angles of ``x``.
    """
    counts = monitor.counts[b]
    dt = setup.physics.dt
    _add_u2(w.act[U], dt, counts)
    _rk4_held(x, t, dt, plant, gust, setup.physics, w, have_euler)
    counts[Count.STEPS] += 1
    if not finish_step(x):
        mark_diverged(monitor, b, t + dt)
        return False
    # the angles at the step's end follow from those at its start (w.euler), as the
    # stages' do; every period's first stage computes them afresh, so nothing drifts
    euler_rows_near(x, w.stage[XS], w.euler)
    track(x, t + dt, b, setup, monitor, w, True)
    return True


@kernel(internal=True)
def held_period(b, t0, batch, setup, w) -> bool:
    """One control period of copy ``b`` with the action ``w.act[U]`` (N, 6) [N, N m] held.

    Held for K RK4 steps of ``dt`` (what an env step does), bookkeeping after every step.
    The gust is not advanced here. False when the state diverged.
    """
    x, plant, gust = batch.state.x[b], batch.plant[b], batch.state.gust[b]
    dt = setup.physics.dt
    _start_sinusoid(plant, t0, dt, w.amp)
    for s in range(setup.physics.substeps):
        if not held_step(x, t0 + s * dt, plant, gust, setup, batch.monitor, b, w, s > 0):
            return False
    return True


@kernel(internal=True)
def _zoh_period(b, t0, law, own, batch, setup, w) -> bool:
    """The ZOH method's period: the law at its start, saturated and counted, held for K steps.

    Under ``own`` the law's own envelope is tracked after every step.
    """
    x, plant, gust = batch.state.x[b], batch.plant[b], batch.state.gust[b]
    physics, monitor = setup.physics, batch.monitor
    team_act(x, t0, law.params, law.mem[b], setup, w)
    count_evaluation(w.act[U], w.held[0], physics.u_max, monitor.counts[b])
    _start_sinusoid(plant, t0, physics.dt, w.amp)
    for s in range(physics.substeps):
        if not held_step(x, t0 + s * physics.dt, plant, gust, setup, monitor, b, w, s > 0):
            return False
        if own:
            track_own(x, t0 + (s + 1) * physics.dt, b, law, setup, monitor, w)
    return True


@kernel(internal=True)
def _stage(x, t, st, b, law, batch, setup, w) -> int:
    """Stage ``st`` of the closed loop at ``(x, t)``: the law, saturated, then the derivative.

    ``w.stage[st] = f(x, u, t)``; ``w.held[0]`` holds the stage's holds. Returns the number
    of clipped components.
    """
    team_act(x, t, law.params, law.mem[b], setup, w)
    nsat = saturate(w.act[U], setup.physics.u_max)
    plant = batch.plant[b]
    sinusoid_factors(plant, t, w.amp[st])
    gust, g = batch.state.gust[b], setup.physics.gravity
    rhs_given(x, w.act[U], w.amp[st], w.euler, EULER_GIVEN, x, plant, gust, g, w.stage[st])
    return nsat


@kernel(internal=True)
def _rk4_period(b, t0, law, own, batch, setup, w) -> bool:
    """One control period of fixed RK4 steps with the law at every stage.

    Every evaluation (and hold) counted. False when the state diverged.
    """
    x = batch.state.x[b]
    physics, monitor = setup.physics, batch.monitor
    counts = monitor.counts[b]
    k, xs = w.stage, w.stage[XS]
    dt = physics.dt
    for s in range(physics.substeps):
        t = t0 + s * dt
        for st in range(4):
            h = 0.0 if st == 0 else (dt if st == 3 else 0.5 * dt)
            if st > 0:
                for i in range(x.shape[0]):
                    for c in range(NX):
                        xs[i, c] = x[i, c] + h * k[st - 1, i, c]
            nsat = _stage(x if st == 0 else xs, t + h, st, b, law, batch, setup, w)
            count_saturated(nsat, w.held[0], counts)
            if st == 0:
                _add_u2(w.act[U], dt, counts)
        counts[Count.RHS_EVALS] += 4
        for i in range(x.shape[0]):
            for c in range(NX):
                x[i, c] += (
                    dt / 6.0 * (k[0, i, c] + 2.0 * k[1, i, c] + 2.0 * k[2, i, c] + k[3, i, c])
                )
        counts[Count.STEPS] += 1
        t_end = t0 + (s + 1) * dt
        if not finish_step(x):
            mark_diverged(monitor, b, t_end)
            return False
        track(x, t_end, b, setup, monitor, w, False)
        if own:
            track_own(x, t_end, b, law, setup, monitor, w)
    return True


# ---------------------------------------------------------------------- adaptive
@kernel(inline=True)
def _combine(xs, x, h, k, coef, n_stages) -> None:
    """``xs = x + h sum_s coef[s] k[s]`` over the first ``n_stages`` stages."""
    for i in range(x.shape[0]):
        for c in range(NX):
            acc = 0.0
            for s in range(n_stages):
                acc += coef[s] * k[s, i, c]
            xs[i, c] = x[i, c] + h * acc


@kernel(internal=True)
def _error_norm(x0, x1, h, k, rtol, atol) -> float:
    """RMS of the embedded error estimate, scaled by ``atol + rtol max(|x0|, |x1|)``."""
    acc = 0.0
    for i in range(x0.shape[0]):
        for c in range(NX):
            e = 0.0
            for s in range(7):
                e += _E[s] * k[s, i, c]
            r = h * e / (atol + rtol * max(abs(x0[i, c]), abs(x1[i, c])))
            acc += r * r
    return math.sqrt(acc / (x0.shape[0] * NX))


@kernel(internal=True)
def _edge_worst(err, design):
    """The smallest normalized margin over every edge's distance and orientation level.

    From ``err``, and where: ``(margin, level (0: p, 1: q), edge)``.
    """
    best, kind, idx = math.inf, 0, 0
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
        if mp < best:
            best, kind, idx = mp, 0, k
        if mq < best:
            best, kind, idx = mq, 1, k
    return best, kind, idx


@kernel(internal=True)
def _declare_exit(t, b, own_m, setup, monitor, w) -> None:
    """The true solution of copy ``b`` leaves an envelope right after ``t``: mark it, end the run.

    The envelope closest to its bound at the current state (an edge's distance or
    orientation level, from ``w.err``, or an agent's own level, margins ``own_m`` (N,)) is
    marked left at ``t`` with margin 0, and the copy's run ends.
    """
    best, kind, idx = _edge_worst(w.err, setup.design)
    for i in range(own_m.shape[0]):
        if own_m[i] < best:
            best, kind, idx = own_m[i], 2, i
    me, ma, c = monitor.edge[b], monitor.agent[b], monitor.counts[b]
    if kind == 0:
        me[idx, ME_T_EXIT_P] = min(me[idx, ME_T_EXIT_P], t)
        me[idx, ME_MIN_MP] = min(me[idx, ME_MIN_MP], 0.0)
        c[Count.VIOL_STEPS] += 1
    elif kind == 1:
        me[idx, ME_T_EXIT_Q] = min(me[idx, ME_T_EXIT_Q], t)
        me[idx, ME_MIN_MQ] = min(me[idx, ME_MIN_MQ], 0.0)
        c[Count.VIOL_STEPS] += 1
    else:
        ma[idx, MA_T_EXIT_V] = min(ma[idx, MA_T_EXIT_V], t)
        ma[idx, MA_MIN_MV] = min(ma[idx, MA_MIN_MV], 0.0)
        c[Count.VVIOL_STEPS] += 1
    c[Count.EXITED] = 1.0


@kernel(inline=True)
def _clear_holds(row) -> None:
    """Zero the hold counts (columns 0-2) of a ``Work.held`` row."""
    for c in range(3):
        row[c] = 0.0


@kernel(internal=True)
def _dp_stages(x, t, h, first, stop_at_hold, b, law, batch, setup, w) -> int:
    """Dormand-Prince stages ``first .. 6`` of a step of size ``h`` from ``(x, t)``.

    Into ``w.stage`` (stage 0's action into ``w.act[U0]``, its clipped-component count into
    ``w.held[1, 3]``; stage 6's, at the step's end, stay in ``w.act[U]`` and ``w.held[0,
    3]``, for the next step's stage 0); ``w.held[1, :3]`` adds their holds. Returns the
    first stage that needed a hold (-1: none); ``stop_at_hold`` skips the remaining stages
    then.
    """
    held_at = -1
    counts = batch.monitor.counts[b]
    for st in range(first, 7):
        if st == 0:
            w.held[1, 3] = _stage(x, t, 0, b, law, batch, setup, w)
            copy2(w.act[U0], w.act[U])
        else:
            _combine(w.stage[XS], x, h, w.stage, _A[st - 1], st)
            nsat = _stage(w.stage[XS], t + _C[st] * h, st, b, law, batch, setup, w)
            if st == 6:
                w.held[0, 3] = nsat
        counts[Count.RHS_EVALS] += 1
        for c in range(3):
            w.held[1, c] += w.held[0, c]
        if w.held[0, 0] + w.held[0, 1] + w.held[0, 2] > 0 and held_at < 0:
            held_at = st
            if stop_at_hold:
                return held_at
    return held_at


@kernel(internal=True)
def _adaptive_period(b, t0, h, law, batch, setup, plan, w):
    """One control period by Dormand-Prince 5(4) steps landing on its end.

    Returns ``(status, h)``: status 0 finished, 1 diverged, 2 the run ended at an
    envelope exit; ``h`` the step size to try next.
    """
    x = batch.state.x[b]
    physics, monitor = setup.physics, batch.monitor
    counts = monitor.counts[b]
    x1 = w.stage[X1]
    t_end = t0 + physics.substeps * physics.dt
    t = t0
    have_k1 = False
    fac_max = _FAC_MAX
    while t < t_end:
        h = min(h, t_end - t)
        last = h >= t_end - t
        at_floor = h <= plan.h_min
        if not have_k1:
            _clear_holds(w.held[1])
        held_at = _dp_stages(x, t, h, 1 if have_k1 else 0, not at_floor, b, law, batch, setup, w)
        exited = held_at >= 0
        if not exited or not plan.stop_on_exit:
            _combine(x1, x, h, w.stage, _A[5], 6)
        if not exited and plan.stop_on_exit:
            # stage 6 is at (x1, t + h): its edge errors are in w.err
            exited = _edge_worst(w.err, setup.design)[0] <= 0.0
        if exited and not at_floor:
            counts[Count.DOMAIN_REJECTED] += 1
            have_k1 = held_at != 0  # stage 1 at (x, t) does not depend on h
            _clear_holds(w.held[1])
            h = max(_DOMAIN_SHRINK * h, plan.h_min)
            fac_max = 1.0
            continue
        if exited and plan.stop_on_exit:
            own_m = w.amp[A_SCRATCH]
            fill1(own_m, math.inf)
            edge_errors(x, t, setup.topo, setup.design, w.euler, w.err)
            if plan.track_own:
                _own_margins(x, t, law.params, law.mem[b], setup, w, own_m)
            _declare_exit(t, b, own_m, setup, monitor, w)
            return 2, h
        # past an exit at h_min (stop_on_exit off) the holds are counted, no error control
        err = 0.0 if exited else _error_norm(x, x1, h, w.stage, plan.rtol, plan.atol)
        if not (err <= 1.0):
            counts[Count.REJECTED] += 1
            h = max(
                h * (max(_FAC_MIN, _SAFETY * err**-0.2) if err == err else _FAC_MIN), plan.h_min
            )
            fac_max = 1.0
            have_k1 = True
            _clear_holds(w.held[1])
            continue
        # accepted; the action at the step's start counts as the step's evaluation
        if not exited:
            _clear_holds(w.held[1])
        count_saturated(int(w.held[1, 3]), w.held[1], counts)
        _add_u2(w.act[U0], h, counts)
        copy2(x, x1)
        t = t_end if last else t + h
        counts[Count.STEPS] += 1
        # within the period the last stage, f(x1, t + h) under the same gust, is the next
        # step's first (FSAL): the quaternions are renormalized only at the period's end
        fsal = not last and not exited
        sound = finish_step(x, not fsal)
        fsal = fsal and sound
        if fsal:
            copy2(w.stage[0], w.stage[6])
            copy2(w.act[U0], w.act[U])
            w.held[1, 3] = w.held[0, 3]
        else:
            copy2(w.act[U], w.act[U0])
        if not sound:
            mark_diverged(monitor, b, t)
            return 1, h
        track(x, t, b, setup, monitor, w, fsal)
        if plan.track_own:
            track_own(x, t, b, law, setup, monitor, w)
        have_k1 = fsal
        if not last:
            h = h * (_FAC_MAX if err == 0.0 else min(fac_max, max(_FAC_MIN, _SAFETY * err**-0.2)))
        fac_max = _FAC_MAX
    return 0, h


# ---------------------------------------------------------------------- one copy, a run
@kernel(internal=True)
def _record(r, b, t, x, law, setup, rec, w, ctrl) -> None:
    """Sample ``r`` of copy ``b``: its state and the (saturated) action at ``(x, t)``.

    ``ctrl`` recomputes the law's action there (not counted), else ``w.act[U]`` is used.
    """
    if r >= rec.x.shape[0]:
        return
    if ctrl:
        team_act(x, t, law.params, law.mem[b], setup, w)
        saturate(w.act[U], setup.physics.u_max)
    copy2(rec.x[r, b], x)
    copy2(rec.u[r, b], w.act[U])
    rec.t[r, b] = t


@kernel(internal=True)
def _exit_time(monitor, b) -> float:
    """The earliest envelope exit of copy ``b`` [s] (``inf``: none)."""
    t = math.inf
    me, ma = monitor.edge[b], monitor.agent[b]
    for k in range(me.shape[0]):
        t = min(t, me[k, ME_T_EXIT_P], me[k, ME_T_EXIT_Q])
    for i in range(ma.shape[0]):
        t = min(t, ma[i, MA_T_EXIT_V])
    return t


@kernel(internal=True)
def _advance_copy(b, law, batch, setup, plan, rec, w) -> None:
    """``plan.n_periods`` control periods of copy ``b`` (see the module docstring)."""
    state, monitor, physics = batch.state, batch.monitor, setup.physics
    counts = monitor.counts[b]
    x = state.x[b]
    period = physics.substeps * physics.dt
    if plan.first:
        t_start = state.periods[b] * period
        team_init(x, t_start, law.params, law.mem[b], setup, w)
        if plan.track_own:  # the errors of x at t_start are in w (team_init computed them)
            track_own(x, t_start, b, law, setup, monitor, w)
    h = physics.dt
    r = 0
    status = 0 if counts[Count.DIVERGED] == 0 else 1
    if counts[Count.EXITED] > 0:
        status = 2
    for p in range(plan.n_periods):
        if status != 0:
            break
        tp = state.periods[b] * period
        zoh = plan.method == Method.ZOH
        if rec.every > 0 and p % rec.every == 0:
            _record(r, b, tp, x, law, setup, rec, w, True)
            r += 1
        if zoh:
            status = 0 if _zoh_period(b, tp, law, plan.track_own, batch, setup, w) else 1
        elif plan.method == Method.RK4:
            status = 0 if _rk4_period(b, tp, law, plan.track_own, batch, setup, w) else 1
        else:
            status, h = _adaptive_period(b, tp, h, law, batch, setup, plan, w)
        if status == 0:
            draw_gust(state, b, batch.plant[b], physics, w.act[NOISE])
            state.periods[b] += 1
    if rec.every > 0 and status != 1:
        # the final state, or the last accepted state before an exit (mid-period)
        t_last = _exit_time(monitor, b) if status == 2 else state.periods[b] * period
        _record(r, b, t_last, x, law, setup, rec, w, True)


@kernel
def closed_loop(
    lo, hi, params, mem, plant, state, monitor, topo, design, physics, plan, rec
) -> None:
    """Copies ``lo .. hi - 1`` in closed loop with the law of ``params``, one after another.

    See the module docstring. The records come unpacked (a ``Law``, a ``Batch``, a
    ``Setup``): numba's ``prange`` cannot pass nested records to
    :func:`closed_loop_parallel`'s body.
    """
    law, batch, setup = Law(params, mem), Batch(plant, state, monitor), Setup(topo, design, physics)
    w = make_work(state.x.shape[1], topo.ends.shape[0], topo.max_degree)
    for b in range(lo, hi):
        _advance_copy(b, law, batch, setup, plan, rec, w)


@kernel(parallel=True)
def closed_loop_parallel(
    n_chunks, params, mem, plant, state, monitor, topo, design, physics, plan, rec
) -> None:
    """:func:`closed_loop` with ``n_chunks`` chunks of copies spread over the cores.

    Each chunk's writes happen in the serial kernel, as numba's ``prange`` needs.
    """
    nb = state.x.shape[0]
    for c in prange(n_chunks):
        closed_loop(
            c * nb // n_chunks,
            (c + 1) * nb // n_chunks,
            params,
            mem,
            plant,
            state,
            monitor,
            topo,
            design,
            physics,
            plan,
            rec,
        )


@kernel
def team_eval(what, x, t, params, mem_b, setup, w, out) -> None:
    """One team at ``(x, t)``, for callers outside the loop (the solve_ivp reference).

    ``what`` 0 sets the memory ``mem_b`` (N, width), 1 writes the actions (unsaturated,
    holds in ``w.held[0]``) into ``out`` (N, 6), 2 the own-envelope margins into ``out[:,
    0]``.
    """
    if what == 0:
        team_init(x, t, params, mem_b, setup, w)
    elif what == 1:
        team_act(x, t, params, mem_b, setup, w)
        copy2(out, w.act[U])
    else:
        edge_errors(x, t, setup.topo, setup.design, w.euler, w.err)
        m = w.amp[A_SCRATCH]
        _own_margins(x, t, params, mem_b, setup, w, m)
        for i in range(x.shape[0]):
            out[i, 0] = m[i]
