"""The PPC protocol and the gradient baseline against independent references.

The references are built from scratch in numpy from the paper (Sec. 4.1-4.3):
the vector form ``eq:vel_des``, the error derivative ``eq:e_stack_deriv`` (checked by
finite differences), the velocity law ``eq:u_i``; and from the gradient module's
documented formula. Nothing here compares the package with numbers it produced before.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

import ppc_marl
from ppc_marl.controllers import gradient as grad_mod
from ppc_marl.controllers import ppc as ppc_mod
from ppc_marl.controllers.gradient import (
    GRADIENT_DEFAULTS,
    gradient_agent_law,
    gradient_team,
    pack_gains,
)
from ppc_marl.controllers.ppc import (
    make_scratch,
    pack_agents,
    pack_edges,
    ppc_desired_velocity,
    ppc_team,
    ppc_velocity_law,
    saturate,
    team_desired_velocity,
    team_errors,
)
from ppc_marl.dynamics import pack_state
from ppc_marl.envelopes import BOUNDARY_HOLD
from ppc_marl.graph import incidence_matrix
from ppc_marl.kinematics import jq, jq_inv
from ppc_marl.simulator import TeamSimulator

N_AGENTS = 7


# ---------------------------------------------------------------------- references
def jq_paper(phi: float, theta: float) -> np.ndarray:
    """The paper's ``J_q`` (eq:system), typed from the text."""
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def jq_inv_closed(phi: float, theta: float) -> np.ndarray:
    """Closed-form inverse (PAPER-NOTES), checked against ``inv(jq_paper)`` below."""
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def wrap(a):
    """Wrap to (-pi, pi] via the complex argument (independent of the package)."""
    return np.angle(np.exp(1j * np.asarray(a, dtype=float)))


def incidence_by_hand(n: int, edges: np.ndarray) -> np.ndarray:
    d = np.zeros((n, len(edges)))
    for k, (tail, head) in enumerate(edges):
        d[tail, k] = 1.0
        d[head, k] = -1.0
    return d


def edge_errors(scn, p, q):
    """``e_p = |p_l - p_m|^2 - d^2``, ``e_q = wrap(q_l - q_m - q_des)`` (PAPER-NOTES 1)."""
    t, h = scn.edges[:, 0], scn.edges[:, 1]
    e_p = np.sum((p[t] - p[h]) ** 2, axis=1) - scn.d_des**2
    e_q = wrap(q[t] - q[h] - scn.q_des)
    return e_p, e_q


def envelopes(scn, t: float):
    """``rho_p(t)`` (normalized, eq:ppc ineq) and ``rho_q(t)`` per edge."""
    floor = scn.rho_p_inf / np.maximum(scn.c_col, scn.c_con)
    rho_p = (1.0 - floor) * np.exp(-scn.l_p * t) + floor
    rho_q = (scn.rho_q0 - scn.rho_q_inf) * np.exp(-scn.l_q * t) + scn.rho_q_inf
    return rho_p, rho_q


def paper_matrices(scn, p, q, t: float):
    """Dbar, Fbar_p, underline J, r, rho, eps and xi of the paper, as dense numpy arrays."""
    n, m = scn.n_agents, scn.n_edges
    edges = np.asarray(scn.edges)
    D = incidence_by_hand(n, edges)
    I3 = np.eye(3)
    Dbar = np.zeros((6 * n, 6 * m))
    Dbar[: 3 * n, : 3 * m] = np.kron(D, I3)
    Dbar[3 * n :, 3 * m :] = np.kron(D, I3)
    F_p = np.zeros((m, 3 * m))
    for k, (tail, head) in enumerate(edges):
        F_p[k, 3 * k : 3 * k + 3] = 2.0 * (p[tail] - p[head])
    Fbar = np.zeros((4 * m, 6 * m))
    Fbar[:m, : 3 * m] = F_p
    Fbar[m:, 3 * m :] = np.eye(3 * m)
    J = np.zeros((6 * n, 6 * n))
    Jinv = np.zeros((6 * n, 6 * n))
    J[: 3 * n, : 3 * n] = np.eye(3 * n)
    Jinv[: 3 * n, : 3 * n] = np.eye(3 * n)
    for i in range(n):
        sl = slice(3 * n + 3 * i, 3 * n + 3 * i + 3)
        J[sl, sl] = jq_paper(q[i, 0], q[i, 1])
        Jinv[sl, sl] = jq_inv_closed(q[i, 0], q[i, 1])
    e_p, e_q = edge_errors(scn, p, q)
    rho_p, rho_q = envelopes(scn, t)
    rho = np.concatenate([rho_p, np.repeat(rho_q, 3)])
    e = np.concatenate([e_p, e_q.ravel()])
    xi = e / rho
    xi_p, xi_q = xi[:m], xi[m:]
    cc, cn = scn.c_col, scn.c_con
    eps = np.concatenate(
        [np.log((1 + xi_p / cc) / (1 - xi_p / cn)), np.log((1 + xi_q) / (1 - xi_q))]
    )
    r = np.concatenate([(cc + cn) / ((cc + xi_p) * (cn - xi_p)), 2.0 / (1.0 - xi_q**2)])
    return dict(D=D, Dbar=Dbar, Fbar=Fbar, J=J, Jinv=Jinv, rho=rho, e=e, xi=xi, eps=eps, r=r)


