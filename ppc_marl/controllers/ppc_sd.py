"""PPC designed for zero-order hold (``ppc_sd``).

The paper's cascade with gains bounded by what one held control period can deliver, and
a one-period certificate on the velocity level.

The same local view as :mod:`.ppc` (no mass, inertia, disturbance or neighbour
velocity); the design constants it adds are the scenario's *stated bounds*: the control
period ``T``, the mass and inertia ranges, gravity, the actuator limits and the drift
bounds of :mod:`ppc_marl.controllers.sampled_bound` (what the disturbance and the moving
reference can do to a velocity error within one period).

Step I (``eq:vel_i_des`` with a bounded secant gain). Per edge, PPC's coefficient
``g = 2 r_p eps_p / rho_p`` (distance) and ``h = r_q eps_q / rho_q`` (orientation) act
as ``pdot_des,i = -sum_j g (p_i - p_j)``, ``omega_des,i = -J_q^{-1} sum_j D_ik h``.
With ``v = v_des`` an edge closes at the secant rate ``4 |p_i - p_j|^2 g / e_p``
(``2 h / e_q``). A held velocity follows a rate of at most about ``1 / T``, and an edge's
rate adds the terms of every edge at both of its ends (at most ``deg_max + 1`` of them
act on it through one agent's velocity), so the secant rate is capped at
``kappa_edge / (T (deg_max + 1))``, rising linearly to ``kappa_boundary / (T (deg_max +
1))`` as the edge's normalized margin falls below ``boundary_margin``. Where PPC's own
coefficient is smaller (far from the steady state with a short period) it acts as in PPC.
The ratio ``kappa_boundary / kappa_edge = 4`` lets an edge near its bound outweigh its
neighbours' terms at a hub: with 2 (``kappa_edge = 0.5``) the roll error of a hub-hub edge
on a 1024-agent tree sat in the tree's slow modes and left its envelope in 1 of 200
episodes, and shielded MAPPO left one in 9 of 100 on ``random_n100``; with 4, none of
either (``docs/theory/sampled_data.md``).

Step II (``eq:u_i`` with a bounded secant gain and integral action). With
``e_v = v - v_des`` and PPC's funnel ``rho_v`` (the same memory ``rho_v(0)``), PPC's
``u = -gamma r_v eps_v / rho_v`` has the secant gain ``k = |u / e_v|``; a held force
overshoots once ``k T / m > 1``, so ``k <= kappa_v m_min / T`` (``I_min`` for torques):
for every mass in the stated range the sampled velocity loop contracts by ``1 - k T / m``
in ``[0, 1 - m_min / m_max]`` per period. The unknown weight and the constant part of the
disturbance are taken by integral action, ``F <- F + beta k e_v`` once per period
(model-free: the sampled PI loop is stable for every ``k T / m`` in ``(0, 1]`` and
``beta`` in ``(0, 1)``, Jury's test), starting from the nominal weight ``m_mid g``; it
does not integrate while the force it asks for is at the actuator's limit (anti-windup:
at a 10 ms period a wound-up integral drove a saturated limit cycle that tore a link),
and the force is clipped to the stated limits.

What it keeps: on ``default`` every envelope at 80 ms with disturbances up to 8x, and a
smaller final error than PPC at 20 ms (``docs/theory/sampled_data.md`` has the
figures); its guarantee at a given period is :func:`ppc_marl.sampling_bound`'s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..core.envelopes import clamp_open, eps_dist, eps_sym, r_dist, r_sym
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
from . import ppc

__all__ = ["Params", "MEM_WIDTH", "DEFAULTS", "pack", "init", "act", "margin"]

#: Memory per agent: ``rho_v(0)`` per component (as PPC), the integral action's force
#: estimate per component [N, N m], and the time of its last update [s].
MEM = Layout(("rho_v0", 6), ("integral", 6), ("t_last", 1))
M_RHO0, M_INT, M_T = MEM.start(*MEM.names)
MEM_WIDTH = MEM.width

#: Design options and their defaults, each in (0, 1]: the outer loop's share of one
#: period well inside the envelopes (``kappa_edge``) and on their bounds
#: (``kappa_boundary``), the normalized margin under which it rises from one to the other
#: (``boundary_margin``), the velocity loop's share (``kappa_v``), the integral action's
#: share of the velocity gain per period (``beta``, below 1).
DEFAULTS = {
    "kappa_edge": 0.25,
    "kappa_boundary": 1.0,
    "boundary_margin": 0.5,
    "kappa_v": 1.0,
    "beta": 0.2,
}

#: Columns of ``Params.agent`` (N, width), per agent.
AGENT = Layout(
    ("gamma", 1),  # PPC's velocity gain [-]
    ("l_v", 1),  # velocity funnel rate [1/s]
    ("rho_inf", 6),  # rho_v_inf x3 [m/s], rho_omega_inf x3 [rad/s]
    ("gain_max", 6),  # secant gain caps kappa_v m_min / T x3 [N s/m], kappa_v I_min / T x3
    ("u_max", 6),  # actuator limits force_max x3 [N], torque_max x3 [N m]
)
A_GAMMA, A_L_V, A_RHO_INF, A_GAIN, A_UMAX = AGENT.start(*AGENT.names)


class Params(NamedTuple):
    """``ppc_sd``'s compiled design (the edges' design is in the view).

    Parameters
    ----------
    agent : (N, AGENT.width) float array
        Per agent: ``gamma``, ``l_v`` [1/s], the floors ``rho_v_inf`` (x3) [m/s] and
        ``rho_omega_inf`` (x3) [rad/s], the secant gain caps ``kappa_v m_min / T`` (x3)
        [N s/m] and ``kappa_v I_min / T`` (x3) [N m s/rad], and the actuator limits
        ``force_max`` (x3) [N] and ``torque_max`` (x3) [N m].
    rho_v0_gain, rho_v0_offset : float
        ``rho_v(0) = gain |e_v(0)| + offset`` (PPC's envelope start).
    period : float
        The control period ``T`` [s].
    edge_rate_max : float
        The secant rate cap of an edge well inside its envelope,
        ``kappa_edge / (T (deg_max + 1))`` [1/s].
    edge_rate_boundary : float
        The cap on the envelope's bound, ``kappa_boundary / (T (deg_max + 1))`` [1/s].
    boundary_margin : float
        The normalized margin under which the cap rises towards ``edge_rate_boundary``.
    weight_ff : float
        The nominal weight ``m_mid g``, the integral action's start [N].
    beta : float
        The integral action's share of the secant gain per period, in (0, 1).
    """

    agent: np.ndarray  # (N, AGENT.width)
    rho_v0_gain: float
    rho_v0_offset: float
    period: float  # control period T [s]
    edge_rate_max: float  # secant rate cap of an edge well inside its envelope [1/s]
    edge_rate_boundary: float  # the cap on the envelope's bound [1/s]
    boundary_margin: float  # normalized margin under which the cap rises towards it
    weight_ff: float  # nominal weight m_mid g, the integral action's start [N]
    beta: float  # integral action's share of the secant gain per period


def pack(scenario, **options) -> Params:
    """``ppc_sd``'s parameters for ``scenario``; ``options`` override :data:`DEFAULTS`.

    Parameters
    ----------
    scenario : Scenario
        Its velocity level (as :func:`ppc_marl.controllers.ppc.pack`), control period,
        mass and inertia ranges, gravity, actuator limits and graph (its maximum degree).
    **options
        Any of :data:`DEFAULTS` (``kappa_edge``, ``kappa_boundary``, ``boundary_margin``,
        ``kappa_v``: each in (0, 1]; ``beta``: in (0, 1)).

    Returns
    -------
    Params
        The per-agent design.

    Raises
    ------
    TypeError
        If an option's name is not one of :data:`DEFAULTS`.
    ValueError
        If an option's value is outside (0, 1] (``beta``: outside (0, 1)).
    """
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise TypeError(f"unknown ppc_sd option(s) {unknown}; valid: {sorted(DEFAULTS)}")
    o = {**DEFAULTS, **options}
    for k, val in o.items():
        v = float(val)
        if not (0.0 < v < 1.0 if k == "beta" else 0.0 < v <= 1.0):
            interval = "(0, 1)" if k == "beta" else "(0, 1]"
            raise ValueError(f"ppc_sd option {k} must be in {interval}, got {val}")
    s = scenario
    T = float(s.control_period)
    m_lo, m_hi = (float(x) for x in s.mass)
    i_lo = float(s.inertia[0])
    base = ppc.pack(s)
    a = np.empty((s.n_agents, AGENT.width))
    a[:, A_GAMMA] = base.agent[:, ppc.A_GAMMA]
    a[:, A_L_V] = base.agent[:, ppc.A_L_V]
    a[:, A_RHO_INF : A_RHO_INF + 6] = base.agent[:, ppc.A_RHO_INF : ppc.A_RHO_INF + 6]
    a[:, A_GAIN : A_GAIN + 3] = o["kappa_v"] * m_lo / T
    a[:, A_GAIN + 3 : A_GAIN + 6] = o["kappa_v"] * i_lo / T
    a[:, A_UMAX : A_UMAX + 3] = s.force_max
    a[:, A_UMAX + 3 : A_UMAX + 6] = s.torque_max
    return Params(
        a,
        float(s.rho_v0_gain),
        float(s.rho_v0_offset),
        T,
        float(o["kappa_edge"]) / (T * (s.graph.max_degree + 1)),
        max(float(o["kappa_boundary"]), float(o["kappa_edge"])) / (T * (s.graph.max_degree + 1)),
        float(o["boundary_margin"]),
        0.5 * (m_lo + m_hi) * float(s.gravity),
        float(o["beta"]),
    )


@kernel(inline=True)
def boundary_rate(m, lo, hi, m0):
    """The secant rate cap at normalized margin ``m``.

    ``lo`` from ``m0`` inwards, rising linearly to ``hi`` on the bound (the barrier of a
    sampled law: bounded by what the period allows).
    """
    if m >= m0:
        return lo
    return hi - (hi - lo) * max(m, 0.0) / m0


@kernel(internal=True)
def desired_velocity(ns, view, params):
    """Step I with the capped secant rate: ``(held_p, held_q, v_des (6 floats))``."""
    ax = ay = az = 0.0
    b0 = b1 = b2 = 0.0
    held_p = 0
    held_q = 0
    sl = view.slots
    lo, hi, m0 = params.edge_rate_max, params.edge_rate_boundary, params.boundary_margin
    for s in range(ns):
        dx, dy, dz = sl[s, L_REL_P], sl[s, L_REL_P + 1], sl[s, L_REL_P + 2]
        ep, c_col, c_con, rho_p = sl[s, L_E_P], sl[s, L_C_COL], sl[s, L_C_CON], sl[s, L_RHO_P]
        xi, h = clamp_open(ep / rho_p, -c_col, c_con)
        held_p += h
        if math.isfinite(ep + dx + dy + dz):
            g = 2.0 * r_dist(xi, c_col, c_con) * eps_dist(xi, c_col, c_con) / rho_p
            r2 = dx * dx + dy * dy + dz * dz
            rate = boundary_rate(min(1.0 + xi / c_col, 1.0 - xi / c_con), lo, hi, m0)
            if r2 > 0.0:
                cap = rate * abs(ep) / (4.0 * r2)  # secant rate 4 r2 g / e_p <= rate
                g = max(-cap, min(cap, g))
            ax += g * dx
            ay += g * dy
            az += g * dz
        rho_q = sl[s, L_RHO_Q]
        for n in range(3):
            eq = sl[s, L_E_Q + n]
            xq, hq = clamp_open(eq / rho_q, -1.0, 1.0)
            held_q += hq
            val = r_sym(xq) * eps_sym(xq) / rho_q
            rate = boundary_rate(1.0 - abs(xq), lo, hi, m0)
            cap = 0.5 * rate * abs(eq)  # secant rate 2 h / e_q <= rate
            val = max(-cap, min(cap, val))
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
    """``rho_v(0) = gain |v(0) - v_des(0)| + offset`` per component, as PPC."""
    _, _, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, view, params)
    vdes = (d0, d1, d2, d3, d4, d5)
    for c in range(6):
        mem[M_RHO0 + c] = (
            params.rho_v0_gain * abs(view.own[L_VEL + c] - vdes[c]) + params.rho_v0_offset
        )
        mem[M_INT + c] = 0.0
    mem[M_INT + 2] = -params.weight_ff  # the integral holds -(weight): u_z = +m_mid g
    mem[M_T] = -math.inf


@kernel(internal=True)
def act(ns, view, t, params, i, mem, u, held) -> None:
    """Steps I and II with integral action: ``u`` (6,) [N, N m].

    The integral action advances once per control period (at a ``t`` at least half a
    period after its last update), so a caller evaluating the law more often (a
    continuous-time reference) does not speed it up.
    """
    hp, hq, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, view, params)
    vdes = (d0, d1, d2, d3, d4, d5)
    hv = 0
    a = params.agent
    gamma = a[i, A_GAMMA]
    decay = math.exp(-a[i, A_L_V] * t)
    advance = t >= mem[M_T] + 0.5 * params.period
    if advance:
        mem[M_T] = t
    for c in range(6):
        rho_inf = a[i, A_RHO_INF + c]
        rho_v = (mem[M_RHO0 + c] - rho_inf) * decay + rho_inf
        e = view.own[L_VEL + c] - vdes[c]
        xi, h = clamp_open(e / rho_v, -1.0, 1.0)
        hv += h
        push = gamma * r_sym(xi) * eps_sym(xi) / rho_v  # PPC's -u
        kmax = a[i, A_GAIN + c]
        if abs(push) > kmax * abs(e):
            push = kmax * e
        u_max = a[i, A_UMAX + c]
        uc = -push - mem[M_INT + c]
        # conditional integration (anti-windup): not while the actuator saturates in the
        # direction the integral would push further
        step = params.beta * kmax * e
        if advance and math.isfinite(e) and not (abs(uc) >= u_max and uc * step < 0.0):
            mem[M_INT + c] += step
            uc -= step
        u[c] = max(-u_max, min(u_max, uc))
    held[0] += hp
    held[1] += hq
    held[2] += hv


@kernel(internal=True)
def margin(ns, view, t, params, i, mem) -> float:
    """The velocity level's normalized margin ``min_c 1 - |e_v,c| / rho_v,c``."""
    _, _, d0, d1, d2, d3, d4, d5 = desired_velocity(ns, view, params)
    vdes = (d0, d1, d2, d3, d4, d5)
    m = math.inf
    a = params.agent
    decay = math.exp(-a[i, A_L_V] * t)
    for c in range(6):
        rho_inf = a[i, A_RHO_INF + c]
        rho_v = (mem[M_RHO0 + c] - rho_inf) * decay + rho_inf
        mc = 1.0 - abs(view.own[L_VEL + c] - vdes[c]) / rho_v
        if not (mc == mc):
            return -math.inf
        m = min(m, mc)
    return m
