"""The compiled closed loop: K fixed RK4 substeps per control period, batched over copies.

Two ways to close the loop (``mode``):

* ``CONTINUOUS``: the controller is evaluated inside every right-hand-side evaluation
  (every RK4 stage), i.e. RK4 on the continuous-time closed-loop ODE;
* ``ZOH``: the controller is evaluated at the start of each control period and its
  output held for the K substeps (sampled-data control, what the environment does).

The controller is chosen by ``ctrl``: ``PPC``, ``GRADIENT``, ``ZERO`` or ``EXTERNAL``
(``u_ext`` given per period, e.g. an RL policy's action). Every physics step ends with
the envelope bookkeeping: minimum normalized margins per edge and agent, violation,
collision, connectivity and singularity counts (see ``STAT_*``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .controllers.gradient import gradient_team
from .controllers.ppc import ppc_team, saturate, team_desired_velocity, team_errors
from .dynamics import NX, gust_update, normalize_quaternions, rhs_team_at, sinusoid_amplitudes
from .envelopes import margin_dist, margin_sym, rho_exp, rho_p_normalized

CONTINUOUS, ZOH = 0, 1
PPC, GRADIENT, ZERO, EXTERNAL = 0, 1, 2, 3

# per-copy statistics columns
STAT_HELD_P = 0  # distance errors held at their bound (controller evaluations)
STAT_HELD_Q = 1
STAT_HELD_V = 2
STAT_SAT = 3  # saturated force/torque components (controller evaluations)
STAT_VIOL_STEPS = 4  # physics steps with any distance/orientation envelope breached
STAT_COLL_STEPS = 5  # physics steps with an edge at or below d_col
STAT_CONN_STEPS = 6  # physics steps with an edge at or beyond d_con
STAT_SING_STEPS = 7  # physics steps with an agent within singularity_margin of |theta| = pi/2
STAT_DIVERGED = 8  # 1 if the state became non-finite (the run of that copy stopped)
STAT_U2 = 9  # integral of sum_i |u_i|^2 dt
STAT_EVALS = 10  # controller evaluations
STAT_SAT_EVALS = 11  # controller evaluations with any component saturated
STAT_T_VIOL = 12  # first time a distance/orientation envelope was breached (inf: never)
STAT_STEPS = 13  # physics steps taken
STAT_VVIOL_STEPS = 14  # physics steps with a velocity envelope breached
STAT_T_COLL = 15  # first collision time (inf: never)
STAT_T_CONN = 16  # first connectivity loss (inf: never)
N_STATS = 17


def new_stats(batch: int) -> np.ndarray:
    s = np.zeros((batch, N_STATS))
    s[:, STAT_T_VIOL] = np.inf
    s[:, STAT_T_COLL] = np.inf
    s[:, STAT_T_CONN] = np.inf
    return s


@njit(cache=True)
def _control(
    ctrl,
    xb,
    t,
    edges,
    edge_f,
    ptr,
    nbr,
    edg,
    sgn,
    agent_f,
    rho_v0b,
    gains,
    scratch,
    vdes,
    u,
    counters,
):
    if ctrl == 0:
        ppc_team(
            xb, t, edges, edge_f, ptr, nbr, edg, sgn, agent_f, rho_v0b, scratch, vdes, u, counters
        )
    elif ctrl == 1:
        gradient_team(xb, edges, edge_f, ptr, nbr, edg, sgn, gains, scratch, u)
    else:
        u[:, :] = 0.0


@njit(cache=True)
def _control_counted(
    ctrl, xb, t, edges, edge_f, ptr, nbr, edg, sgn, agent_f, rho_v0b, gains, scratch, vdes, u,
    counters, u_max, sb,
):  # fmt: skip
    """One controller evaluation, saturated, with its held/saturation counts in ``sb``."""
    counters[:] = 0.0
    _control(ctrl, xb, t, edges, edge_f, ptr, nbr, edg, sgn, agent_f, rho_v0b, gains, scratch,
             vdes, u, counters)  # fmt: skip
    sb[STAT_HELD_P] += counters[0]
    sb[STAT_HELD_Q] += counters[1]
    sb[STAT_HELD_V] += counters[2]
    _saturate_counted(u, u_max, sb)


@njit(cache=True)
def _saturate_counted(u, u_max, sb) -> None:
    """Saturate one evaluation's ``u`` and count it (and its clipped components) in ``sb``."""
    nsat = saturate(u, u_max)
    sb[STAT_SAT] += nsat
    sb[STAT_EVALS] += 1
    if nsat > 0:
        sb[STAT_SAT_EVALS] += 1


