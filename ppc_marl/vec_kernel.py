"""The compiled step of :class:`~ppc_marl.batch_env.FormationBatchEnv`, all copies at once.

Per copy, in parallel over chunks of copies and with no Python work per copy: clip and
scale the actions, draw the period's gust noise from the copy's own stream, run the
control period (``closed_loop.advance_copy``, ZOH with the actions held), score it
(``task._score``), decide the episode's end, observe, and on ``autoreset`` keep the
terminal observation and start the copy's next episode (``copy_reset.start_copy``).
The semantics are the single ``FormationParallelEnv``'s, step for step (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .actions import clip_and_scale
from .closed_loop import (
    EXTERNAL,
    STAT_DIVERGED,
    STAT_SING_STEPS,
    ZOH,
    advance_copy,
    make_work,
    max_degree,
)
from .controllers.ppc import team_errors
from .copy_reset import start_copy
from .observation import observe_copy, observe_team
from .rng import standard_normal
from .task import _score, end_reason

__all__ = ["vec_step", "step_copies"]

#: Chunks of copies handed to the threads.
CHUNKS = 64


@njit(cache=True)
def step_copies(
    lo, hi,
    actions, frozen, low, high, scale, limit, sim, spec, graph, streams, dyn, task, obs_args,
    max_cycles, autoreset, obs, term_obs, rewards, terms, costs, flags, reason, truncated,
    done, u_out, saturated, e_p, e_q, margins, failed,
):  # fmt: skip
    """One control period of copies ``lo .. hi - 1`` (serial); see :func:`vec_step`.

    actions (B, N, 6) raw; frozen (B,) copies that only observe; low/high/scale/limit (6,)
    action box, its scale [N, N m] and the normalization of the effort term. ``sim``:
    ``copy_reset``'s state tuple; ``dyn = (substeps, dt, agent_f, gains, u_max,
    gust_decay, gust_clip, gravity, d_col2, d_con2, theta_max, rho_v0_gain,
    rho_v0_offset)``; ``task = (rho_p_inf, rho_q_inf, ptr, edg, weights, team_reward,
    term_on)``; ``obs_args = (n_slots, observe_position)``. Outputs: obs and term_obs
    (B, N, size), rewards/costs (B, N), terms (B, 6, N), flags (B, M, 3), reason (B,)
    codes of ``task.REASON_CODES``, truncated/done (B,), u_out (B, N, 6) [N, N m], saturated (B, N),
    e_p (B, M), e_q (B, M, 3), margins (B, M), failed (B,) (no new formation found).
    """
    x, par, sigma, gust, _init, rho_v0, stats, min_mp, min_mq, min_mv, min_d2, max_d2 = sim[:12]
    periods, tracked = sim[12], sim[13]
    edges, edge_f, ptr, nbr, edg, sgn = graph
    substeps, dt, agent_f, gains, u_max, gust_decay, gust_clip, gravity = dyn[:8]
    d_col2, d_con2, theta_max, rho_v0_gain, rho_v0_offset = dyn[8:]
    rho_p_inf, rho_q_inf, tptr, tedg, weights, team_reward, term_on = task
    n_slots, observe_position = obs_args
    n = x.shape[1]
    m = edges.shape[0]
    kmax = max_degree(ptr)
    period = substeps * dt  # as TeamSimulator.t
    work = make_work(n, m, kmax)
    scratch, vdes, counters, euler = work[0], work[1], work[12], work[5]
    u_ext = np.zeros((1, n, 6))
    noise = np.zeros((1, n, 6))
    clipped = np.zeros((n, 6))
    viol = np.zeros(n)
    rho = np.zeros((m, 2))
    no_rec = np.zeros((0, n, 13))
    no_rec_u = np.zeros((0, n, 6))
    for b in range(lo, hi):
        reason[b] = 0
        truncated[b] = False
        done[b] = False
        failed[b] = False
        if frozen[b]:
            rewards[b] = 0.0
            terms[b] = 0.0
            costs[b] = 0.0
            flags[b] = 0.0
            u_out[b] = 0.0
            saturated[b] = False
            margins[b] = np.inf
            observe_copy(x[b], periods[b] * period, edges, edge_f, ptr, nbr, edg, sgn, n_slots,
                         observe_position, euler, e_p[b], e_q[b], rho, obs[b])  # fmt: skip
            continue
        clip_and_scale(actions[b], low, high, scale, limit, clipped, u_ext[0], saturated[b])
        u_out[b] = u_ext[0]
        min_mp[b] = np.inf
        min_mq[b] = np.inf
        min_d2[b] = np.inf
        max_d2[b] = -np.inf
        sing_before = stats[b, STAT_SING_STEPS]
        if gust_decay >= 0.0:
            for i in range(n):
                for c in range(6):
                    noise[0, i, c] = standard_normal(streams[b])
        advance_copy(
            work, x[b], periods[b] * period, 1, substeps, dt, ZOH, EXTERNAL, edges,
            edge_f, ptr, nbr, edg, sgn, agent_f, rho_v0[b], gains, u_max, u_ext, par[b],
            gust[b], sigma[b], gust_decay, gust_clip, noise, gravity, d_col2, d_con2,
            theta_max, 0, no_rec, no_rec_u, stats[b], min_mp[b], min_mq[b], min_mv[b],
            min_d2[b], max_d2[b], not tracked[b], False,
        )  # fmt: skip
        tracked[b] = True
        periods[b] += 1
        diverged = stats[b, STAT_DIVERGED] > 0
        singular = stats[b, STAT_SING_STEPS] > sing_before
        if diverged:
            team_errors(x[b], edges, edge_f, euler, e_p[b], e_q[b])
        else:  # the last physics step's bookkeeping computed them at this state
            e_p[b] = work[3]
            e_q[b] = work[4]
        _score(e_p[b], e_q[b], clipped, min_mp[b], min_mq[b], min_d2[b], max_d2[b], d_col2,
               d_con2, rho_p_inf, rho_q_inf, tptr, tedg, weights, team_reward, terms[b],
               costs[b], flags[b], viol)  # fmt: skip
        for i in range(n):
            r = 0.0
            for t in range(6):
                r += terms[b, t, i]
            rewards[b, i] = r
        for k in range(m):
            margins[b, k] = min(min_mp[b, k], min_mq[b, k])
        code = end_reason(diverged, flags[b], singular, term_on)
        reason[b] = code
        truncated[b] = code == 0 and periods[b] >= max_cycles
        done[b] = code > 0 or truncated[b]
        if diverged:
            obs[b] = 0.0
        else:
            observe_team(x[b], periods[b] * period, edge_f, ptr, nbr, edg, sgn,
                         n_slots, observe_position, euler, e_p[b], e_q[b], rho,
                         obs[b])  # fmt: skip
        if done[b]:
            term_obs[b] = obs[b]
        if done[b] and autoreset:
            if not start_copy(b, streams[b], spec, graph, sim, rho_v0_gain, rho_v0_offset,
                              scratch, vdes, counters):  # fmt: skip
                failed[b] = True
                continue
            observe_copy(x[b], 0.0, edges, edge_f, ptr, nbr, edg, sgn, n_slots, observe_position,
                         euler, work[3], work[4], rho, obs[b])  # fmt: skip


@njit(cache=True, parallel=True)
def vec_step(
    actions, frozen, low, high, scale, limit, sim, spec, graph, streams, dyn, task, obs_args,
    max_cycles, autoreset, obs, term_obs, rewards, terms, costs, flags, reason, truncated,
    done, u_out, saturated, e_p, e_q, margins, failed,
):  # fmt: skip
    """One control period of every copy, chunks of copies in parallel (each chunk by
    :func:`step_copies`; the parallel body is only that call, which keeps the parallel
    compile short). Arguments as :func:`step_copies`."""
    nb = actions.shape[0]
    n_chunks = min(nb, CHUNKS)
    for ch in prange(n_chunks):
        step_copies(ch * nb // n_chunks, (ch + 1) * nb // n_chunks, actions, frozen, low, high,
                    scale, limit, sim, spec, graph, streams, dyn, task, obs_args, max_cycles,
                    autoreset, obs, term_obs, rewards, terms, costs, flags, reason, truncated,
                    done, u_out, saturated, e_p, e_q, margins, failed)  # fmt: skip