def paper_vdes(scn, p, q, t: float) -> np.ndarray:
    """``underline v_des = -J^{-1} Dbar Fbar_p^T r rho^{-1} eps`` (eq:vel_des), length 6N."""
    mats = paper_matrices(scn, p, q, t)
    w = mats["r"] * mats["eps"] / mats["rho"]
    return -mats["Jinv"] @ mats["Dbar"] @ mats["Fbar"].T @ w


def stacked(vdes_n6: np.ndarray) -> np.ndarray:
    """Package layout (N, 6) -> paper layout ``[pdot_1..pdot_N, omega_1..omega_N]``."""
    return np.concatenate([vdes_n6[:, :3].ravel(), vdes_n6[:, 3:].ravel()])


def xi_inside(scn, p, q, t, margin=0.05) -> bool:
    mats = paper_matrices(scn, p, q, t)
    m = scn.n_edges
    xp, xq = mats["xi"][:m], mats["xi"][m:]
    ok_p = np.all(xp > -(1 - margin) * scn.c_col) and np.all(xp < (1 - margin) * scn.c_con)
    return bool(ok_p and np.all(np.abs(xq) < 1 - margin))


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scn():
    """A random tree with every per-edge parameter different (asymmetric C, wrapping yaw)."""
    return ppc_marl.random_tree_scenario(
        N_AGENTS,
        seed=5,
        radius=[0.4, 0.5, 0.6, 0.45, 0.55, 0.5, 0.4],
        sensing_range=3.5,
        distance_range=(1.6, 2.4),
        d_des=[1.9, 2.0, 2.1, 2.2, 1.95, 2.05],
        q_des=[
            [0.3, 0.1, 2.8],
            [-0.2, -0.1, -2.9],
            [0.1, 0.05, 2.7],
            [-0.3, 0.1, 3.0],
            [0.2, -0.05, -2.6],
            [0.0, 0.1, 2.9],
        ],
        rho_p_inf=[1.0, 1.5, 2.0, 0.8, 1.2, 1.7],
        l_p=[0.3, 0.5, 0.2, 0.4, 0.6, 0.35],
        rho_q0=[1.5, 1.4, 1.6, 1.3, 1.45, 1.55],
        rho_q_inf=[0.5, 0.4, 0.6, 0.3, 0.45, 0.35],
        l_q=[0.3, 0.2, 0.4, 0.5, 0.25, 0.35],
        attitude_range=0.3,
        attitude_spread=0.4,
        gamma=[5.0, 7.0, 3.0, 4.0, 6.0, 2.5, 8.0],
        rho_v_inf=[0.5, 0.7, 0.3, 0.9, 0.4, 0.6, 0.8],
        rho_omega_inf=[1.0, 0.8, 1.2, 0.6, 1.1, 0.9, 1.3],
        l_v=[1.0, 2.0, 0.5, 1.5, 3.0, 0.8, 1.2],
    )


@pytest.fixture(scope="module")
def state(scn):
    """A valid t=0 state (inside every envelope) with random velocities."""
    rng = np.random.default_rng(123)
    init = scn.sample_initial_state(rng)
    scn.check_initial_state(init)
    v = rng.normal(0.0, 0.5, (scn.n_agents, 3))
    w = rng.normal(0.0, 0.5, (scn.n_agents, 3))
    return init.p.copy(), init.q.copy(), v, w


def test_fixture_is_nontrivial(scn, state):
    p, q, _, _ = state
    assert not np.allclose(scn.c_col, scn.c_con)
    assert len(set(np.round(scn.c_col, 9))) > 1
    # some raw orientation difference leaves (-pi, pi]: wrapping matters here
    raw = q[scn.edges[:, 0]] - q[scn.edges[:, 1]] - scn.q_des
    assert np.any(np.abs(raw) > np.pi)
    # the graph is a tree (so it has non-neighbours) with an agent of degree >= 2
    assert scn.n_edges == scn.n_agents - 1
    assert scn.graph.max_degree >= 2