@njit(cache=True)
def _stage(xs, xb, h, k):
    """``xs = xb + h k`` (an RK4 stage point)."""
    for i in range(xb.shape[0]):
        for c in range(xb.shape[1]):
            xs[i, c] = xb[i, c] + h * k[i, c]


@njit(cache=True)
def _track(
    xb,
    t,
    edges,
    edge_f,
    ptr,
    nbr,
    edg,
    sgn,
    agent_f,
    rho_v0b,
    scratch,
    vdes,
    e_p,
    e_q,
    euler,
    d_col2,
    d_con2,
    theta_max,
    min_mp,
    min_mq,
    min_mv,
    min_d2,
    max_d2,
    stats_b,
    dummy,
    track_v,
):
    """Envelope bookkeeping at the end of a physics step (or at t0)."""
    team_errors(xb, edges, edge_f, euler, e_p, e_q)
    viol = False
    coll = False
    conn = False
    for k in range(edges.shape[0]):
        rp = rho_p_normalized(t, edge_f[k, 3], edge_f[k, 1], edge_f[k, 2], edge_f[k, 4])
        mp = margin_dist(e_p[k] / rp, edge_f[k, 1], edge_f[k, 2])
        if mp < min_mp[k]:
            min_mp[k] = mp
        rq = rho_exp(t, edge_f[k, 5], edge_f[k, 6], edge_f[k, 7])
        mq = 1.0
        for c in range(3):
            mq = min(mq, margin_sym(e_q[k, c] / rq))
        if mq < min_mq[k]:
            min_mq[k] = mq
        if mp <= 0.0 or mq <= 0.0:
            viol = True
        d2 = e_p[k] + edge_f[k, 0]
        if d2 < min_d2[k]:
            min_d2[k] = d2
        if d2 > max_d2[k]:
            max_d2[k] = d2
        if d2 <= d_col2[k]:
            coll = True
        if d2 >= d_con2[k]:
            conn = True
    vviol = False
    sing = False
    if track_v:  # PPC's velocity envelope (its design), not needed by an env step
        team_desired_velocity(xb, t, edges, edge_f, ptr, nbr, edg, sgn, scratch, vdes, dummy)
    for i in range(xb.shape[0]):
        if track_v:
            for c in range(6):
                vc = xb[i, 7 + c] if c < 3 else xb[i, 10 + c - 3]
                rv = rho_exp(t, rho_v0b[i, c], agent_f[i, 2 + c], agent_f[i, 1])
                mv = margin_sym((vc - vdes[i, c]) / rv)
                if mv < min_mv[i]:
                    min_mv[i] = mv
                if mv <= 0.0:
                    vviol = True
        if abs(euler[i, 1]) >= theta_max:
            sing = True
    if viol:
        stats_b[STAT_VIOL_STEPS] += 1
        if t < stats_b[STAT_T_VIOL]:
            stats_b[STAT_T_VIOL] = t
    if vviol:
        stats_b[STAT_VVIOL_STEPS] += 1
    if coll:
        stats_b[STAT_COLL_STEPS] += 1
        if t < stats_b[STAT_T_COLL]:
            stats_b[STAT_T_COLL] = t
    if conn:
        stats_b[STAT_CONN_STEPS] += 1
        if t < stats_b[STAT_T_CONN]:
            stats_b[STAT_T_CONN] = t
    if sing:
        stats_b[STAT_SING_STEPS] += 1


@njit(cache=True)
def _finite(xb):
    for i in range(xb.shape[0]):
        for c in range(xb.shape[1]):
            if not math.isfinite(xb[i, c]):
                return False
    return True


