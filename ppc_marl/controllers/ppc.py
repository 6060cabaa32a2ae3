"""The decentralized prescribed performance protocol (paper Sec. 4.3), model-free.

Written as a **per-agent local law**: agent ``i`` uses its own velocity ``v_i``, its own
roll and pitch (for ``J_q^{-1}``), and for each initial neighbour ``j`` the relative
position ``p_i - p_j``, the edge's orientation error as seen from ``i`` and the edge's
design parameters (``d_k``, ``C_col``, ``C_con`` and the envelope values). Nothing else:
no mass, inertia, disturbance or other agent's velocity.

Step I (``eq:vel_i_des``, with the incidence signs and the factor 2 of ``eq:vel_des``)::

    pdot_des,i  = -sum_j 2 (r_p eps_p / rho_p)_k (p_i - p_j)
    omega_des,i = -J_q^{-1}(q_i) sum_j D_ik (r_q eps_q / rho_q)_k

with ``D_ik = +1`` when ``i`` is the edge's tail and ``-1`` at its head. The factor 2 of
``F_p`` (``eq:vel_des``) is kept, so ``e_dot = -P r rho^{-1} eps`` holds exactly.
Orientation errors are odd in ``xi``, so ``D_ik (r_q eps_q)(e_q) = (r_q eps_q)(D_ik e_q)``:
the law takes the error as seen from ``i``, ``D_ik e_q,k``.

Step II (``eq:u_i``)::

    e_v,i = v_i - v_des,i,  u_i = -gamma_i rho_v,i^{-1} r_v(xi_v) eps_v(xi_v)

with ``rho_v,i(0) = rho_v0_gain |e_v,i(0)| + rho_v0_offset`` (the paper's rule, component-wise).

At a bound the transforms are infinite: the law holds the normalized error
``BOUNDARY_HOLD`` inside its interval (finite, very large output) and counts the event,
so it never returns NaN or inf.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..envelopes import clamp_open, eps_dist, eps_sym, r_dist, r_sym, rho_exp, rho_p_normalized
from ..kinematics import euler_from_quat, jq_inv, wrap_angle

__all__ = [
    "EF",
    "pack_edges",
    "pack_agents",
    "ppc_desired_velocity",
    "ppc_velocity_law",
    "team_errors",
    "team_desired_velocity",
    "ppc_team",
    "saturate",
    "make_scratch",
    "rho_v0_rule",
    "rho_v0_agent",
]

# edge parameter columns
EF = 11  # d^2, C_col, C_con, rho_p_inf, l_p, rho_q0, rho_q_inf, l_q, q_des (3)


def pack_edges(scenario) -> np.ndarray:
    """Per-edge design parameters, shape (M, EF), float64 (see ``EF``)."""
    s = scenario
    out = np.empty((s.n_edges, EF))
    out[:, 0] = s.d_des**2
    out[:, 1] = s.c_col
    out[:, 2] = s.c_con
    out[:, 3] = s.rho_p_inf
    out[:, 4] = s.l_p
    out[:, 5] = s.rho_q0
    out[:, 6] = s.rho_q_inf
    out[:, 7] = s.l_q
    out[:, 8:11] = s.q_des
    return out


def pack_agents(scenario) -> np.ndarray:
    """Per-agent velocity-level parameters ``gamma, l_v, rho_inf (6)``, shape (N, 8).

    ``rho_inf`` is ``rho_v_inf`` for the three linear and ``rho_omega_inf`` for the three
    angular components.
    """
    s = scenario
    out = np.empty((s.n_agents, 8))
    out[:, 0] = s.gamma
    out[:, 1] = s.l_v
    out[:, 2:5] = s.rho_v_inf[:, None]
    out[:, 5:8] = s.rho_omega_inf[:, None]
    return out


@njit(cache=True)
def ppc_desired_velocity(
    n_slots: int,
    rel_p: np.ndarray,
    eq_seen: np.ndarray,
    e_p: np.ndarray,
    c_col: np.ndarray,
    c_con: np.ndarray,
    rho_p: np.ndarray,
    rho_q: np.ndarray,
    phi: float,
    theta: float,
    vdes: np.ndarray,
) -> tuple[int, int]:
    """Step I for one agent: the desired velocity ``v_des,i`` (``eq:vel_i_des``).

    Parameters
    ----------
    n_slots : number of valid neighbour slots (the first ``n_slots`` rows are used)
    rel_p : (K, 3) ``p_i - p_j`` [m]
    eq_seen : (K, 3) ``D_ik e_q,k`` [rad], wrapped
    e_p : (K,) ``|p_i - p_j|^2 - d_k^2`` [m^2] (given, so that a caller holding it, e.g.
    from an observation, needs no square root); c_col, c_con : (K,) [m^2]
    rho_p : (K,) normalized distance envelopes; rho_q : (K,) [rad]
    phi, theta : the agent's roll and pitch [rad]
    vdes : (6,) written: ``(pdot_des [m/s], omega_des [rad/s], body frame)``

    Returns
    -------
    (held_p, held_q) : how many normalized errors had to be held at their bound.
    """
    ax = ay = az = 0.0
    b0 = b1 = b2 = 0.0
    held_p = 0
    held_q = 0
    for s in range(n_slots):
        dx, dy, dz = rel_p[s, 0], rel_p[s, 1], rel_p[s, 2]
        ep = e_p[s]
        xi, h = clamp_open(ep / rho_p[s], -c_col[s], c_con[s])
        held_p += h
        if math.isfinite(ep + dx + dy + dz):  # a non-finite relative state: no push
            g = 2.0 * r_dist(xi, c_col[s], c_con[s]) * eps_dist(xi, c_col[s], c_con[s]) / rho_p[s]
            ax += g * dx
            ay += g * dy
            az += g * dz
        for n in range(3):
            xq, hq = clamp_open(eq_seen[s, n] / rho_q[s], -1.0, 1.0)
            held_q += hq
            val = r_sym(xq) * eps_sym(xq) / rho_q[s]
            if n == 0:
                b0 += val
            elif n == 1:
                b1 += val
            else:
                b2 += val
    if not (math.isfinite(phi) and math.isfinite(theta)):
        phi = theta = 0.0
    ji = jq_inv(phi, theta)
    vdes[0] = -ax
    vdes[1] = -ay
    vdes[2] = -az
    for r in range(3):
        vdes[3 + r] = -(ji[r, 0] * b0 + ji[r, 1] * b1 + ji[r, 2] * b2)
    return held_p, held_q


@njit(cache=True)
def ppc_velocity_law(
    v: np.ndarray, vdes: np.ndarray, rho_v: np.ndarray, gamma: float, u: np.ndarray
) -> int:
    """Step II for one agent (``eq:u_i``): ``u = -gamma rho_v^{-1} r_v eps_v``.

    v, vdes, rho_v : (6,); u : (6,) written [N, N m]. Returns how many errors were held.
    """
    held = 0
    for m in range(6):
        xi, h = clamp_open((v[m] - vdes[m]) / rho_v[m], -1.0, 1.0)
        held += h
        u[m] = -gamma * r_sym(xi) * eps_sym(xi) / rho_v[m]
    return held


@njit(cache=True)
def team_errors(
    x: np.ndarray,
    edges: np.ndarray,
    edge_f: np.ndarray,
    euler: np.ndarray,
    e_p: np.ndarray,
    e_q: np.ndarray,
) -> None:
    """Edge errors of one team: ``e_p`` (M,) [m^2] and wrapped ``e_q`` (M, 3) [rad].

    ``euler`` (N, 3) is written with every agent's ZYX angles.
    """
    for i in range(x.shape[0]):
        euler[i, 0], euler[i, 1], euler[i, 2] = euler_from_quat(x[i, 3], x[i, 4], x[i, 5], x[i, 6])
    for k in range(edges.shape[0]):
        a, b = edges[k, 0], edges[k, 1]
        d = 0.0
        for c in range(3):
            dd = x[a, c] - x[b, c]
            d += dd * dd
        e_p[k] = d - edge_f[k, 0]
        for n in range(3):
            e_q[k, n] = wrap_angle(euler[a, n] - euler[b, n] - edge_f[k, 8 + n])


@njit(cache=True)
def gather_neighbours(x, i, ptr, nbr, edg, sgn, e_q, rel_p, eq_seen) -> int:
    """Agent ``i``'s local view of its slots: ``rel_p[s] = p_i - p_j`` and
    ``eq_seen[s] = D_ik e_q,k``, in incident-edge order; returns the slot count."""
    ns = ptr[i + 1] - ptr[i]
    for s in range(ns):
        idx = ptr[i] + s
        j = nbr[idx]
        k = edg[idx]
        for c in range(3):
            rel_p[s, c] = x[i, c] - x[j, c]
            eq_seen[s, c] = sgn[idx] * e_q[k, c]
    return ns


@njit(cache=True)
def team_desired_velocity(
    x: np.ndarray,
    t: float,
    edges: np.ndarray,
    edge_f: np.ndarray,
    ptr: np.ndarray,
    nbr: np.ndarray,
    edg: np.ndarray,
    sgn: np.ndarray,
    scratch: np.ndarray,
    vdes: np.ndarray,
    counters: np.ndarray,
) -> None:
    """Step I for every agent of one team, each from its local data only.

    scratch : work array from :func:`make_scratch` (Kmax = the largest degree).
    vdes : (N, 6) written. counters[0:2] += held distance / orientation errors.
    """
    n = x.shape[0]
    m = edges.shape[0]
    euler = scratch[0:n, 0:3]
    e_q = scratch[n : n + m, 0:3]
    e_p = scratch[n : n + m, 3]
    rho_p = scratch[n : n + m, 4]
    rho_q = scratch[n : n + m, 5]
    team_errors(x, edges, edge_f, euler, e_p, e_q)
    for k in range(m):
        rho_p[k] = rho_p_normalized(t, edge_f[k, 3], edge_f[k, 1], edge_f[k, 2], edge_f[k, 4])
        rho_q[k] = rho_exp(t, edge_f[k, 5], edge_f[k, 6], edge_f[k, 7])
    kmax = (scratch.shape[0] - n - m) // 3
    base = n + m
    rel_p = scratch[base : base + kmax, 0:3]
    eq_seen = scratch[base + kmax : base + 2 * kmax, 0:3]
    loc = scratch[base + 2 * kmax : base + 3 * kmax, :]
    for i in range(n):
        ns = gather_neighbours(x, i, ptr, nbr, edg, sgn, e_q, rel_p, eq_seen)
        for s in range(ns):
            k = edg[ptr[i] + s]
            loc[s, 0] = e_p[k]
            loc[s, 1] = edge_f[k, 1]
            loc[s, 2] = edge_f[k, 2]
            loc[s, 3] = rho_p[k]
            loc[s, 4] = rho_q[k]
        hp, hq = ppc_desired_velocity(
            ns,
            rel_p,
            eq_seen,
            loc[:, 0],
            loc[:, 1],
            loc[:, 2],
            loc[:, 3],
            loc[:, 4],
            euler[i, 0],
            euler[i, 1],
            vdes[i],
        )
        counters[0] += hp
        counters[1] += hq


def make_scratch(n: int, m: int, kmax: int) -> np.ndarray:
    """Work array for :func:`team_desired_velocity`, shape (N + M + 3 Kmax, 6)."""
    return np.zeros((n + m + 3 * max(kmax, 1), 6))


@njit(cache=True)
def saturate(u: np.ndarray, u_max: np.ndarray) -> int:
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


@njit(cache=True)
def ppc_team(
    x: np.ndarray,
    t: float,
    edges: np.ndarray,
    edge_f: np.ndarray,
    ptr: np.ndarray,
    nbr: np.ndarray,
    edg: np.ndarray,
    sgn: np.ndarray,
    agent_f: np.ndarray,
    rho_v0: np.ndarray,
    scratch: np.ndarray,
    vdes: np.ndarray,
    u: np.ndarray,
    counters: np.ndarray,
) -> None:
    """The PPC protocol for one team: ``u`` (N, 6) from the state ``x`` (N, NX) at ``t``.

    agent_f : (N, 8) from :func:`pack_agents`; rho_v0 : (N, 6) from :func:`rho_v0_rule`.
    counters[0:3] += held distance / orientation / velocity errors (no saturation here).
    """
    team_desired_velocity(x, t, edges, edge_f, ptr, nbr, edg, sgn, scratch, vdes, counters)
    v = np.empty(6)
    rho_v = np.empty(6)
    for i in range(x.shape[0]):
        for c in range(3):
            v[c] = x[i, 7 + c]
            v[3 + c] = x[i, 10 + c]
        for c in range(6):
            rho_v[c] = rho_exp(t, rho_v0[i, c], agent_f[i, 2 + c], agent_f[i, 1])
        counters[2] += ppc_velocity_law(v, vdes[i], rho_v, agent_f[i, 0], u[i])


@njit(cache=True)
def rho_v0_agent(v: np.ndarray, vdes: np.ndarray, gain: float, offset: float,
                 out: np.ndarray) -> None:  # fmt: skip
    """The paper's ``rho_v(0) = gain |v(0) - v_des(0)| + offset`` (Sec. 5), component-wise,
    for one agent: v, vdes, out (6,)."""
    for c in range(6):
        out[c] = gain * abs(v[c] - vdes[c]) + offset


@njit(cache=True)
def rho_v0_rule(x0: np.ndarray, vdes0: np.ndarray, gain: float, offset: float) -> np.ndarray:
    """:func:`rho_v0_agent` for every agent of B copies: x0 (B, N, NX), vdes0 (B, N, 6)."""
    out = np.empty(vdes0.shape)
    for b in range(x0.shape[0]):
        for i in range(x0.shape[1]):
            rho_v0_agent(x0[b, i, 7:13], vdes0[b, i], gain, offset, out[b, i])
    return out