def test_incidence_matrix_matches_hand_construction(scn):
    D = incidence_matrix(scn.n_agents, scn.edges)
    np.testing.assert_array_equal(D, incidence_by_hand(scn.n_agents, np.asarray(scn.edges)))
    p = np.random.default_rng(0).normal(size=(scn.n_agents, 3))
    # (D^T kron I3) p stacks p_tail - p_head (eq:p tilde)
    tilde = np.kron(D.T, np.eye(3)) @ p.ravel()
    np.testing.assert_allclose(tilde, (p[scn.edges[:, 0]] - p[scn.edges[:, 1]]).ravel())


@pytest.mark.parametrize("phi, theta", [(0.0, 0.0), (0.4, -0.7), (-2.5, 1.3), (3.0, -1.5)])
def test_jq_inverse_closed_form(phi, theta):
    np.testing.assert_allclose(
        jq_inv_closed(phi, theta), np.linalg.inv(jq_paper(phi, theta)), atol=1e-12
    )
    np.testing.assert_allclose(jq(phi, theta), jq_paper(phi, theta), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(
        jq_inv(phi, theta), np.linalg.inv(jq_paper(phi, theta)), rtol=1e-12, atol=1e-12
    )


# ---------------------------------------------------------------------- 2. vector form
def test_team_errors_match_paper_definition(scn, state):
    p, q, v, w = state
    x = pack_state(p, q, v, w)[0]
    n, m = scn.n_agents, scn.n_edges
    euler = np.zeros((n, 3))
    e_p = np.zeros(m)
    e_q = np.zeros((m, 3))
    team_errors(x, np.ascontiguousarray(scn.edges), pack_edges(scn), euler, e_p, e_q)
    ref_p, ref_q = edge_errors(scn, p, q)
    np.testing.assert_allclose(e_p, ref_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e_q, ref_q, rtol=0, atol=1e-12)
    assert np.all(e_q > -np.pi) and np.all(e_q <= np.pi)


@pytest.mark.parametrize("t", [0.0, 0.35, 1.1])
def test_desired_velocity_matches_paper_vector_form(scn, state, t):
    p, q, v, w = state
    assert xi_inside(scn, p, q, t)
    sim = TeamSimulator(scn)
    x = pack_state(p, q, v, w)
    vdes = sim.ppc_desired_velocity(x, t)
    assert vdes.shape == (1, scn.n_agents, 6)
    ref = paper_vdes(scn, p, q, t)
    assert np.max(np.abs(ref)) > 0.1  # a non-trivial comparison
    np.testing.assert_allclose(stacked(vdes[0]), ref, rtol=1e-10, atol=1e-10)


def test_team_desired_velocity_kernel_matches_paper_and_counts_nothing(scn, state):
    p, q, v, w = state
    t = 0.6
    x = pack_state(p, q, v, w)[0]
    g = scn.graph
    ptr, nbr, edg, sgn = g.csr
    out = np.zeros((scn.n_agents, 6))
    counters = np.zeros(3)
    team_desired_velocity(
        x,
        t,
        np.ascontiguousarray(scn.edges),
        pack_edges(scn),
        ptr,
        nbr,
        edg,
        sgn,
        make_scratch(scn.n_agents, scn.n_edges, g.max_degree),
        out,
        counters,
    )
    np.testing.assert_allclose(stacked(out), paper_vdes(scn, p, q, t), rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(counters, 0.0)  # nothing held inside the envelopes


def test_batched_desired_velocity_is_per_copy(scn, state):
    p, q, v, w = state
    rng = np.random.default_rng(7)
    p2 = p + rng.normal(0, 0.02, p.shape)
    q2 = q + rng.normal(0, 0.02, q.shape)
    x = pack_state(np.stack([p, p2]), np.stack([q, q2]), np.stack([v, v]), np.stack([w, w]))
    vdes = TeamSimulator(scn, batch=2).ppc_desired_velocity(x, 0.2)
    np.testing.assert_allclose(stacked(vdes[0]), paper_vdes(scn, p, q, 0.2), atol=1e-10)
    np.testing.assert_allclose(stacked(vdes[1]), paper_vdes(scn, p2, q2, 0.2), atol=1e-10)


# ---------------------------------------------------------------------- 3. e_dot identity
def _package_errors(scn, p, q, v, w):
    x = pack_state(p, q, v, w)[0]
    euler = np.zeros((scn.n_agents, 3))
    e_p = np.zeros(scn.n_edges)
    e_q = np.zeros((scn.n_edges, 3))
    team_errors(x, np.ascontiguousarray(scn.edges), pack_edges(scn), euler, e_p, e_q)
    return np.concatenate([e_p, e_q.ravel()])


def _fd_error_rate(scn, p, q, lin, ang, dt=1e-6):
    """Central difference of the package's errors along p + v dt, q + J_q(q) omega dt."""
    qdot = np.stack([jq_paper(q[i, 0], q[i, 1]) @ ang[i] for i in range(scn.n_agents)])
    zero = np.zeros_like(p)
    e_plus = _package_errors(scn, p + lin * dt, q + qdot * dt, zero, zero)
    e_minus = _package_errors(scn, p - lin * dt, q - qdot * dt, zero, zero)
    return (e_plus - e_minus) / (2 * dt)


def test_error_derivative_identity_random_velocity(scn, state):
    """``e_dot = Fbar_p Dbar^T underline J underline v`` (eq:e_stack_deriv)."""
    p, q, _, _ = state
    rng = np.random.default_rng(11)
    lin = rng.normal(size=(scn.n_agents, 3))
    ang = rng.normal(size=(scn.n_agents, 3))
    mats = paper_matrices(scn, p, q, 0.0)
    vbar = np.concatenate([lin.ravel(), ang.ravel()])
    formula = mats["Fbar"] @ mats["Dbar"].T @ mats["J"] @ vbar
    fd = _fd_error_rate(scn, p, q, lin, ang)
    np.testing.assert_allclose(fd, formula, rtol=1e-6, atol=1e-6 * np.abs(formula).max())


@pytest.mark.parametrize("t", [0.0, 0.5])
def test_desired_velocity_is_a_descent_direction(scn, state, t):
    """Along v = v_des the errors move as ``-Fbar Dbar^T Dbar Fbar^T r rho^-1 eps``, so
    ``e_dot . (r rho^-1 eps) = -|Dbar Fbar^T r rho^-1 eps|^2 < 0`` (needs e_q = q_l - q_m - q_des).
    """
    p, q, v, w = state
    vdes = TeamSimulator(scn).ppc_desired_velocity(pack_state(p, q, v, w), t)[0]
    lin, ang = vdes[:, :3], vdes[:, 3:]
    fd = _fd_error_rate(scn, p, q, lin, ang)
    mats = paper_matrices(scn, p, q, t)
    g = mats["r"] * mats["eps"] / mats["rho"]
    expected = -mats["Fbar"] @ mats["Dbar"].T @ mats["Dbar"] @ mats["Fbar"].T @ g
    np.testing.assert_allclose(fd, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    m = scn.n_edges
    assert fd @ g < 0
    # each block separately: distance and orientation parts both descend
    assert fd[:m] @ g[:m] < 0
    assert fd[m:] @ g[m:] < 0
    # hence dV/dt < 0 at frozen envelopes for V = 0.5 |eps|^2 (dV/dt = eps r rho^-1 e_dot)
    assert np.dot(mats["eps"], mats["r"] / mats["rho"] * fd) < 0


# ---------------------------------------------------------------------- 4. u_i, saturation
def _u_hand(v, vdes, rho_v, gamma):
    xi = (v - vdes) / rho_v
    return -gamma / rho_v * 2.0 / (1.0 - xi**2) * np.log((1.0 + xi) / (1.0 - xi))


def test_velocity_law_hand_values():
    v = np.array([0.3, -1.2, 0.05, 2.0, -0.4, 0.9])
    vdes = np.array([0.1, -0.9, 0.5, 1.0, 0.4, 0.9])
    rho_v = np.array([0.5, 0.4, 1.0, 1.5, 0.9, 0.2])
    gamma = 3.5
    u = np.zeros(6)
    held = ppc_velocity_law(v, vdes, rho_v, gamma, u)
    assert held == 0
    np.testing.assert_allclose(u, _u_hand(v, vdes, rho_v, gamma), rtol=1e-13, atol=1e-15)
    # first component by hand: xi = 0.4, u = -3.5/0.5 * 2/0.84 * ln(1.4/0.6)
    assert u[0] == pytest.approx(-7.0 * 2.0 / 0.84 * math.log(1.4 / 0.6), rel=1e-13)
    assert u[5] == 0.0  # no velocity error, no input
    # u opposes the velocity error
    err = v - vdes
    assert np.all(np.sign(u[err != 0]) == -np.sign(err[err != 0]))


def test_velocity_law_is_finite_at_and_beyond_the_bound():
    rho_v = np.array([0.5, 0.5, 1.0, 1.0, 2.0, 2.0])
    vdes = np.zeros(6)
    # at +bound, at -bound, beyond, far beyond, NaN, inf
    v = np.array([0.5, -0.5, 1.5, -40.0, np.nan, np.inf])
    u = np.zeros(6)
    held = ppc_velocity_law(v, vdes, rho_v, 2.0, u)
    assert held == 6
    assert np.all(np.isfinite(u))
    # held at xi = +-(1 - 2 BOUNDARY_HOLD): a large, correctly signed, finite push back
    xi_h = 1.0 - 2.0 * BOUNDARY_HOLD
    big = 2.0 * 2.0 / (1.0 - xi_h**2) * math.log((1.0 + xi_h) / (1.0 - xi_h))
    np.testing.assert_allclose(u[[0, 1, 2, 3, 5]], [-big / 0.5, big / 0.5, -big, big, -big / 2])
    assert u[4] == 0.0  # NaN held at the middle of (-1, 1)
    # NaN desired velocity too
    u2 = np.zeros(6)
    held = ppc_velocity_law(np.zeros(6), np.full(6, np.nan), np.ones(6), 1.0, u2)
    assert held == 6 and np.all(np.isfinite(u2))


def _one_slot(rel, eq, d2=4.0, c_col=3.0, c_con=5.0, rho_p=1.0, rho_q=1.0):
    out = np.zeros(6)
    held = ppc_desired_velocity(
        1,
        np.array([rel], dtype=float),
        np.array([eq], dtype=float),
        np.array([np.dot(rel, rel) - d2]),
        np.array([c_col]),
        np.array([c_con]),
        np.array([rho_p]),
        np.array([rho_q]),
        0.2,
        -0.3,
        out,
    )
    return held, out


def test_desired_velocity_one_neighbour_hand_value():
    # rel = (2, 1, 0): e_p = 5 - 4 = 1, rho_p = 0.5 -> xi = 2, C_col = 3, C_con = 5
    # r = 8 / (5 * 3) = 8/15, eps = ln((1 + 2/3) / (1 - 2/5)) = ln(25/9)
    # pdot = -2 r eps / rho_p * rel
    rel = np.array([2.0, 1.0, 0.0])
    eq = np.array([0.2, -0.1, 0.5])
    held, out = _one_slot(rel, eq, rho_p=0.5, rho_q=0.8)
    assert held == (0, 0)
    g = 2.0 * (8.0 / 15.0) * math.log(25.0 / 9.0) / 0.5
    np.testing.assert_allclose(out[:3], -g * rel, rtol=1e-13)
    xq = eq / 0.8
    b = 2.0 / (1.0 - xq**2) * np.log((1 + xq) / (1 - xq)) / 0.8
    np.testing.assert_allclose(out[3:], -jq_inv_closed(0.2, -0.3) @ b, rtol=1e-13)


@pytest.mark.parametrize(
    "rel, expected_held_p",
    [
        ((3.0, 0.0, 0.0), 1),  # e_p = 9 - 4 = 5 = C_con rho_p: exactly at the bound
        ((4.0, 0.0, 0.0), 1),  # beyond connectivity
        ((1.0, 0.0, 0.0), 1),  # e_p = -3 = -C_col: exactly at the collision bound
        ((0.5, 0.0, 0.0), 1),  # beyond collision
        ((2.0, 0.0, 0.0), 0),  # zero error
    ],
)
def test_desired_velocity_finite_at_distance_bounds(rel, expected_held_p):
    held, out = _one_slot(rel, (0.0, 0.0, 0.0))
    assert held == (expected_held_p, 0)
    assert np.all(np.isfinite(out))
    if expected_held_p:
        # pushed back inside: away from the neighbour when too close, towards it when too far
        e_p = rel[0] ** 2 - 4.0
        assert np.sign(out[0]) == np.sign(-e_p * rel[0])
        assert abs(out[0]) > 1e3  # the hold is close to the bound: a very large push


def test_desired_velocity_finite_at_orientation_bounds_and_nan():
    eq = (1.0, -1.7, np.nan)  # at +bound, beyond -bound, NaN (rho_q = 1)
    held, out = _one_slot((2.0, 0.0, 0.0), eq)
    assert held == (0, 3)
    assert np.all(np.isfinite(out))


def test_desired_velocity_finite_with_nan_relative_position():
    """A NaN distance error is flagged as held; the module promises finite output."""
    held, out = _one_slot((np.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert held[0] == 1
    assert np.all(np.isfinite(out)), f"v_des = {out} for a NaN distance error"


def test_ppc_team_counts_held_errors_and_stays_finite(scn, state):
    p, q, v, w = state
    p = p.copy()
    t0, h0 = scn.edges[0]
    # put edge 0 beyond its connectivity bound: |p_l - p_m|^2 = d^2 + 2 C_con
    direction = (p[h0] - p[t0]) / np.linalg.norm(p[h0] - p[t0])
    shift = math.sqrt(scn.d_des[0] ** 2 + 2 * scn.c_con[0]) - np.linalg.norm(p[h0] - p[t0])
    # move the head and everything attached to it beyond edge 0 rigidly
    sub = _subtree(scn, h0, t0)
    p[sub] += shift * direction
    v_bad = v.copy()
    v_bad[0, 0] = np.nan
    x = pack_state(p, q, v_bad, w)[0]
    arrays = _ppc_arrays(scn)
    u = np.zeros((scn.n_agents, 6))
    counters = np.zeros(3)
    rho_v0 = np.full((scn.n_agents, 6), 50.0)
    ppc_team(x, 0.0, *arrays, rho_v0, _scratch(scn), np.zeros_like(u), u, counters)
    assert counters[0] == 2  # the one distance error beyond its bound, seen from both ends
    assert counters[1] == 0
    assert counters[2] >= 1  # the NaN velocity component
    assert np.all(np.isfinite(u))


def test_saturate_hand_values():
    u = np.array([[5.0, -5.0, 1.0, 0.3, -0.3, 0.0], [-12.0, 2.0, 2.0, 0.5, -0.5, 7.0]])
    u_max = np.array([3.0, 3.0, 3.0, 0.5, 0.5, 0.5])
    count = saturate(u, u_max)
    assert count == 4  # 5, -5, -12, 7 (2.0 and +-0.5 are at or within the limit)
    np.testing.assert_array_equal(
        u, [[3.0, -3.0, 1.0, 0.3, -0.3, 0.0], [-3.0, 2.0, 2.0, 0.5, -0.5, 0.5]]
    )
    u_inf = np.array([[1e9, -1e9, 0, 0, 0, 0]], dtype=float)
    assert saturate(u_inf, np.full(6, np.inf)) == 0
    assert u_inf[0, 0] == 1e9


# ---------------------------------------------------------------------- helpers for ppc_team
def _subtree(scn, root, parent):
    """Agents on ``root``'s side of the tree edge (parent, root)."""
    seen = {root, parent}
    stack = [root]
    while stack:
        i = stack.pop()
        for j in scn.graph.neighbours(i):
            if j not in seen:
                seen.add(j)
                stack.append(j)
    seen.discard(parent)
    return sorted(seen)


def _ppc_arrays(scn):
    ptr, nbr, edg, sgn = scn.graph.csr
    return (
        np.ascontiguousarray(scn.edges),
        pack_edges(scn),
        ptr,
        nbr,
        edg,
        sgn,
        pack_agents(scn),
    )


def _scratch(scn):
    return make_scratch(scn.n_agents, scn.n_edges, scn.graph.max_degree)


def _ppc_u(scn, x, t, rho_v0):
    u = np.zeros((scn.n_agents, 6))
    vdes = np.zeros((scn.n_agents, 6))
    counters = np.zeros(3)
    ppc_team(x, t, *_ppc_arrays(scn), rho_v0, _scratch(scn), vdes, u, counters)
    return u, vdes, counters


def test_ppc_team_matches_paper_cascade(scn, state):
    """u = -Gamma rho_v^-1 r_v eps_v (eq:u) with v_des from the vector form (eq:vel_des)."""
    p, q, v, w = state
    t = 0.4
    ref_vdes = paper_vdes(scn, p, q, t)
    n = scn.n_agents
    vdes_n6 = np.concatenate([ref_vdes[: 3 * n].reshape(n, 3), ref_vdes[3 * n :].reshape(n, 3)], 1)
    vel = np.concatenate([v, w], axis=1)
    rho_v0 = 2.0 * np.abs(vel - vdes_n6) + 3.0
    rho_inf = np.concatenate(
        [np.repeat(scn.rho_v_inf[:, None], 3, 1), np.repeat(scn.rho_omega_inf[:, None], 3, 1)], 1
    )
    rho_v = (rho_v0 - rho_inf) * np.exp(-scn.l_v[:, None] * t) + rho_inf
    assert np.all(np.abs(vel - vdes_n6) / rho_v < 0.95)
    u_ref = _u_hand(vel, vdes_n6, rho_v, scn.gamma[:, None])
    u, vdes, counters = _ppc_u(scn, pack_state(p, q, v, w)[0], t, rho_v0)
    np.testing.assert_allclose(vdes, vdes_n6, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(counters, 0.0)


def test_rho_v0_rule_bounds_initial_velocity_error(scn, state):
    p, q, v, w = state
    x = pack_state(p, q, v, w)
    sim = TeamSimulator(scn)
    rho_v0 = sim.ppc_rho_v0(x, 0.0)[0]
    ref = paper_vdes(scn, p, q, 0.0)
    n = scn.n_agents
    e_v = np.concatenate([v - ref[: 3 * n].reshape(n, 3), w - ref[3 * n :].reshape(n, 3)], 1)
    np.testing.assert_allclose(
        rho_v0, scn.rho_v0_gain * np.abs(e_v) + scn.rho_v0_offset, rtol=1e-10, atol=1e-10
    )
    assert np.all(rho_v0 > np.abs(e_v))


# ---------------------------------------------------------------------- 5. model-freeness
FORBIDDEN = ("mass", "inertia", "par", "gust", "disturb", "bias", "grav", "noise", "team_p")


@pytest.mark.parametrize(
    "func",
    [
        ppc_mod.ppc_team,
        ppc_mod.team_desired_velocity,
        ppc_mod.ppc_desired_velocity,
        ppc_mod.ppc_velocity_law,
        grad_mod.gradient_team,
        grad_mod.gradient_agent_law,
    ],
)
def test_kernel_signatures_take_no_model(func):
    py = getattr(func, "py_func", func)
    names = list(inspect.signature(py).parameters)
    assert names, "no parameters read"
    bad = [nm for nm in names if any(tok in nm.lower() for tok in FORBIDDEN)]
    assert not bad, f"{py.__name__} takes model arguments {bad}"


def test_simulator_ppc_desired_velocity_signature():
    names = list(inspect.signature(TeamSimulator.ppc_desired_velocity).parameters)
    assert names == ["self", "x", "t"]


def test_ppc_u_independent_of_team_parameters(scn, state):
    p, q, v, w = state
    init = ppc_marl.InitialState(p, q, v, w)
    heavy = scn.replace(
        mass=(5.0, 9.0),
        inertia=(3.0, 4.0),
        sinusoid_amplitude=(0.5, 1.0),
        sinusoid_frequency=(1.0, 2.0),
        bias=(0.5, 1.0),
        gust_sigma=(0.5, 1.0),
        gust_clip=2.0,
    )
    # the packed controller parameters cannot see the model either
    np.testing.assert_array_equal(pack_edges(heavy), pack_edges(scn))
    np.testing.assert_array_equal(pack_agents(heavy), pack_agents(scn))
    us, params = [], []
    for s, seed in ((scn, 0), (scn, 1), (heavy, 2)):
        sim = TeamSimulator(s)
        sim.reset(np.random.default_rng(seed), initial=init)
        params.append(sim.team.params.copy())
        u = np.zeros((s.n_agents, 6))
        ppc_team(
            sim.x[0], 0.0, sim.edges, sim.edge_f, sim.ptr, sim.nbr, sim.edg, sim.sgn,
            sim.agent_f, sim.rho_v0[0], _scratch(s), np.zeros_like(u), u, np.zeros(3),
        )  # fmt: skip
        us.append(u)
    assert not np.allclose(params[0], params[1])
    assert not np.allclose(params[0][..., 0], params[2][..., 0])  # masses differ
    assert np.max(np.abs(us[0])) > 0.1
    np.testing.assert_array_equal(us[0], us[1])
    np.testing.assert_array_equal(us[0], us[2])


# ---------------------------------------------------------------------- 6. locality
def _non_neighbour_pair(scn):
    for i in range(scn.n_agents):
        nb = set(scn.graph.neighbours(i))
        for j in range(scn.n_agents):
            if j != i and j not in nb:
                return i, j
    raise AssertionError("complete graph")


def test_law_is_local(scn, state):
    p, q, v, w = state
    rho_v0 = np.full((scn.n_agents, 6), 20.0)
    t = 0.3
    x = pack_state(p, q, v, w)[0]
    u0, _, _ = _ppc_u(scn, x, t, rho_v0)
    checked = 0
    for i in range(scn.n_agents):
        nb = set(scn.graph.neighbours(i))
        for j in range(scn.n_agents):
            if j == i or j in nb:
                continue
            p2, q2, v2, w2 = p.copy(), q.copy(), v.copy(), w.copy()
            p2[j] += [0.05, -0.03, 0.04]
            q2[j] += [0.02, 0.03, -0.05]
            v2[j] += [1.0, -2.0, 0.5]
            w2[j] += [0.7, 0.2, -1.1]
            u1, _, _ = _ppc_u(scn, pack_state(p2, q2, v2, w2)[0], t, rho_v0)
            np.testing.assert_allclose(u1[i], u0[i], rtol=0, atol=1e-15)
            assert not np.allclose(u1[j], u0[j])  # the perturbation did something
            checked += 1
    assert checked > 0


def test_law_ignores_neighbour_velocities_but_not_positions(scn, state):
    p, q, v, w = state
    rho_v0 = np.full((scn.n_agents, 6), 20.0)
    i = int(np.argmax(scn.graph.degree))
    j = scn.graph.neighbours(i)[0]
    u0, _, _ = _ppc_u(scn, pack_state(p, q, v, w)[0], 0.3, rho_v0)
    v2, w2 = v.copy(), w.copy()
    v2[j] += [1.0, -1.0, 0.3]
    w2[j] += [-0.4, 0.8, 0.2]
    u1, _, _ = _ppc_u(scn, pack_state(p, q, v2, w2)[0], 0.3, rho_v0)
    np.testing.assert_allclose(u1[i], u0[i], rtol=0, atol=1e-15)
    p2 = p.copy()
    p2[j] += [0.05, 0.0, 0.0]
    u2, _, _ = _ppc_u(scn, pack_state(p2, q, v, w)[0], 0.3, rho_v0)
    assert not np.allclose(u2[i], u0[i])


# ---------------------------------------------------------------------- 7. gradient baseline
def test_gradient_agent_law_hand_value():
    gains = np.array([1.5, 2.0, 0.7, 0.4, 9.81 * 1.5])  # k_p, k_v, k_q, k_w, m_hat g
    rel = np.array([[2.0, 1.0, 0.0], [0.0, -1.0, 1.5], [99.0, 99.0, 99.0]])
    eq_seen = np.array([[0.1, -0.2, 0.3], [-0.05, 0.15, 0.4], [9.0, 9.0, 9.0]])
    d2 = np.array([4.0, 2.25, 1.0])
    v = np.array([0.3, -0.1, 0.2, 0.5, -0.6, 0.1])
    phi, theta = 0.3, -0.4
    u = np.zeros(6)
    gradient_agent_law(2, rel, eq_seen, d2, v, phi, theta, gains, u)  # third slot unused
    # e_p: 5 - 4 = 1 and 3.25 - 2.25 = 1
    a = 1.0 * rel[0] + 1.0 * rel[1]  # (2, 0, 1.5)
    f = -1.5 * a - 2.0 * v[:3] + np.array([0.0, 0.0, 9.81 * 1.5])
    b = eq_seen[0] + eq_seen[1]
    tau = -0.7 * np.linalg.inv(jq_paper(phi, theta)) @ b - 0.4 * v[3:]
    np.testing.assert_allclose(u[:3], f, rtol=1e-13)
    np.testing.assert_allclose(u[3:], tau, rtol=1e-12, atol=1e-14)
    # by hand for the force: (-3 - 0.6, 0 + 0.2, -2.25 - 0.4 + 14.715)
    np.testing.assert_allclose(u[:3], [-3.6, 0.2, 12.065], rtol=1e-13)


def test_gradient_team_matches_incidence_form(scn, state):
    p, q, v, w = state
    gains = pack_gains(scn, k_p=0.8, k_q=1.3)
    x = pack_state(p, q, v, w)[0]
    ptr, nbr, edg, sgn = scn.graph.csr
    u = np.zeros((scn.n_agents, 6))
    gradient_team(
        x, np.ascontiguousarray(scn.edges), pack_edges(scn), ptr, nbr, edg, sgn, gains,
        _scratch(scn), u,
    )  # fmt: skip
    e_p, e_q = edge_errors(scn, p, q)
    D = incidence_by_hand(scn.n_agents, np.asarray(scn.edges))
    tails, heads = scn.edges[:, 0], scn.edges[:, 1]
    m_hat = 0.5 * (scn.mass[0] + scn.mass[1])
    for i in range(scn.n_agents):
        f = -gains[0] * sum(
            D[i, k] * e_p[k] * (p[tails[k]] - p[heads[k]]) for k in range(scn.n_edges)
        )
        f = f - GRADIENT_DEFAULTS["k_v"] * v[i] + np.array([0.0, 0.0, m_hat * scn.gravity])
        s = sum(D[i, k] * e_q[k] for k in range(scn.n_edges))
        tau = -1.3 * jq_inv_closed(q[i, 0], q[i, 1]) @ s - GRADIENT_DEFAULTS["k_w"] * w[i]
        np.testing.assert_allclose(u[i, :3], f, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(u[i, 3:], tau, rtol=1e-11, atol=1e-11)


def test_pack_gains_values_and_rejections(scn):
    g = pack_gains(scn, k_v=3.0)
    m_hat = 0.5 * (scn.mass[0] + scn.mass[1])
    np.testing.assert_allclose(
        g,
        [GRADIENT_DEFAULTS["k_p"], 3.0, GRADIENT_DEFAULTS["k_q"], GRADIENT_DEFAULTS["k_w"],
         m_hat * scn.gravity],
    )  # fmt: skip
    with pytest.raises(TypeError, match="k_x"):
        pack_gains(scn, k_x=1.0)
    with pytest.raises(TypeError):
        pack_gains(scn, kp=1.0)
    with pytest.raises(ValueError, match="k_q"):
        pack_gains(scn, k_q=-0.1)
    with pytest.raises(ValueError, match="k_p"):
        pack_gains(scn, k_p=float("nan"))
    assert pack_gains(scn, k_w=0.0)[3] == 0.0  # zero is allowed