@njit(cache=True)
def make_work(n: int, m: int, kmax: int):
    """Work arrays of :func:`advance_copy` for an N-agent, M-edge team (reused per copy)."""
    return (
        np.zeros((n + m + 3 * kmax, 6)),  # 0 controller scratch
        np.zeros((n, 6)),  # 1 v_des
        np.zeros((n, 6)),  # 2 u
        np.zeros(m),  # 3 e_p
        np.zeros((m, 3)),  # 4 e_q
        np.zeros((n, 3)),  # 5 Euler angles of the state (from the bookkeeping)
        np.zeros((n, NX)),  # 6 k1
        np.zeros((n, NX)),  # 7 k2
        np.zeros((n, NX)),  # 8 k3
        np.zeros((n, NX)),  # 9 k4
        np.zeros((n, NX)),  # 10 stage point
        np.zeros(3),  # 11 dummy counters
        np.zeros(3),  # 12 counters
        np.zeros(n),  # 13 sinusoid factor at the step start
        np.zeros(n),  # 14 ... at the midpoint
        np.zeros(n),  # 15 ... at the step end
    )


@njit(cache=True)
def max_degree(ptr) -> int:
    kmax = 1
    for i in range(ptr.shape[0] - 1):
        kmax = max(kmax, ptr[i + 1] - ptr[i])
    return kmax


@njit(cache=True)
def advance_copy(
    work, xb, t0b, n_periods, substeps, dt, mode, ctrl, edges, edge_f, ptr, nbr, edg, sgn,
    agent_f, rho_v0b, gains, u_max, u_ext_b, parb, gustb, sigmab, gust_decay, gust_clip,
    noise_b, gravity, d_col2, d_con2, theta_max, rec_every, rec_x_b, rec_u_b, sb, min_mp_b,
    min_mq_b, min_mv_b, min_d2_b, max_d2_b, track_initial, track_velocity,
) -> bool:  # fmt: skip
    """One copy of :func:`run_closed_loop` (its per-copy slices, ``_b``); returns
    whether the copy is still finite. Physics step ``j`` of the call spans
    ``[t0b + j dt, t0b + (j + 1) dt]``."""
    scratch, vdes, u, e_p, e_q, euler, k1, k2, k3, k4, xs = work[:11]
    dummy, counters, amp0, amp_mid, amp1 = work[11:]
    n = xb.shape[0]
    n_rec = rec_x_b.shape[0]
    cont = mode == 0
    have_euler = False  # euler[] holds the angles of xb (set by the bookkeeping)
    if track_initial:
        _track(xb, t0b, edges, edge_f, ptr, nbr, edg, sgn, agent_f, rho_v0b, scratch, vdes, e_p,
               e_q, euler, d_col2, d_con2, theta_max, min_mp_b, min_mq_b, min_mv_b, min_d2_b,
               max_d2_b, sb, dummy, track_velocity)  # fmt: skip
        have_euler = True
    sinusoid_amplitudes(parb, t0b, amp0)
    alive = True
    for p in range(n_periods):
        tp = t0b + (p * substeps) * dt
        if alive:
            if ctrl == 3:
                u[:, :] = u_ext_b[p]
                _saturate_counted(u, u_max, sb)
            else:
                _control_counted(ctrl, xb, tp, edges, edge_f, ptr, nbr, edg, sgn, agent_f,
                                 rho_v0b, gains, scratch, vdes, u, counters, u_max,
                                 sb)  # fmt: skip
        if rec_every > 0 and p % rec_every == 0:
            r = p // rec_every
            if r < n_rec:
                if alive:
                    rec_x_b[r] = xb
                    rec_u_b[r] = u
                else:
                    rec_x_b[r] = np.nan
                    rec_u_b[r] = np.nan
        if not alive:
            continue
        for s in range(substeps):
            j = p * substeps + s
            t = t0b + j * dt
            t_mid = t + 0.5 * dt
            t_end = t0b + (j + 1) * dt
            # CONTINUOUS: RK4 on the closed-loop ODE, the controller at every stage;
            # ZOH: the period's action held through all four stages
            if cont and s > 0:
                _control_counted(ctrl, xb, t, edges, edge_f, ptr, nbr, edg, sgn, agent_f,
                                 rho_v0b, gains, scratch, vdes, u, counters, u_max,
                                 sb)  # fmt: skip
            u2 = 0.0
            for i in range(n):
                for c in range(6):
                    u2 += u[i, c] * u[i, c]
            sb[STAT_U2] += u2 * dt
            sinusoid_amplitudes(parb, t_mid, amp_mid)
            sinusoid_amplitudes(parb, t_end, amp1)
            rhs_team_at(xb, u, amp0, euler, have_euler, parb, gustb, gravity, k1)
            for h, t_st, amp, kin, kout in ((0.5, t_mid, amp_mid, k1, k2),
                                            (0.5, t_mid, amp_mid, k2, k3),
                                            (1.0, t_end, amp1, k3, k4)):  # fmt: skip
                _stage(xs, xb, h * dt, kin)
                if cont:
                    _control(ctrl, xs, t_st, edges, edge_f, ptr, nbr, edg, sgn, agent_f,
                             rho_v0b, gains, scratch, vdes, u, counters)  # fmt: skip
                    saturate(u, u_max)
                rhs_team_at(xs, u, amp, euler, False, parb, gustb, gravity, kout)
            for i in range(n):
                for c in range(NX):
                    xb[i, c] += dt / 6.0 * (k1[i, c] + 2.0 * k2[i, c] + 2.0 * k3[i, c] + k4[i, c])
            normalize_quaternions(xb)
            amp0[:] = amp1
            sb[STAT_STEPS] += 1
            if not _finite(xb):
                sb[STAT_DIVERGED] = 1.0
                alive = False
                break
            _track(xb, t_end, edges, edge_f, ptr, nbr, edg, sgn, agent_f, rho_v0b, scratch, vdes,
                   e_p, e_q, euler, d_col2, d_con2, theta_max, min_mp_b, min_mq_b, min_mv_b,
                   min_d2_b, max_d2_b, sb, dummy, track_velocity)  # fmt: skip
            have_euler = True
        if alive and gust_decay >= 0.0:
            gust_update(gustb, sigmab, gust_decay, noise_b[p], gust_clip)
    if rec_every > 0:
        r = (n_periods + rec_every - 1) // rec_every
        if r < n_rec:
            if alive:
                rec_x_b[r] = xb
                if ctrl == 3:
                    rec_u_b[r] = np.nan
                else:
                    _control(ctrl, xb, t0b + (n_periods * substeps) * dt, edges, edge_f, ptr,
                             nbr, edg, sgn, agent_f, rho_v0b, gains, scratch, vdes, u,
                             counters)  # fmt: skip
                    saturate(u, u_max)
                    rec_u_b[r] = u
            else:
                rec_x_b[r] = np.nan
                rec_u_b[r] = np.nan
    return alive


