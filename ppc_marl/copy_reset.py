"""Compiled episode starts for chosen copies of a batched team, each from its own stream.

A copy's start draws, from its :mod:`ppc_marl.rng` stream and in the order of
``TeamSimulator.reset``, the initial formation (unless the scenario gives it), the team
parameters and the initial gust; then sets PPC's ``rho_v(0)`` (the paper's rule) and
fresh bookkeeping. Arguments travel as three tuples built once per simulator:

* ``spec``: the scenario's sampling description (see :func:`reset_spec`);
* ``graph``: ``(edges, edge_f, ptr, nbr, edg, sgn)``;
* ``state``: the simulator's per-copy arrays ``(x, par, gust_sigma, gust, init, rho_v0,
  stats, min_mp, min_mq, min_mv, min_d2, max_d2, periods, tracked)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .closed_loop import STAT_T_COLL, STAT_T_CONN, STAT_T_VIOL, max_degree
from .controllers.ppc import rho_v0_agent, team_desired_velocity
from .sampling import reset_copy

__all__ = ["reset_spec", "start_copy", "start_copies"]


def reset_spec(scn, gust_on: bool) -> tuple:
    """The sampling description of scenario ``scn`` that :func:`start_copy` reads."""
    ptr, nbr, edge, sign = scn.graph.csr
    ranges = np.array([scn.mass, scn.inertia, scn.sinusoid_amplitude, scn.sinusoid_frequency,
                       scn.sinusoid_a1, scn.sinusoid_a2, scn.bias, scn.gust_sigma],
                      dtype=float)  # fmt: skip
    init = np.zeros((scn.n_agents, 12))
    if not scn.is_sampled:
        st = scn.explicit_initial_state()
        init = np.concatenate([st.p, st.q, st.v, st.omega], axis=1).astype(float)
    if scn.is_sampled:
        lo, hi = scn.distance_range
        draw = (scn.clearance, lo, hi, scn.attitude_range, scn.attitude_spread, scn.speed_range,
                scn.angular_speed_range)  # fmt: skip
    else:  # the formation is given: the sampling fields are unset and unused
        draw = (0.0,) * 7
    clearance, lo, hi, att_range, spread, speed, ang_speed = (float(v) for v in draw)
    return (
        not scn.is_sampled, np.ascontiguousarray(init), ptr, nbr, edge, sign,
        np.asarray(scn.radius, dtype=float), clearance, lo, hi,
        np.ascontiguousarray(scn.q_des, dtype=float), att_range, spread,
        math.pi / 2 - scn.singularity_margin, speed, ang_speed, ranges, bool(gust_on),
        float(scn.gust_clip),
    )  # fmt: skip


@njit(cache=True)
def start_copy(b, st, spec, graph, state, rho_v0_gain, rho_v0_offset, scratch, vdes,
               counters) -> bool:  # fmt: skip
    """Start a new episode in copy ``b`` drawing from stream ``st``; False when no valid
    formation was found (the copy's arrays are then partly written)."""
    x, par, sigma, gust, init, rho_v0, stats, min_mp, min_mq, min_mv, min_d2, max_d2 = state[:12]
    periods, tracked = state[12], state[13]
    ok = reset_copy(st, *spec, x[b], par[b], sigma[b], gust[b], init[b])
    if not ok:
        return False
    edges, edge_f, ptr, nbr, edg, sgn = graph
    team_desired_velocity(x[b], 0.0, edges, edge_f, ptr, nbr, edg, sgn, scratch, vdes, counters)
    for i in range(x.shape[1]):
        rho_v0_agent(x[b, i, 7:13], vdes[i], rho_v0_gain, rho_v0_offset, rho_v0[b, i])
    stats[b, :] = 0.0
    stats[b, STAT_T_VIOL] = np.inf
    stats[b, STAT_T_COLL] = np.inf
    stats[b, STAT_T_CONN] = np.inf
    min_mp[b, :] = np.inf
    min_mq[b, :] = np.inf
    min_mv[b, :] = np.inf
    min_d2[b, :] = np.inf
    max_d2[b, :] = -np.inf
    periods[b] = 0
    tracked[b] = False
    return True


@njit(cache=True)
def start_copies(copies, streams, spec, graph, state, rho_v0_gain, rho_v0_offset, failed):
    """:func:`start_copy` for every copy in ``copies`` (K,), copy ``b`` from ``streams[b]``;
    ``failed`` (K,) is set where no formation was found. Serial: a few microseconds per
    copy, and a parallel kernel would add seconds to the first compile."""
    n = state[0].shape[1]
    m = graph[0].shape[0]
    scratch = np.zeros((n + m + 3 * max_degree(graph[2]), 6))
    vdes = np.zeros((n, 6))
    counters = np.zeros(3)
    for k in range(copies.shape[0]):
        b = copies[k]
        failed[k] = not start_copy(b, streams[b], spec, graph, state, rho_v0_gain,
                                   rho_v0_offset, scratch, vdes, counters)  # fmt: skip
