"""The classic analytic baseline: second-order distance gradient with damping plus
orientation consensus (Krick, Broucke & Francis 2009; Dimarogonas & Johansson 2009 for
trees). It has no performance guarantee: no envelope, no collision or connectivity bound.

Per agent ``i``, from the same local data as PPC::

    f_i   = -k_p sum_j e_p,k (p_i - p_j) - k_v v_i + m_hat g e_z
    tau_i = -k_q J_q^{-1}(q_i) sum_j D_ik e_q,k - k_w omega_i

``m_hat`` is a *nominal* mass (the middle of the scenario's mass range) used for gravity
feed-forward: the one piece of model knowledge this baseline has and PPC does not.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..kinematics import jq_inv
from .ppc import gather_neighbours, team_errors

__all__ = ["GRADIENT_DEFAULTS", "pack_gains", "gradient_agent_law", "gradient_team"]

#: Default gains ``k_p`` [N/m^3], ``k_v`` [N s/m], ``k_q`` [N m/rad], ``k_w`` [N m s/rad],
#: hand-tuned on ``default`` at its 20 ms period (10 seeds: final distance errors about
#: 0.04 m, no saturation); a stiff ``k_p`` is what holds the formation against the
#: mass-dependent part of gravity the nominal feed-forward misses.
GRADIENT_DEFAULTS = {"k_p": 10.0, "k_v": 8.0, "k_q": 10.0, "k_w": 4.0}


def pack_gains(scenario, **gains) -> np.ndarray:
    """``[k_p, k_v, k_q, k_w, m_hat g]``; unknown gain names raise ``TypeError``."""
    unknown = sorted(set(gains) - set(GRADIENT_DEFAULTS))
    if unknown:
        raise TypeError(f"unknown gradient gain(s) {unknown}; valid: {sorted(GRADIENT_DEFAULTS)}")
    g = {**GRADIENT_DEFAULTS, **gains}
    for k, val in g.items():
        if not float(val) >= 0:
            raise ValueError(f"gradient gain {k} must be >= 0, got {val}")
    m_hat = 0.5 * (scenario.mass[0] + scenario.mass[1])
    return np.array([g["k_p"], g["k_v"], g["k_q"], g["k_w"], m_hat * scenario.gravity])


@njit(cache=True)
def gradient_agent_law(
    n_slots: int,
    rel_p: np.ndarray,
    eq_seen: np.ndarray,
    d2: np.ndarray,
    v: np.ndarray,
    phi: float,
    theta: float,
    gains: np.ndarray,
    u: np.ndarray,
) -> None:
    """One agent's gradient law. rel_p, eq_seen : (K, 3); d2 : (K,); v : (6,); u : (6,)."""
    kp, kv, kq, kw, mg = gains[0], gains[1], gains[2], gains[3], gains[4]
    a = np.zeros(3)
    b = np.zeros(3)
    for s in range(n_slots):
        ep = rel_p[s, 0] ** 2 + rel_p[s, 1] ** 2 + rel_p[s, 2] ** 2 - d2[s]
        for c in range(3):
            a[c] += ep * rel_p[s, c]
            b[c] += eq_seen[s, c]
    ji = jq_inv(phi, theta)
    for c in range(3):
        u[c] = -kp * a[c] - kv * v[c]
        u[3 + c] = -kq * (ji[c, 0] * b[0] + ji[c, 1] * b[1] + ji[c, 2] * b[2]) - kw * v[3 + c]
    u[2] += mg


@njit(cache=True)
def gradient_team(
    x: np.ndarray,
    edges: np.ndarray,
    edge_f: np.ndarray,
    ptr: np.ndarray,
    nbr: np.ndarray,
    edg: np.ndarray,
    sgn: np.ndarray,
    gains: np.ndarray,
    scratch: np.ndarray,
    u: np.ndarray,
) -> None:
    """The gradient law for one team: ``u`` (N, 6) from ``x`` (N, NX)."""
    n = x.shape[0]
    m = edges.shape[0]
    euler = scratch[0:n, 0:3]
    e_q = scratch[n : n + m, 0:3]
    e_p = scratch[n : n + m, 3]
    team_errors(x, edges, edge_f, euler, e_p, e_q)
    kmax = (scratch.shape[0] - n - m) // 3
    base = n + m
    rel_p = scratch[base : base + kmax, 0:3]
    eq_seen = scratch[base + kmax : base + 2 * kmax, 0:3]
    d2 = scratch[base + 2 * kmax : base + 3 * kmax, 0]
    v = np.empty(6)
    for i in range(n):
        ns = gather_neighbours(x, i, ptr, nbr, edg, sgn, e_q, rel_p, eq_seen)
        for s in range(ns):
            d2[s] = edge_f[edg[ptr[i] + s], 0]
        for c in range(3):
            v[c] = x[i, 7 + c]
            v[3 + c] = x[i, 10 + c]
        gradient_agent_law(ns, rel_p, eq_seen, d2, v, euler[i, 0], euler[i, 1], gains, u[i])