@njit(cache=True)
def run_closed_loop(
    x, t0, n_periods, substeps, dt, mode, ctrl, edges, edge_f, ptr, nbr, edg, sgn, agent_f,
    rho_v0, gains, u_max, u_ext, par, gust, gust_sigma, gust_decay, gust_clip, noise, gravity,
    d_col2, d_con2, theta_max, rec_every, rec_x, rec_u, stats, min_mp, min_mq, min_mv, min_d2,
    max_d2, track_initial, track_velocity,
):  # fmt: skip
    """Advance B copies by ``n_periods`` control periods (in place).

    Parameters
    ----------
    x : (B, N, NX) state, advanced in place. t0 : (B,) start time of each copy [s].
    n_periods, substeps : control periods to run, physics steps per period (K).
    dt : physics step [s]. mode : CONTINUOUS or ZOH. ctrl : PPC, GRADIENT, ZERO or EXTERNAL.
    edges ... sgn : graph arrays (see ``Graph.csr``); agent_f, rho_v0 (B, N, 6): PPC
    velocity level; gains : gradient gains; u_max : (6,) actuator limits; u_ext :
    (n_periods, B, N, 6) actions for EXTERNAL (else any array).
    par : (B, N, NP); gust : (B, N, 6) held gust, advanced at the end of every period with
    ``noise[n]`` (n_periods, B, N, 6) when ``gust_decay >= 0`` (negative: gust off).
    d_col2, d_con2 : (M,) squared collision/connectivity distances; theta_max : [rad].
    rec_every : record the state and action every this many periods (0: never) into
    rec_x (R, B, N, NX) and rec_u (R, B, N, 6), R = n_periods // rec_every + 1 (last row:
    the final state). stats (B, N_STATS), min_mp/min_mq (B, M), min_mv (B, N) and the
    extreme squared edge lengths min_d2/max_d2 (B, M): updated at every physics step.
    track_initial : (B,) bool, also track each copy's state at t0 (an episode's first call).
    track_velocity : track PPC's velocity envelope too (``min_mv``).
    """
    nb = x.shape[0]
    work = make_work(x.shape[1], edges.shape[0], max_degree(ptr))
    for b in range(nb):
        # arrays broadcast over copies (an unused u_ext, noise or record) have one column
        bu = b if u_ext.shape[1] == nb else 0
        bn = b if noise.shape[1] == nb else 0
        br = b if rec_x.shape[1] == nb else 0
        advance_copy(
            work, x[b], t0[b], n_periods, substeps, dt, mode, ctrl, edges, edge_f, ptr, nbr, edg,
            sgn, agent_f, rho_v0[b], gains, u_max, u_ext[:, bu], par[b], gust[b], gust_sigma[b],
            gust_decay, gust_clip, noise[:, bn], gravity, d_col2, d_con2, theta_max, rec_every,
            rec_x[:, br], rec_u[:, br], stats[b], min_mp[b], min_mq[b], min_mv[b], min_d2[b],
            max_d2[b], track_initial[b], track_velocity,
        )  # fmt: skip


