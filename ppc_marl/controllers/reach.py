"""What the envelopes bound: the state and ``ppc_sd``'s references where they all hold.

On the set where every envelope holds, from the scenario's stated bounds alone (the
constants of the sampled-data proof, ``docs/theory/sampled_data.md``).

Hypotheses, per episode of ``duration`` seconds: every edge inside its envelope (``H_e``),
every velocity error inside ``funnel * rho_v`` (``H_v``), the pitch within ``pitch_max``
of level (``H_a``: the Euler rates are unbounded at the singularity; the env ends an
episode there and the shield hands over before it). Under them:

* **Edge terms.** With ``rho_p`` in ``[rho_p_inf / C_max, 1]`` and ``e_p`` in
  ``(-C_col rho_p, C_con rho_p)``, ``ppc_sd``'s distance coefficient ``g`` and orientation
  coefficient ``h`` (PPC's, clipped to the secant-rate cap) and their partial derivatives
  are bounded on a grid of the normalized error and the envelope's radius
  (:data:`GRID`: the sup of smooth functions sampled densely, not a closed form).
* **References.** ``|v_des,i| <= deg_max sup|g| r`` and ``|omega_des,i,c| <= 2 deg_max
  sup|h|`` (``J_q^{-1}``'s rows have at most two entries of modulus <= 1). Their rates
  follow from the chain rule with ``|p_dot_ij| <= 2 V``, ``|e_p_dot| <= 4 r V``, the
  Euler rates ``|phi_dot|, |psi_dot| <= W / cos(pitch_max)``, ``|theta_dot| <= W``.
* **State.** ``rho_v <= max(gain (v0 + |v_des|) + offset, rho_v_inf)`` per component (the sampler
  draws ``|v_c(0)| <= speed_range``), so ``|v_i| <= |v_des| + sqrt(3) rho_v(0)`` (``V``)
  and likewise the body rate (``W``); the positions start centred, within
  ``diameter * distance_max`` of the centroid, and move at most ``V`` per second.

Each bound is an upper bound of what a simulation shows (``tests/test_sampled_data.py``
compares them with the largest values seen); most are loose by orders of magnitude,
because the envelopes admit states (an edge on its bound at the largest speed) that the
closed loop never visits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import ppc_sd

__all__ = ["GRID", "ReachBounds", "reach_bounds", "edge_coefficients"]

#: Grid of the sup over the envelopes: points of the normalized error, of the radius.
GRID = (4001, 41)


@dataclass(frozen=True)
class ReachBounds:
    """Bounds on the state and ``ppc_sd``'s references under the module's hypotheses.

    The hypotheses of :mod:`ppc_marl.controllers.reach` (one scenario, one control
    period).

    Parameters
    ----------
    period : float
        Control period ``T`` [s] (``ppc_sd``'s caps scale with ``1 / T``).
    v_des : float
        ``|v_des,i|`` (2-norm) [m/s].
    v_des_rate : float
        ``|d/dt v_des,i|`` (2-norm) [m/s^2].
    omega_des : float
        ``|omega_des,i,c|`` per component [rad/s].
    omega_des_rate : float
        ``|d/dt omega_des,i,c|`` per component [rad/s^2].
    rho_v0 : tuple of float
        Largest initial velocity funnel radius, linear [m/s] and angular [rad/s].
    speed : float
        ``|v_i|`` (2-norm) [m/s].
    body_rate : float
        ``|omega_i|`` (2-norm) [rad/s].
    position : float
        ``|p_i,c|`` per component over the episode [m].
    pitch_max : float
        The assumed pitch bound (``H_a``) [rad].
    """

    period: float
    v_des: float
    v_des_rate: float
    omega_des: float
    omega_des_rate: float
    rho_v0: tuple
    speed: float
    body_rate: float
    position: float
    pitch_max: float


def _rate(margin, lo, hi, m0):
    """:func:`ppc_sd.boundary_rate` on arrays."""
    return np.where(margin >= m0, lo, hi - (hi - lo) * np.maximum(margin, 0.0) / m0)


def edge_coefficients(e, rho, params, c_col=None, c_con=None, d=None):
    """``ppc_sd``'s per-edge coefficient on arrays (as ``ppc_sd.desired_velocity``).

    Parameters
    ----------
    e, rho : ndarray
        Edge error [m^2 or rad] and envelope radius (broadcast together).
    params : ppc_sd.Params
        The law's caps (its period's).
    c_col, c_con, d : float, optional
        A distance edge's ``C_col``, ``C_con`` [m^2] and ``d_des`` [m]; without them the
        orientation coefficient ``h`` is returned.

    Returns
    -------
    ndarray
        ``g`` [1/(m^2 s)] (``pdot_des,i = -sum g p_ij``) or ``h`` [1/s]
        (``omega_des,i = -J_q^{-1} sum D h``).
    """
    lo, hi, m0 = params.edge_rate_max, params.edge_rate_boundary, params.boundary_margin
    xi = e / rho
    if d is None:
        g = 2.0 / (1.0 - xi**2) * np.log((1.0 + xi) / (1.0 - xi)) / rho
        cap = 0.5 * _rate(1.0 - np.abs(xi), lo, hi, m0) * np.abs(e)
        return np.clip(g, -cap, cap)
    eps = np.log((1.0 + xi / c_col) / (1.0 - xi / c_con))
    r = (c_col + c_con) / ((c_col + xi) * (c_con - xi))
    g = 2.0 * r * eps / rho
    margin = np.minimum(1.0 + xi / c_col, 1.0 - xi / c_con)
    cap = _rate(margin, lo, hi, m0) * np.abs(e) / (4.0 * (d * d + e))
    return np.clip(g, -cap, cap)


def _sups(f, e, rho):
    """``sup |f|, sup |df/de|, sup |df/drho|`` of a gridded ``f(e, rho)`` (rows: rho)."""
    de = np.diff(f, axis=1) / np.diff(e, axis=1)
    dr = np.diff(f, axis=0) / np.diff(rho, axis=0)
    return float(np.max(np.abs(f))), float(np.max(np.abs(de))), float(np.max(np.abs(dr)))


def _grid(lo, hi, rho_lo, rho_hi):
    """Normalized errors strictly inside ``(lo, hi)`` times radii in ``[rho_lo, rho_hi]``."""
    n_xi, n_rho = GRID
    xi = np.linspace(lo, hi, n_xi + 2)[1:-1]
    rho = np.linspace(rho_lo, rho_hi, n_rho)[:, None]
    return xi[None, :] * rho, rho


def reach_bounds(scenario, funnel: float = 1.0, pitch_max: float = 1.0) -> ReachBounds:
    """The bounds of :class:`ReachBounds` for ``scenario`` at its control period.

    Parameters
    ----------
    scenario : Scenario
        Its stated bounds: graph, envelopes, initial ranges, velocity funnel, duration.
    funnel : float
        The share of ``rho_v`` the velocity errors are kept in (``H_v``), in (0, 1].
    pitch_max : float
        The pitch bound of ``H_a`` [rad], in (0, pi/2).

    Returns
    -------
    ReachBounds

    Raises
    ------
    ValueError
        If ``funnel`` or ``pitch_max`` is out of range.
    """
    if not 0.0 < funnel <= 1.0:
        raise ValueError(f"funnel must be in (0, 1], got {funnel}")
    if not 0.0 < pitch_max < 0.5 * math.pi:
        raise ValueError(f"pitch_max must be in (0, pi/2) rad, got {pitch_max}")
    s = scenario
    par = ppc_sd.pack(s)
    deg = int(s.graph.max_degree)
    # distance edges: sup |g| r, |g|, |dg/de| r^2, |dg/drho| r over the envelope
    g_r = g_abs = g_e = g_rho = 0.0
    l_p_max = float(np.max(s.l_p))
    edges = np.stack([s.c_col, s.c_con, s.d_des, s.rho_p_inf], axis=1).astype(float)
    for cc, cn, d, rho_p_inf in np.unique(edges, axis=0):  # edges alike share one grid
        floor = rho_p_inf / max(cc, cn)
        e, rho = _grid(-cc, cn, floor, 1.0)
        g = edge_coefficients(e, rho, par, cc, cn, d)
        r2 = d * d + e
        a, de, dr = _sups(g, e, rho)
        g_abs = max(g_abs, a)
        g_r = max(g_r, float(np.max(np.abs(g) * np.sqrt(r2))))
        g_e = max(g_e, de * (d * d + cn))  # r^2 <= d^2 + C_con on the envelope
        g_rho = max(g_rho, dr * math.sqrt(d * d + cn) * l_p_max * (1.0 - floor))
    # orientation edges: sup |h|, |dh/de|, |dh/drho| rho_dot
    rq0, rqi = float(np.max(s.rho_q0)), float(np.min(s.rho_q_inf))
    e, rho = _grid(-1.0, 1.0, min(rqi, rq0), max(rqi, rq0))
    h_abs, h_e, h_rho = _sups(edge_coefficients(e, rho, par), e, rho)
    h_rho *= float(np.max(s.l_q)) * abs(rq0 - rqi)
    v_des = deg * g_r
    omega_des = 2.0 * deg * h_abs
    gain, offset = float(s.rho_v0_gain), float(s.rho_v0_offset)
    # rho_v rises towards rho_v_inf when it starts below it
    p0, v0, w0 = _initial_ranges(s)
    rho_v0 = max(gain * (v0 + v_des) + offset, float(np.max(s.rho_v_inf)))
    rho_w0 = max(gain * (w0 + omega_des) + offset, float(np.max(s.rho_omega_inf)))
    speed = v_des + math.sqrt(3.0) * funnel * rho_v0
    body_rate = math.sqrt(3.0) * omega_des + math.sqrt(3.0) * funnel * rho_w0
    # d/dt (g p_ij) = (dg/de e_dot + dg/drho rho_dot) p_ij + g p_ij_dot
    v_des_rate = deg * (g_e * 4.0 * speed + g_rho + g_abs * 2.0 * speed)
    euler_rate = body_rate / math.cos(pitch_max)
    b = deg * h_abs  # |b_n| = |sum_k D_ik h_k,n|
    b_rate = deg * (h_e * 2.0 * euler_rate + h_rho)
    omega_des_rate = (2.0 * euler_rate + body_rate) * b + 2.0 * b_rate
    position = p0 + float(s.duration) * speed
    return ReachBounds(
        float(s.control_period),
        v_des,
        v_des_rate,
        omega_des,
        omega_des_rate,
        (rho_v0, rho_w0),
        speed,
        body_rate,
        position,
        float(pitch_max),
    )


def _initial_ranges(s) -> tuple[float, float, float]:
    """Largest initial ``|p_c|`` [m], ``|v_c|`` [m/s], ``|omega_c|`` [rad/s].

    The explicit initial state's, or the sampler's (centred positions within the tree's
    diameter times the largest edge length of the centroid; velocities uniform in
    +-range).
    """
    if s.positions is not None:
        p0 = float(np.max(np.abs(np.asarray(s.positions, dtype=float))))
        v0 = float(np.max(np.abs(np.asarray(s.velocities, dtype=float))))
        w0 = float(np.max(np.abs(np.asarray(s.angular_velocities, dtype=float))))
        return p0, v0, w0
    p0 = _diameter(s.graph) * float(s.distance_range[1])
    return p0, float(s.speed_range), float(s.angular_speed_range)


def _diameter(graph) -> int:
    """The tree's diameter in edges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path

    ones = np.ones(graph.m)
    adj = coo_matrix((ones, (graph.tails, graph.heads)), shape=(graph.n, graph.n))
    return int(np.max(shortest_path(adj, directed=False, unweighted=True)))
