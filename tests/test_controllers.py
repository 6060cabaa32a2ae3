"""The PPC protocol and the gradient baseline against independent references.

The references are built from scratch in numpy from the paper (Sec. 4.1-4.3):
the vector form ``eq:vel_des``, the error derivative ``eq:e_stack_deriv`` (checked by
finite differences), the velocity law ``eq:u_i``; and from the gradient module's
documented formula. Nothing here compares the package with numbers it produced before.

The package's laws are per-agent kernels on a :class:`~ppc_marl.core.records.LocalView`
without a Python entry point. They are reached here in two ways: the team as a whole
through the Python-callable ``team_eval`` and ``ppc.desired_velocities`` (fed the same
states as the references), and one agent's law on a hand-made view through the small
njit shims below (a kernel may call them; Python may not).
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from numba import njit

import ppc_marl
from ppc_marl.controllers import CONTROLLERS, controller, names
from ppc_marl.controllers import gradient as grad_mod
from ppc_marl.controllers import ppc as ppc_mod
from ppc_marl.controllers import zero as zero_mod
from ppc_marl.controllers.base import act_rows
from ppc_marl.core.dynamics import pack_state
from ppc_marl.core.envelopes import BOUNDARY_HOLD
from ppc_marl.core.formation import edge_errors as pkg_edge_errors
from ppc_marl.core.kinematics import jq, jq_inv
from ppc_marl.core.records import EDGE_ERR, NX, OWN, SLOT, LocalView
from ppc_marl.rollout.simulator import TeamSimulator
from ppc_marl.scenario.graph import incidence_matrix
from ppc_marl.scenario.packing import pack_setup
from ppc_marl.sim.closed_loop import saturate, team_eval
from ppc_marl.sim.laws import law_act, law_init, law_margin
from ppc_marl.sim.work import new_work

N_AGENTS = 7
ACT, INIT, MARGIN = 1, 0, 2  # team_eval's ``what``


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


def unstacked(vbar: np.ndarray, n: int) -> np.ndarray:
    """Paper layout (6N,) -> package layout (N, 6)."""
    return np.concatenate([vbar[: 3 * n].reshape(n, 3), vbar[3 * n :].reshape(n, 3)], axis=1)


def xi_inside(scn, p, q, t, margin=0.05) -> bool:
    mats = paper_matrices(scn, p, q, t)
    m = scn.n_edges
    xp, xq = mats["xi"][:m], mats["xi"][m:]
    ok_p = np.all(xp > -(1 - margin) * scn.c_col) and np.all(xp < (1 - margin) * scn.c_con)
    return bool(ok_p and np.all(np.abs(xq) < 1 - margin))


def u_hand(v, vdes, rho_v, gamma):
    """``u = -gamma rho_v^-1 r_v(xi) eps_v(xi)``, ``xi = (v - v_des) / rho_v`` (eq:u_i)."""
    xi = (v - vdes) / rho_v
    return -gamma / rho_v * 2.0 / (1.0 - xi**2) * np.log((1.0 + xi) / (1.0 - xi))


def rho_v_paper(scn, rho_v0, t):
    """``rho_v(t) = (rho_v0 - rho_v_inf) exp(-l_v t) + rho_v_inf`` (N, 6)."""
    rho_inf = np.concatenate(
        [np.repeat(scn.rho_v_inf[:, None], 3, 1), np.repeat(scn.rho_omega_inf[:, None], 3, 1)], 1
    )
    return (rho_v0 - rho_inf) * np.exp(-scn.l_v[:, None] * t) + rho_inf


# ---------------------------------------------------------------------- the package's team
class Team:
    """The package's compiled team of ``scn`` through its Python-callable entry points."""

    def __init__(self, scn):
        self.scn = scn
        self.n = scn.n_agents
        self.setup = pack_setup(scn)
        self.w = new_work(scn.n_agents, scn.n_edges, max(scn.graph.max_degree, 1))

    def x(self, p, q, v, w) -> np.ndarray:
        return np.ascontiguousarray(pack_state(p, q, v, w)[0])

    def vdes(self, x, t) -> np.ndarray:
        """``ppc.desired_velocities`` on a stack of states (R, N, NX) at times (R,)."""
        x = np.ascontiguousarray(np.reshape(x, (-1, self.n, NX)), dtype=float)
        t = np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=float), (x.shape[0],)))
        out = np.full((x.shape[0], self.n, 6), np.nan)
        ppc_mod.desired_velocities(x, t, self.setup, self.w, out)
        return out

    def init(self, params, x, t=0.0, width=ppc_mod.MEM_WIDTH) -> np.ndarray:
        mem = np.full((self.n, width), np.nan)
        team_eval(INIT, x, float(t), params, mem, self.setup, self.w, np.zeros((self.n, 6)))
        return mem

    def act(self, params, x, t, mem):
        """Unsaturated actions (N, 6) and the holds (distance, orientation, own)."""
        out = np.full((self.n, 6), np.nan)
        team_eval(ACT, x, float(t), params, mem, self.setup, self.w, out)
        return out, self.w.held[0].copy()

    def margins(self, params, x, t, mem) -> np.ndarray:
        out = np.full((self.n, 6), np.nan)
        team_eval(MARGIN, x, float(t), params, mem, self.setup, self.w, out)
        return out[:, 0].copy()

    def errors(self, x, t=0.0) -> np.ndarray:
        """The package's edge errors and envelopes (M, EDGE_ERR.width)."""
        err = np.full((self.scn.n_edges, EDGE_ERR.width), np.nan)
        _edge_errors(x, float(t), self.setup.topo, self.setup.design, self.w.euler, err)
        return err