@njit(cache=True)
def desired_velocity_batch(x, t, edges, edge_f, ptr, nbr, edg, sgn):
    """PPC's ``v_des`` for a (R, N, NX) stack of states at times t (R,): (R, N, 6)."""
    r_count, n = x.shape[0], x.shape[1]
    m = edges.shape[0]
    scratch = np.zeros((n + m + 3 * max_degree(ptr), 6))
    out = np.zeros((r_count, n, 6))
    counters = np.zeros(3)
    for r in range(r_count):
        team_desired_velocity(
            x[r], t[r], edges, edge_f, ptr, nbr, edg, sgn, scratch, out[r], counters
        )
    return out


#: Batches at least this large run on every core (:func:`run_closed_loop_parallel`).
PARALLEL_MIN_BATCH = 16
#: Chunks of copies the multi-core kernel hands out (a few per thread on common machines).
PARALLEL_CHUNKS = 64


@njit(cache=True, parallel=True)
def run_closed_loop_parallel(
    x, t0, n_periods, substeps, dt, mode, ctrl, edges, edge_f, ptr, nbr, edg, sgn, agent_f,
    rho_v0, gains, u_max, u_ext, par, gust, gust_sigma, gust_decay, gust_clip, noise, gravity,
    d_col2, d_con2, theta_max, rec_every, rec_x, rec_u, stats, min_mp, min_mq, min_mv, min_d2,
    max_d2, track_initial, track_velocity,
):  # fmt: skip
    """:func:`run_closed_loop` with the copies spread over the cores (same results: each
    copy is advanced by the serial kernel on its own slice of every batched array)."""
    nb = x.shape[0]
    per_copy_u = u_ext.shape[1] == nb
    per_copy_noise = noise.shape[1] == nb
    per_copy_rec = rec_x.shape[0] > 0
    # chunks of copies: the serial kernel's work arrays are allocated once per chunk
    n_chunks = min(nb, PARALLEL_CHUNKS)
    for c in prange(n_chunks):
        lo = c * nb // n_chunks
        hi = (c + 1) * nb // n_chunks
        ue = u_ext[:, lo:hi] if per_copy_u else u_ext
        nz = noise[:, lo:hi] if per_copy_noise else noise
        rx = rec_x[:, lo:hi] if per_copy_rec else rec_x
        ru = rec_u[:, lo:hi] if per_copy_rec else rec_u
        run_closed_loop(
            x[lo:hi], t0[lo:hi], n_periods, substeps, dt, mode, ctrl, edges, edge_f, ptr, nbr,
            edg, sgn, agent_f, rho_v0[lo:hi], gains, u_max, ue, par[lo:hi], gust[lo:hi],
            gust_sigma[lo:hi], gust_decay, gust_clip, nz, gravity, d_col2, d_con2, theta_max,
            rec_every, rx, ru, stats[lo:hi], min_mp[lo:hi], min_mq[lo:hi], min_mv[lo:hi],
            min_d2[lo:hi], max_d2[lo:hi], track_initial[lo:hi], track_velocity,
        )  # fmt: skip


def closed_loop_kernel(batch: int):
    """The serial kernel for small batches, the multi-core one for large."""
    return run_closed_loop_parallel if batch >= PARALLEL_MIN_BATCH else run_closed_loop
