"""The decentralized prescribed performance protocol (paper Sec. 4.3), model-free.

A **per-agent local law**: agent ``i`` uses its own velocity ``v_i`` and body rates, its
own roll and pitch (for ``J_q^{-1}``), and for each initial neighbour ``j`` the
relative position ``p_i - p_j``, the edge's orientation error as seen from ``i`` and the
edge's design values (``d_k``, ``C_col``, ``C_con`` and the envelopes): its
:class:`~ppc_marl.core.records.LocalView`. No mass, inertia, disturbance or other
agent's velocity.

Step I (``eq:vel_i_des``, with the incidence signs and the factor 2 of ``eq:vel_des``)::

    pdot_des,i  = -sum_j 2 (r_p eps_p / rho_p)_k (p_i - p_j)
    omega_des,i = -J_q^{-1}(q_i) sum_j D_ik (r_q eps_q / rho_q)_k

with ``D_ik = +1`` when ``i`` is the edge's tail and ``-1`` at its head. The factor 2 of
``F_p`` (``eq:vel_des``) is kept, so ``e_dot = -P r rho^{-1} eps`` holds exactly.
Orientation errors are odd in ``xi``, so ``D_ik (r_q eps_q)(e_q) = (r_q eps_q)(D_ik e_q)``:
the law takes the error as seen from ``i``, ``D_ik e_q,k``.

Step II (``eq:u_i``)::

    e_v,i = v_i - v_des,i,  u_i = -gamma_i rho_v,i^{-1} r_v(xi_v) eps_v(xi_v)

with ``rho_v,i(0) = rho_v0_gain |e_v,i(0)| + rho_v0_offset`` (the paper's rule,
component-wise): the law's memory, set at the episode's first state.

At a bound the transforms are infinite: the law holds the normalized error
``BOUNDARY_HOLD`` inside its interval (finite, very large output) and counts the event,
so it never returns NaN or inf; the adaptive integrator rejects any step that needs it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..core.envelopes import clamp_open, eps_dist, eps_sym, r_dist, r_sym
from ..core.formation import edge_errors, gather_view
from ..core.jit import kernel
from ..core.kinematics import jq_inv_apply
from ..core.layout import Layout
from ..core.records import (
    L_C_COL,
    L_C_CON,
    L_E_P,
    L_E_Q,
    L_EULER,
    L_REL_P,
    L_RHO_P,
    L_RHO_Q,
    L_VEL,
)

__all__ = [
    "Params",
    "MEM_WIDTH",
    "pack",
    "desired_velocity",
    "init",
    "act",
    "margin",
    "desired_velocities",
]

#: rho_v(0) per component (v, omega).
MEM_WIDTH = 6


#: Columns of ``Params.agent`` (N, width): the velocity level's design per agent.
AGENT = Layout(
    ("gamma", 1), ("l_v", 1), ("rho_inf", 6)
)  # -, [1/s], (rho_v_inf x3, rho_omega_inf x3)
A_GAMMA, A_L_V, A_RHO_INF = AGENT.start("gamma", "l_v", "rho_inf")


class Params(NamedTuple):
    """PPC's velocity-level design (the edges' design is in the view).

    Parameters
    ----------
    agent : (N, AGENT.width) float array
        Per agent: ``gamma``, ``l_v`` [1/s] and the floors ``rho_v_inf`` (x3) [m/s] and
        ``rho_omega_inf`` (x3) [rad/s].
    rho_v0_gain, rho_v0_offset : float
        ``rho_v(0) = gain |e_v(0)| + offset`` (``eq:u_i``'s envelope start).
    """

    agent: np.ndarray  # (N, AGENT.width)
    rho_v0_gain: float
    rho_v0_offset: float


def pack(scenario, **options) -> Params:
    """PPC's parameters from the scenario (PPC takes no options).

    Parameters
    ----------
    scenario : Scenario
        Its velocity level (``gamma``, ``l_v``, ``rho_v_inf``, ``rho_omega_inf``,
        ``rho_v0_gain``, ``rho_v0_offset``).
    **options
        Must be empty.

    Returns
    -------
    Params
        The per-agent design.

    Raises
    ------
    TypeError
        If any option is given.
    """
    if options:
        raise TypeError(f"ppc takes no options, got {sorted(options)}")
    s = scenario
    a = np.empty((s.n_agents, AGENT.width))
    a[:, A_GAMMA] = s.gamma
    a[:, A_L_V] = s.l_v
    a[:, A_RHO_INF : A_RHO_INF + 3] = s.rho_v_inf[:, None]
    a[:, A_RHO_INF + 3 : A_RHO_INF + 6] = s.rho_omega_inf[:, None]
    return Params(a, float(s.rho_v0_gain), float(s.rho_v0_offset))


@kernel(internal=True)
def desired_velocity(ns, view):
    """Step I for one agent (``eq:vel_i_des``): ``(held_p, held_q, v_des (6 floats))``.

    ``v_des = (pdot_des [m/s], omega_des [rad/s], body frame)``; ``held_p`` and
    ``held_q`` count the normalized errors held at a bound.
    """
    ax = ay = az = 0.0
    b0 = b1 = b2 = 0.0
    held_p = 0
    held_q = 0
    sl = view.slots
    for s in range(ns):
        dx, dy, dz = sl[s, L_REL_P], sl[s, L_REL_P + 1], sl[s, L_REL_P + 2]
        ep, c_col, c_con, rho_p = sl[s, L_E_P], sl[s, L_C_COL], sl[s, L_C_CON], sl[s, L_RHO_P]
        xi, h = clamp_open(ep / rho_p, -c_col, c_con)
        held_p += h
        if math.isfinite(ep + dx + dy + dz):  # a non-finite relative state: no push
            g = 2.0 * r_dist(xi, c_col, c_con) * eps_dist(xi, c_col, c_con) / rho_p
            ax += g * dx
            ay += g * dy
            az += g * dz
        rho_q = sl[s, L_RHO_Q]
        for n in range(3):
            xq, hq = clamp_open(sl[s, L_E_Q + n] / rho_q, -1.0, 1.0)
            held_q += hq
            val = r_sym(xq) * eps_sym(xq) / rho_q
            if n == 0:
                b0 += val
            elif n == 1:
                b1 += val
            else:
                b2 += val
    phi, theta = view.own[L_EULER], view.own[L_EULER + 1]
    if not (math.isfinite(phi) and math.isfinite(theta)):
        phi = theta = 0.0
    w0, w1, w2 = jq_inv_apply(phi, theta, b0, b1, b2)
    return held_p, held_q, -ax, -ay, -az, -w0, -w1, -w2


@kernel(internal=True)
def init(ns, view, t, params, i, mem) -> None:
    """``rho_v(0) = gain |v(0) - v_des(0)| + offset`` per component (Sec. 5)."""
    _, _, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, view)
    vdes = (d0, d1, d2, d3, d4, d5)
    for c in range(6):
        mem[c] = params.rho_v0_gain * abs(view.own[L_VEL + c] - vdes[c]) + params.rho_v0_offset


@kernel(internal=True)
def act(ns, view, t, params, i, mem, u, held) -> None:
    """Steps I and II (``eq:vel_i_des``, ``eq:u_i``): ``u`` (6,) [N, N m]."""
    hp, hq, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, view)
    vdes = (d0, d1, d2, d3, d4, d5)
    hv = 0
    a = params.agent
    gamma = a[i, A_GAMMA]
    decay = math.exp(-a[i, A_L_V] * t)  # one rate per agent: rho_exp's factor, once
    for c in range(6):
        rho_inf = a[i, A_RHO_INF + c]
        rho_v = (mem[c] - rho_inf) * decay + rho_inf
        xi, h = clamp_open((view.own[L_VEL + c] - vdes[c]) / rho_v, -1.0, 1.0)
        hv += h
        u[c] = -gamma * r_sym(xi) * eps_sym(xi) / rho_v
    held[0] += hp
    held[1] += hq
    held[2] += hv


@kernel(internal=True)
def margin(ns, view, t, params, i, mem) -> float:
    """The velocity level's normalized margin ``min_c 1 - |e_v,c| / rho_v,c``."""
    _, _, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, view)
    vdes = (d0, d1, d2, d3, d4, d5)
    m = math.inf
    a = params.agent
    decay = math.exp(-a[i, A_L_V] * t)
    for c in range(6):
        rho_inf = a[i, A_RHO_INF + c]
        rho_v = (mem[c] - rho_inf) * decay + rho_inf
        mc = 1.0 - abs(view.own[L_VEL + c] - vdes[c]) / rho_v
        if not (mc == mc):  # a non-finite error is no margin at all
            return -math.inf
        m = min(m, mc)
    return m


@kernel
def desired_velocities(x, t, setup, w, out) -> None:
    """PPC's ``v_des`` (R, N, 6) for a stack of states ``x`` (R, N, NX) at times ``t`` (R,)."""
    for r in range(x.shape[0]):
        edge_errors(x[r], t[r], setup.topo, setup.design, w.euler, w.err)
        for i in range(x.shape[1]):
            ns = gather_view(x[r], i, setup.topo, setup.design, w.err, w.euler, w.local)
            _, _, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, w.local)
            out[r, i, 0], out[r, i, 1], out[r, i, 2] = d0, d1, d2
            out[r, i, 3], out[r, i, 4], out[r, i, 5] = d3, d4, d5