# njit shims: internal kernels called from a kernel (never from Python)
@njit
def _edge_errors(x, t, topo, design, euler, err):
    pkg_edge_errors(x, t, topo, design, euler, err)


@njit
def _ppc_desired_velocity(ns, view):
    return ppc_mod.desired_velocity(ns, view)


@njit
def _law_act(ns, view, t, params, i, mem, u, held):
    law_act(ns, view, t, params, i, mem, u, held)


@njit
def _law_init(ns, view, t, params, i, mem):
    law_init(ns, view, t, params, i, mem)


@njit
def _law_margin(ns, view, t, params, i, mem):
    return law_margin(ns, view, t, params, i, mem)


def make_view(slots=(), vel=(0.0,) * 6, euler=(0.0, 0.0, 0.0), k=3):
    """A :class:`LocalView` by hand: ``slots`` are dicts with ``rel`` and ``eq`` (3,) and
    optionally ``d2``, ``e_p`` (default ``|rel|^2 - d2``), ``c_col``, ``c_con``,
    ``rho_p``, ``rho_q``; unused rows are filled with garbage (the law must not read them)."""
    sl = np.full((k, SLOT.width), 99.0)
    for s, d in enumerate(slots):
        rel = np.asarray(d["rel"], dtype=float)
        d2 = d.get("d2", 4.0)
        sl[s, SLOT.slice("rel_p")] = rel
        sl[s, SLOT.slice("e_q")] = d["eq"]
        sl[s, SLOT.slice("e_p")] = d.get("e_p", float(rel @ rel) - d2)
        sl[s, SLOT.slice("d2")] = d2
        for name, default in (("c_col", 3.0), ("c_con", 5.0), ("rho_p", 1.0), ("rho_q", 1.0)):
            sl[s, SLOT.slice(name)] = d.get(name, default)
    own = np.zeros(OWN.width)
    own[OWN.slice("vel")] = vel
    own[OWN.slice("euler")] = euler
    return len(slots), LocalView(sl, own)


def ppc_params(gamma, rho_inf=(0.0,) * 6, l_v=1.0, gain=2.0, offset=1.0):
    """PPC's parameters of one agent by hand (``ppc.AGENT`` columns)."""
    agent = np.zeros((1, ppc_mod.AGENT.width))
    agent[0, ppc_mod.AGENT.slice("gamma")] = gamma
    agent[0, ppc_mod.AGENT.slice("l_v")] = l_v
    agent[0, ppc_mod.AGENT.slice("rho_inf")] = rho_inf
    return ppc_mod.Params(agent, float(gain), float(offset))


def agent_act(params, ns, view, t, mem):
    u = np.full(6, np.nan)
    held = np.zeros(3)
    _law_act(ns, view, float(t), params, 0, np.asarray(mem, dtype=float), u, held)
    return u, held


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
def team(scn):
    return Team(scn)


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


def test_topology_signs_are_the_incidence_matrix(scn, team):
    # the view's signs D_ik come from Setup.topo: (neighbour, edge, sign) per incidence
    topo = team.setup.topo
    D = incidence_by_hand(scn.n_agents, np.asarray(scn.edges))
    for i in range(scn.n_agents):
        rows = topo.inc[topo.ptr[i] : topo.ptr[i + 1]]
        assert sorted(rows[:, 0].tolist()) == sorted(scn.graph.neighbours(i))
        for j, k, sgn in rows:
            assert D[i, k] == sgn
            assert set(scn.edges[k]) == {i, j}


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
@pytest.mark.parametrize("t", [0.0, 0.7])
def test_team_errors_match_paper_definition(scn, team, state, t):
    p, q, v, w = state
    err = team.errors(team.x(p, q, v, w), t)
    ref_p, ref_q = edge_errors(scn, p, q)
    e_q = err[:, EDGE_ERR.slice("e_q")]
    np.testing.assert_allclose(err[:, EDGE_ERR.start("e_p")], ref_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e_q, ref_q, rtol=0, atol=1e-12)
    assert np.all(e_q > -np.pi) and np.all(e_q <= np.pi)
    rho_p, rho_q = envelopes(scn, t)
    np.testing.assert_allclose(err[:, EDGE_ERR.start("rho_p")], rho_p, rtol=1e-14)
    np.testing.assert_allclose(err[:, EDGE_ERR.start("rho_q")], rho_q, rtol=1e-14)


@pytest.mark.parametrize("t", [0.0, 0.35, 1.1])
def test_desired_velocity_matches_paper_vector_form(scn, team, state, t):
    p, q, v, w = state
    assert xi_inside(scn, p, q, t)
    vdes = team.vdes(team.x(p, q, v, w), t)
    assert vdes.shape == (1, scn.n_agents, 6)
    ref = paper_vdes(scn, p, q, t)
    assert np.max(np.abs(ref)) > 0.1  # a non-trivial comparison
    np.testing.assert_allclose(stacked(vdes[0]), ref, rtol=1e-10, atol=1e-10)


def test_desired_velocity_keeps_the_factor_two(scn, team, state):
    # F_p = 2 (p_l - p_m) (eq:vel_des): without the 2 the position part halves
    p, q, v, w = state
    mats = paper_matrices(scn, p, q, 0.2)
    g = mats["r"] * mats["eps"] / mats["rho"]
    half = mats["Fbar"].copy()
    half[: scn.n_edges] *= 0.5
    without_two = -mats["Jinv"] @ mats["Dbar"] @ half.T @ g
    got = stacked(team.vdes(team.x(p, q, v, w), 0.2)[0])
    n3 = 3 * scn.n_agents
    np.testing.assert_allclose(got[:n3], 2.0 * without_two[:n3], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(got[n3:], without_two[n3:], rtol=1e-10, atol=1e-10)


def test_team_law_holds_nothing_inside_the_envelopes(scn, team, state):
    p, q, v, w = state
    x = team.x(p, q, v, w)
    params = ppc_mod.pack(scn)
    u, held = team.act(params, x, 0.6, np.full((scn.n_agents, 6), 50.0))
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) > 0.0
    np.testing.assert_array_equal(held, 0.0)  # nothing held inside the envelopes


def test_batched_desired_velocity_is_per_copy(scn, team, state):
    p, q, v, w = state
    rng = np.random.default_rng(7)
    p2 = p + rng.normal(0, 0.02, p.shape)
    q2 = q + rng.normal(0, 0.02, q.shape)
    x = pack_state(np.stack([p, p2]), np.stack([q, q2]), np.stack([v, v]), np.stack([w, w]))
    # each row at its own time
    vdes = team.vdes(x, np.array([0.2, 0.9]))
    np.testing.assert_allclose(stacked(vdes[0]), paper_vdes(scn, p, q, 0.2), atol=1e-10)
    np.testing.assert_allclose(stacked(vdes[1]), paper_vdes(scn, p2, q2, 0.9), atol=1e-10)


def test_desired_velocity_ignores_velocities(scn, team, state):
    # Step I reads positions and attitudes only (eq:vel_i_des)
    p, q, v, w = state
    a = team.vdes(team.x(p, q, v, w), 0.3)
    b = team.vdes(team.x(p, q, v + 3.0, -w), 0.3)
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------- 3. e_dot identity
def _package_errors(team, p, q, v, w):
    err = team.errors(team.x(p, q, v, w))
    return np.concatenate([err[:, EDGE_ERR.start("e_p")], err[:, EDGE_ERR.slice("e_q")].ravel()])


def _fd_error_rate(scn, team, p, q, lin, ang, dt=1e-6):
    """Central difference of the package's errors along p + v dt, q + J_q(q) omega dt."""
    qdot = np.stack([jq_paper(q[i, 0], q[i, 1]) @ ang[i] for i in range(scn.n_agents)])
    zero = np.zeros_like(p)
    e_plus = _package_errors(team, p + lin * dt, q + qdot * dt, zero, zero)
    e_minus = _package_errors(team, p - lin * dt, q - qdot * dt, zero, zero)
    return (e_plus - e_minus) / (2 * dt)


def test_error_derivative_identity_random_velocity(scn, team, state):
    """``e_dot = Fbar_p Dbar^T underline J underline v`` (eq:e_stack_deriv)."""
    p, q, _, _ = state
    rng = np.random.default_rng(11)
    lin = rng.normal(size=(scn.n_agents, 3))
    ang = rng.normal(size=(scn.n_agents, 3))
    mats = paper_matrices(scn, p, q, 0.0)
    vbar = np.concatenate([lin.ravel(), ang.ravel()])
    formula = mats["Fbar"] @ mats["Dbar"].T @ mats["J"] @ vbar
    fd = _fd_error_rate(scn, team, p, q, lin, ang)
    np.testing.assert_allclose(fd, formula, rtol=1e-6, atol=1e-6 * np.abs(formula).max())


@pytest.mark.parametrize("t", [0.0, 0.5])
def test_desired_velocity_is_a_descent_direction(scn, team, state, t):
    """Along v = v_des the errors move as ``-Fbar Dbar^T Dbar Fbar^T r rho^-1 eps``, so
    ``e_dot . (r rho^-1 eps) = -|Dbar Fbar^T r rho^-1 eps|^2 < 0`` (needs e_q = q_l - q_m - q_des).
    """
    p, q, v, w = state
    vdes = team.vdes(team.x(p, q, v, w), t)[0]
    lin, ang = vdes[:, :3], vdes[:, 3:]
    fd = _fd_error_rate(scn, team, p, q, lin, ang)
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


# ---------------------------------------------------------------------- 4. u_i, holds
def test_velocity_law_hand_values():
    v = np.array([0.3, -1.2, 0.05, 2.0, -0.4, 0.9])
    vdes = np.array([0.1, -0.9, 0.5, 1.0, 0.4, 0.9])
    rho_v = np.array([0.5, 0.4, 1.0, 1.5, 0.9, 0.2])
    gamma = 3.5
    # no neighbour: v_des = 0, so the own velocity is the velocity error v - v_des
    ns, view = make_view(vel=v - vdes)
    u, held = agent_act(ppc_params(gamma), ns, view, 0.0, rho_v)  # rho_v(0) = memory
    np.testing.assert_array_equal(held, 0.0)
    np.testing.assert_allclose(u, u_hand(v, vdes, rho_v, gamma), rtol=1e-13, atol=1e-15)
    # first component by hand: xi = 0.4, u = -3.5/0.5 * 2/0.84 * ln(1.4/0.6)
    assert u[0] == pytest.approx(-7.0 * 2.0 / 0.84 * math.log(1.4 / 0.6), rel=1e-13)
    assert u[5] == 0.0  # no velocity error, no input
    # u opposes the velocity error
    err = v - vdes
    assert np.all(np.sign(u[err != 0]) == -np.sign(err[err != 0]))


def test_velocity_law_uses_the_decaying_envelope():
    # rho_v(t) = (rho_v0 - rho_inf) exp(-l_v t) + rho_inf per component
    e_v = np.array([0.2, -0.1, 0.05, 0.3, -0.25, 0.1])
    rho0 = np.array([2.0, 1.5, 1.0, 3.0, 2.5, 2.0])
    rho_inf = np.array([0.5, 0.5, 0.5, 0.8, 0.8, 0.8])
    t, l_v = 0.7, 1.3
    ns, view = make_view(vel=e_v)
    params = ppc_params(2.5, rho_inf=rho_inf, l_v=l_v)
    u, held = agent_act(params, ns, view, t, rho0)
    rho_v = (rho0 - rho_inf) * np.exp(-l_v * t) + rho_inf
    np.testing.assert_array_equal(held, 0.0)
    np.testing.assert_allclose(u, u_hand(e_v, 0.0, rho_v, 2.5), rtol=1e-13)
    # the own margin is the velocity level's: min_c 1 - |e_v| / rho_v
    m = _law_margin(ns, view, t, params, 0, rho0)
    assert m == pytest.approx(np.min(1.0 - np.abs(e_v) / rho_v), rel=1e-13)


def test_velocity_law_is_finite_at_and_beyond_the_bound():
    rho_v = np.array([0.5, 0.5, 1.0, 1.0, 2.0, 2.0])
    # at +bound, at -bound, beyond, far beyond, NaN, inf (v_des = 0: no neighbour)
    v = np.array([0.5, -0.5, 1.5, -40.0, np.nan, np.inf])
    ns, view = make_view(vel=v)
    u, held = agent_act(ppc_params(2.0), ns, view, 0.0, rho_v)
    np.testing.assert_array_equal(held, [0, 0, 6])
    assert np.all(np.isfinite(u))
    # held at xi = +-(1 - 2 BOUNDARY_HOLD): a large, correctly signed, finite push back
    xi_h = 1.0 - 2.0 * BOUNDARY_HOLD
    big = 2.0 * 2.0 / (1.0 - xi_h**2) * math.log((1.0 + xi_h) / (1.0 - xi_h))
    np.testing.assert_allclose(u[[0, 1, 2, 3, 5]], [-big / 0.5, big / 0.5, -big, big, -big / 2])
    assert u[4] == 0.0  # NaN held at the middle of (-1, 1)


def test_law_is_finite_on_a_non_finite_view():
    # NaN/inf relative positions, NaN orientation errors, NaN attitude and velocity:
    # every error is held (counted), the action stays finite
    slots = (
        dict(rel=(np.nan, 0.0, 0.0), eq=(np.nan, 0.1, -0.2)),
        dict(rel=(np.inf, 1.0, 0.0), eq=(0.0, np.inf, np.nan)),
    )
    ns, view = make_view(slots, vel=(np.nan,) * 6, euler=(np.nan, np.nan, 0.0))
    u, held = agent_act(ppc_params(2.0), ns, view, 0.3, np.ones(6))
    assert np.all(np.isfinite(u)), u
    np.testing.assert_array_equal(held, [2, 3, 6])
    # rho_v(0) from such a view (own velocity finite) is finite, and so is the law with it
    ns, view = make_view(slots, vel=(0.3, -0.2, 0.1, 0.0, 0.5, -0.4), euler=(np.nan, 0.0, 0.0))
    mem = np.full(6, np.nan)
    _law_init(ns, view, 0.0, ppc_params(2.0), 0, mem)
    assert np.all(np.isfinite(mem)) and np.all(mem >= 1.0)  # gain |e_v| + offset
    u, held = agent_act(ppc_params(2.0), ns, view, 0.0, mem)
    assert np.all(np.isfinite(u)), u
    np.testing.assert_array_equal(held, [2, 3, 0])


def _one_slot(rel, eq, d2=4.0, c_col=3.0, c_con=5.0, rho_p=1.0, rho_q=1.0, e_p=None):
    slot = dict(rel=rel, eq=eq, d2=d2, c_col=c_col, c_con=c_con, rho_p=rho_p, rho_q=rho_q)
    if e_p is not None:
        slot["e_p"] = e_p
    ns, view = make_view([slot], euler=(0.2, -0.3, 1.1))
    held_p, held_q, *vdes = _ppc_desired_velocity(ns, view)
    return (held_p, held_q), np.array(vdes)


def test_desired_velocity_one_neighbour_hand_value():
    # rel = (2, 1, 0): e_p = 5 - 4 = 1, rho_p = 0.5 -> xi = 2, C_col = 3, C_con = 5
    # r = 8 / (5 * 3) = 8/15, eps = ln((1 + 2/3) / (1 - 2/5)) = ln(25/9)
    # pdot = -2 r eps / rho_p * rel (the factor 2 of F_p)
    rel = np.array([2.0, 1.0, 0.0])
    eq = np.array([0.2, -0.1, 0.5])
    held, out = _one_slot(rel, eq, rho_p=0.5, rho_q=0.8)
    assert held == (0, 0)
    g = 2.0 * (8.0 / 15.0) * math.log(25.0 / 9.0) / 0.5
    np.testing.assert_allclose(out[:3], -g * rel, rtol=1e-13)
    xq = eq / 0.8
    b = 2.0 / (1.0 - xq**2) * np.log((1 + xq) / (1 - xq)) / 0.8
    np.testing.assert_allclose(out[3:], -jq_inv_closed(0.2, -0.3) @ b, rtol=1e-13)


def test_desired_velocity_reads_only_used_slots_and_sums_them():
    a = dict(rel=(2.0, 1.0, 0.0), eq=(0.2, -0.1, 0.5), rho_p=0.5, rho_q=0.8)
    b = dict(rel=(-0.5, 1.8, 0.4), eq=(-0.3, 0.05, 0.1), d2=3.0, c_col=2.0, c_con=4.0)
    one_a = np.array(_ppc_desired_velocity(*make_view([a], euler=(0.2, -0.3, 1.1)))[2:])
    one_b = np.array(_ppc_desired_velocity(*make_view([b], euler=(0.2, -0.3, 1.1)))[2:])
    both = np.array(_ppc_desired_velocity(*make_view([a, b], euler=(0.2, -0.3, 1.1)))[2:])
    np.testing.assert_allclose(both, one_a + one_b, rtol=1e-13, atol=1e-14)
    # the yaw does not enter J_q^{-1}
    other_yaw = _ppc_desired_velocity(*make_view([a, b], euler=(0.2, -0.3, -2.0)))[2:]
    np.testing.assert_array_equal(both, other_yaw)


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


def test_ppc_team_counts_held_errors_and_stays_finite(scn, team, state):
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
    x = team.x(p, q, v_bad, w)
    u, held = team.act(ppc_mod.pack(scn), x, 0.0, np.full((scn.n_agents, 6), 50.0))
    assert held[0] == 2  # the one distance error beyond its bound, seen from both ends
    assert held[1] == 0
    assert held[2] >= 1  # the NaN velocity component
    assert np.all(np.isfinite(u))


@pytest.mark.parametrize("bad", [[0], [5], [0, 1, 2, 3, 4, 5]])
def test_own_margin_of_a_nan_velocity_is_no_margin(scn, team, state, bad):
    """A NaN velocity error has no margin (``-inf``), like a NaN edge error
    (``envelopes.edge_margins``) and as ``closed_loop._own_margins`` maps a NaN margin;
    it must not read as a healthy envelope."""
    p, q, v, w = state
    params = ppc_mod.pack(scn)
    x = team.x(p, q, v, w)
    mem = team.init(params, x)
    assert np.all(team.margins(params, x, 0.2, mem) > 0)
    vel = np.concatenate([v, w], axis=1)
    vel[3, bad] = np.nan
    m = team.margins(params, team.x(p, q, vel[:, :3], vel[:, 3:]), 0.2, mem)
    assert np.all(m[np.arange(scn.n_agents) != 3] > 0)
    assert m[3] == -np.inf, f"own margin {m[3]} with NaN velocity components {bad}"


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


# ---------------------------------------------------------------------- helpers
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


def _ppc_u(scn, team, x, t, rho_v0):
    u, held = team.act(ppc_mod.pack(scn), x, t, np.ascontiguousarray(rho_v0, dtype=float))
    return u, team.vdes(x, t)[0], held


def test_ppc_team_matches_paper_cascade(scn, team, state):
    """u = -Gamma rho_v^-1 r_v eps_v (eq:u) with v_des from the vector form (eq:vel_des)."""
    p, q, v, w = state
    t = 0.4
    vdes_n6 = unstacked(paper_vdes(scn, p, q, t), scn.n_agents)
    vel = np.concatenate([v, w], axis=1)
    rho_v0 = 2.0 * np.abs(vel - vdes_n6) + 3.0
    rho_v = rho_v_paper(scn, rho_v0, t)
    assert np.all(np.abs(vel - vdes_n6) / rho_v < 0.95)
    u_ref = u_hand(vel, vdes_n6, rho_v, scn.gamma[:, None])
    u, vdes, held = _ppc_u(scn, team, team.x(p, q, v, w), t, rho_v0)
    np.testing.assert_allclose(vdes, vdes_n6, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(held, 0.0)
    # the own margins (team_eval what=2): min_c 1 - |e_v| / rho_v per agent
    m = team.margins(ppc_mod.pack(scn), team.x(p, q, v, w), t, rho_v0)
    ref_m = np.min(1.0 - np.abs(vel - vdes_n6) / rho_v, axis=1)
    np.testing.assert_allclose(m, ref_m, rtol=1e-9, atol=1e-9)


def test_rho_v0_rule_bounds_initial_velocity_error(scn, team, state):
    p, q, v, w = state
    rho_v0 = team.init(ppc_mod.pack(scn), team.x(p, q, v, w), 0.0)
    e_v = np.concatenate([v, w], axis=1) - unstacked(paper_vdes(scn, p, q, 0.0), scn.n_agents)
    np.testing.assert_allclose(
        rho_v0, scn.rho_v0_gain * np.abs(e_v) + scn.rho_v0_offset, rtol=1e-10, atol=1e-10
    )
    assert np.all(rho_v0 > np.abs(e_v))
    # so at t = 0 every agent starts strictly inside its velocity envelope
    m = team.margins(ppc_mod.pack(scn), team.x(p, q, v, w), 0.0, rho_v0)
    assert np.all(m > 0)


def test_pack_values_and_rejections(scn):
    params = ppc_mod.pack(scn)
    a = params.agent
    assert a.shape == (scn.n_agents, ppc_mod.AGENT.width)
    np.testing.assert_array_equal(a[:, ppc_mod.AGENT.start("gamma")], scn.gamma)
    np.testing.assert_array_equal(a[:, ppc_mod.AGENT.start("l_v")], scn.l_v)
    rho_inf = a[:, ppc_mod.AGENT.slice("rho_inf")]
    np.testing.assert_array_equal(rho_inf[:, :3], np.repeat(scn.rho_v_inf[:, None], 3, 1))
    np.testing.assert_array_equal(rho_inf[:, 3:], np.repeat(scn.rho_omega_inf[:, None], 3, 1))
    assert (params.rho_v0_gain, params.rho_v0_offset) == (scn.rho_v0_gain, scn.rho_v0_offset)
    with pytest.raises(TypeError, match="k_p"):
        ppc_mod.pack(scn, k_p=1.0)
    with pytest.raises(TypeError, match="gain"):
        zero_mod.pack(scn, gain=1.0)


# ---------------------------------------------------------------------- 5. model-freeness
FORBIDDEN = ("mass", "inertia", "plant", "gust", "disturb", "bias", "grav", "noise", "sinus")
LAW_ARGS = ["ns", "view", "t", "params", "i", "mem"]


def _names(func):
    py = getattr(func, "py_func", func)
    return py.__name__, list(inspect.signature(py).parameters)


@pytest.mark.parametrize(
    "func",
    [
        ppc_mod.init,
        ppc_mod.act,
        ppc_mod.margin,
        ppc_mod.desired_velocity,
        ppc_mod.desired_velocities,
        grad_mod.init,
        grad_mod.act,
        grad_mod.margin,
        zero_mod.act,
        team_eval,
        act_rows,
    ],
)
def test_kernel_signatures_take_no_model(func):
    name, args = _names(func)
    assert args, "no parameters read"
    bad = [nm for nm in args if any(tok in nm.lower() for tok in FORBIDDEN)]
    assert not bad, f"{name} takes model arguments {bad}"


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_law_reads_only_the_local_view(name):
    # the interface of controllers/base.py: nothing beyond the view, time, the
    # controller's own design record, the agent's index and its memory
    mod = CONTROLLERS[name].module
    assert _names(mod.init)[1] == LAW_ARGS
    assert _names(mod.margin)[1] == LAW_ARGS
    assert _names(mod.act)[1] == LAW_ARGS + ["u", "held"]
    fields = list(mod.Params._fields)
    bad = [f for f in fields if any(tok in f.lower() for tok in FORBIDDEN)]
    assert not bad, f"{name}.Params holds model fields {bad}"


def test_local_view_holds_no_model():
    assert LocalView._fields == ("slots", "own")
    for layout in (SLOT, OWN, ppc_mod.AGENT):
        bad = [f for f in layout.names if any(tok in f.lower() for tok in FORBIDDEN)]
        assert not bad, bad


def test_desired_velocities_signature():
    assert _names(ppc_mod.desired_velocities)[1] == ["x", "t", "setup", "w", "out"]
    assert _names(ppc_mod.desired_velocity)[1] == ["ns", "view"]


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
    # the packed controller parameters and the edges' design cannot see the model either
    for a, b in zip(ppc_mod.pack(heavy), ppc_mod.pack(scn), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pack_setup(heavy).design, pack_setup(scn).design)
    us, mems, plants = [], [], []
    for s, seed in ((scn, 0), (scn, 1), (heavy, 2)):
        sim = TeamSimulator(s)
        sim.reset([seed], initial=init)
        plants.append(sim.plant[0].copy())
        tm = Team(s)
        x = np.ascontiguousarray(sim.x[0])
        mem = tm.init(ppc_mod.pack(s), x)
        u, _ = tm.act(ppc_mod.pack(s), x, 0.0, mem)
        us.append(u)
        mems.append(mem)
    assert not np.allclose(plants[0], plants[1])
    assert not np.allclose(plants[0][:, 0], plants[2][:, 0])  # masses differ
    assert np.max(np.abs(us[0])) > 0.1
    for k in (1, 2):
        np.testing.assert_array_equal(mems[0], mems[k])
        np.testing.assert_array_equal(us[0], us[k])


# ---------------------------------------------------------------------- 6. locality
def _non_neighbour_pair(scn):
    for i in range(scn.n_agents):
        nb = set(scn.graph.neighbours(i))
        for j in range(scn.n_agents):
            if j != i and j not in nb:
                return i, j
    raise AssertionError("complete graph")


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_law_is_local(scn, team, state, name):
    p, q, v, w = state
    ctrl = controller(name)
    params = ctrl.pack(scn)
    mem = np.full((scn.n_agents, ctrl.mem_width), 20.0)
    t = 0.3
    u0, _ = team.act(params, team.x(p, q, v, w), t, mem)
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
            u1, _ = team.act(params, team.x(p2, q2, v2, w2), t, mem)
            np.testing.assert_allclose(u1[i], u0[i], rtol=0, atol=1e-15)
            if name != "zero":
                assert not np.allclose(u1[j], u0[j])  # the perturbation did something
            checked += 1
    assert checked > 0


def test_law_ignores_neighbour_velocities_but_not_positions(scn, team, state):
    p, q, v, w = state
    rho_v0 = np.full((scn.n_agents, 6), 20.0)
    i = int(np.argmax(scn.graph.degree))
    j = scn.graph.neighbours(i)[0]
    u0, _, _ = _ppc_u(scn, team, team.x(p, q, v, w), 0.3, rho_v0)
    v2, w2 = v.copy(), w.copy()
    v2[j] += [1.0, -1.0, 0.3]
    w2[j] += [-0.4, 0.8, 0.2]
    u1, _, _ = _ppc_u(scn, team, team.x(p, q, v2, w2), 0.3, rho_v0)
    np.testing.assert_allclose(u1[i], u0[i], rtol=0, atol=1e-15)
    p2 = p.copy()
    p2[j] += [0.05, 0.0, 0.0]
    u2, _, _ = _ppc_u(scn, team, team.x(p2, q, v, w), 0.3, rho_v0)
    assert not np.allclose(u2[i], u0[i])


def test_memory_is_per_agent(scn, team, state):
    # agent i's law reads its own memory row only
    p, q, v, w = state
    x = team.x(p, q, v, w)
    params = ppc_mod.pack(scn)
    mem = team.init(params, x)
    u0, _ = team.act(params, x, 0.4, mem)
    mem2 = mem.copy()
    mem2[2] *= 1.5
    u1, _ = team.act(params, x, 0.4, mem2)
    np.testing.assert_array_equal(np.delete(u1, 2, axis=0), np.delete(u0, 2, axis=0))
    assert not np.allclose(u1[2], u0[2])


# ---------------------------------------------------------------------- 7. gradient baseline
def test_gradient_agent_law_hand_value():
    gains = grad_mod.Params(1.5, 2.0, 0.7, 0.4, 9.81 * 1.5)  # k_p, k_v, k_q, k_w, m_hat g
    rel = np.array([[2.0, 1.0, 0.0], [0.0, -1.0, 1.5]])
    eq_seen = np.array([[0.1, -0.2, 0.3], [-0.05, 0.15, 0.4]])
    d2 = np.array([4.0, 2.25])
    v = np.array([0.3, -0.1, 0.2, 0.5, -0.6, 0.1])
    phi, theta = 0.3, -0.4
    # the slots' e_p entries are garbage: the baseline computes e_p from rel_p and d2
    slots = [dict(rel=rel[s], eq=eq_seen[s], d2=d2[s], e_p=77.0) for s in range(2)]
    ns, view = make_view(slots, vel=v, euler=(phi, theta, 2.0))  # third slot unused
    u = np.full(6, np.nan)
    held = np.zeros(3)
    _law_act(ns, view, 0.0, gains, 0, np.zeros(0), u, held)
    # e_p: 5 - 4 = 1 and 3.25 - 2.25 = 1
    a = 1.0 * rel[0] + 1.0 * rel[1]  # (2, 0, 1.5)
    f = -1.5 * a - 2.0 * v[:3] + np.array([0.0, 0.0, 9.81 * 1.5])
    b = eq_seen[0] + eq_seen[1]
    tau = -0.7 * np.linalg.inv(jq_paper(phi, theta)) @ b - 0.4 * v[3:]
    np.testing.assert_allclose(u[:3], f, rtol=1e-13)
    np.testing.assert_allclose(u[3:], tau, rtol=1e-12, atol=1e-14)
    # by hand for the force: (-3 - 0.6, 0 + 0.2, -2.25 - 0.4 + 14.715)
    np.testing.assert_allclose(u[:3], [-3.6, 0.2, 12.065], rtol=1e-13)
    np.testing.assert_array_equal(held, 0.0)  # no envelope, nothing held
    assert _law_margin(ns, view, 0.0, gains, 0, np.zeros(0)) == np.inf


def test_gradient_team_matches_incidence_form(scn, team, state):
    p, q, v, w = state
    gains = grad_mod.pack(scn, k_p=0.8, k_q=1.3)
    u, held = team.act(gains, team.x(p, q, v, w), 0.0, np.zeros((scn.n_agents, 0)))
    np.testing.assert_array_equal(held, 0.0)
    e_p, e_q = edge_errors(scn, p, q)
    D = incidence_by_hand(scn.n_agents, np.asarray(scn.edges))
    tails, heads = scn.edges[:, 0], scn.edges[:, 1]
    m_hat = 0.5 * (scn.mass[0] + scn.mass[1])
    k_v, k_w = grad_mod.DEFAULTS["k_v"], grad_mod.DEFAULTS["k_w"]
    for i in range(scn.n_agents):
        f = -0.8 * sum(D[i, k] * e_p[k] * (p[tails[k]] - p[heads[k]]) for k in range(scn.n_edges))
        f = f - k_v * v[i] + np.array([0.0, 0.0, m_hat * scn.gravity])
        s = sum(D[i, k] * e_q[k] for k in range(scn.n_edges))
        tau = -1.3 * jq_inv_closed(q[i, 0], q[i, 1]) @ s - k_w * w[i]
        np.testing.assert_allclose(u[i, :3], f, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(u[i, 3:], tau, rtol=1e-11, atol=1e-11)
    # no envelope of its own: infinite margins; time does not enter
    m = team.margins(gains, team.x(p, q, v, w), 0.0, np.zeros((scn.n_agents, 0)))
    assert np.all(m == np.inf)
    u_late, _ = team.act(gains, team.x(p, q, v, w), 3.0, np.zeros((scn.n_agents, 0)))
    np.testing.assert_array_equal(u_late, u)


def test_pack_gains_values_and_rejections(scn):
    g = grad_mod.pack(scn, k_v=3.0)
    m_hat = 0.5 * (scn.mass[0] + scn.mass[1])
    d = grad_mod.DEFAULTS
    np.testing.assert_allclose(
        tuple(g), [d["k_p"], 3.0, d["k_q"], d["k_w"], m_hat * scn.gravity], rtol=1e-15
    )
    assert g.mg == pytest.approx(m_hat * scn.gravity, rel=1e-15)
    with pytest.raises(TypeError, match="k_x"):
        grad_mod.pack(scn, k_x=1.0)
    with pytest.raises(TypeError):
        grad_mod.pack(scn, kp=1.0)
    with pytest.raises(ValueError, match="k_q"):
        grad_mod.pack(scn, k_q=-0.1)
    with pytest.raises(ValueError, match="k_p"):
        grad_mod.pack(scn, k_p=float("nan"))
    assert grad_mod.pack(scn, k_w=0.0).k_w == 0.0  # zero is allowed


# ---------------------------------------------------------------------- 8. the registry
def test_registry_lists_the_controllers():
    assert names() == tuple(CONTROLLERS)
    assert set(CONTROLLERS) == {"ppc", "ppc_sd", "gradient", "zero"}
    assert CONTROLLERS["ppc"].own_envelope and CONTROLLERS["ppc_sd"].own_envelope
    assert not CONTROLLERS["gradient"].own_envelope and not CONTROLLERS["zero"].own_envelope
    assert controller("ppc").mem_width == 6
    assert controller("ppc_sd").mem_width == 13
    assert controller("gradient").mem_width == 0 and controller("zero").mem_width == 0
    with pytest.raises(ValueError, match="gradient"):
        controller("pid")


def test_zero_law_is_zero(scn, team, state):
    p, q, v, w = state
    params = zero_mod.pack(scn)
    u, held = team.act(params, team.x(p, q, v, w), 0.5, np.zeros((scn.n_agents, 0)))
    np.testing.assert_array_equal(u, 0.0)
    np.testing.assert_array_equal(held, 0.0)
    m = team.margins(params, team.x(p, q, v, w), 0.5, np.zeros((scn.n_agents, 0)))
    assert np.all(m == np.inf)
