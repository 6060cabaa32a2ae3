"""The disturbed rigid-body team (ppc_marl.core.dynamics) against independent truth.

Model under test (DESIGN.md, the paper's ``eq:system``), per agent::

    p_dot = v,  q_dot = J_q(q) omega (integrated as a quaternion),
    m v_dot = f - m g e_z - w_f,  I omega_dot + omega x I omega = tau - w_tau,
    w = A sin(omega_c t) (a1 (p, q) - a2 (v, omega)) + gust + bias.

References: conservation laws, closed forms, a hand computation of the right-hand side,
and scipy's DOP853 on an independently written Euler-angle model.

The integrator under test is the package's physics step: the fixed RK4 step with the
action held, then the quaternions renormalized, that the compiled closed loop takes
(``TeamSimulator.advance(method="zoh")``; the package has no separate open-loop step). A
constant action ``u`` is applied through the ``"zero"`` controller with ``u`` moved into
the constant bias (``f - w_bias = 0 - (w_bias - f)``), the team's parameter rows and the
held gust written into the simulator's records.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rotations import hamilton, quat_matrix, r_zyx, rx, ry, rz
from scipy.integrate import solve_ivp

import ppc_marl
from ppc_marl.core.dynamics import (
    angular_momentum_inertial,
    gust_update,
    kinetic_energy,
    pack_state,
    rhs_at_time,
    sinusoid_factors,
    unpack_state,
)
from ppc_marl.core.kinematics import wrap_angle
from ppc_marl.core.records import NX, PLANT
from ppc_marl.rollout.simulator import TeamSimulator

PI = math.pi
G = 9.81
#: Columns of a team's plant rows, as documented: mass, inertia (3), A, omega_c, a1, a2,
#: bias (6), gust sigma.
NP = 15
BIAS = slice(8, 14)
SIGMA = 14


# ----------------------------------------------------------------------------- references
AXIS_ROT = (rx, ry, rz)


def quat_ref(phi, theta, psi):
    """Quaternion of Rz(psi) Ry(theta) Rx(phi) as a product of axis quaternions."""
    qx = np.array([math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0])
    qy = np.array([math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0])
    qz = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
    return hamilton(hamilton(qz, qy), qx)


def jq_ref(phi, theta):
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def make_state(p, e, v, w):
    """(N, NX) state built without the package's quaternion code."""
    p, e, v, w = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (p, e, v, w))
    x = np.empty((p.shape[0], NX))
    x[:, 0:3] = p
    x[:, 3:7] = [quat_ref(*ei) for ei in e]
    x[:, 7:10] = v
    x[:, 10:13] = w
    return x


def make_par(m, inertia, a=0.0, omega_c=0.0, a1=0.0, a2=0.0, bias=None, sigma=0.0):
    """One agent's plant row, in the documented column order."""
    par = np.zeros(NP)
    par[0] = m
    par[1:4] = inertia
    par[4:8] = a, omega_c, a1, a2
    if bias is not None:
        par[BIAS] = bias
    par[SIGMA] = sigma
    return par


def integrate(x, u, par, gust, gravity, dt, n, callback=None):
    """``n`` package physics steps of ``dt`` from ``t = 0`` with ``u`` (N, 6) held, in place.

    One control period of one step each, the ``"zero"`` controller and ``u`` folded into
    the bias (see the module docstring); gusts off, so the given one stays held. A
    scenario has at least two agents: a one-agent team gets a non-interacting copy of its
    agent. ``callback(k, x_k)`` sees the state after step ``k`` (as the loop recorded it).
    """
    n_ag = x.shape[0]
    rows = np.r_[np.arange(n_ag), np.zeros(max(0, 2 - n_ag), dtype=int)]
    scn = ppc_marl.random_tree_scenario(
        len(rows), seed=0, gravity=gravity, dt=dt, control_period=dt, gust_sigma=0.0, gust_clip=0.0
    )
    sim = TeamSimulator(scn, 1)
    sim.reset([0])
    plant = np.array(par, dtype=float)[rows]
    plant[:, BIAS] -= np.asarray(u, dtype=float)[rows]
    sim.plant[0] = plant
    sim.gust[0] = np.asarray(gust, dtype=float)[rows]
    sim.x[0] = x[rows]
    rec = sim.advance(n, "zero", "zoh", record_every=1)
    stats = sim.stats(0)
    assert stats["steps"] == n and not stats["diverged"]
    np.testing.assert_array_equal(rec.u, 0.0)
    np.testing.assert_array_equal(sim.gust[0], np.asarray(gust, dtype=float)[rows])
    np.testing.assert_allclose(rec.t[:, 0], np.arange(n + 1) * dt, rtol=1e-15, atol=0)
    if callback is not None:
        for k in range(1, n + 1):
            callback(k, rec.x[k, 0, :n_ag].copy())
    x[:] = sim.x[0, :n_ag]
    return x


def test_plant_rows_have_the_documented_columns():
    assert PLANT.width == NP
    assert PLANT.names == ("mass", "inertia", "amp", "freq", "a1", "a2", "bias", "gust_sigma")
    starts = PLANT.start(*PLANT.names)
    assert starts == (0, 1, 4, 5, 6, 7, BIAS.start, SIGMA)
    assert PLANT.slice("bias") == BIAS


# ------------------------------------------------------------------------ right-hand side
def test_rhs_hand_computation():
    """One disturbed agent and one undisturbed agent, every component worked out by hand."""
    t = 0.7
    e = (0.3, -0.2, 0.5)
    p, v, w = (1.0, -2.0, 0.5), (0.4, -0.3, 0.2), (0.6, -0.8, 1.1)
    x = make_state([p, p], [e, e], [v, v], [w, w])
    m, inertia = 1.5, np.array([0.5, 0.8, 1.2])
    amp, omega_c, a1, a2 = 0.9, 1.7, 0.6, 0.35
    bias = np.array([0.1, -0.2, 0.3, -0.05, 0.07, 0.02])
    par = np.array(
        [make_par(m, inertia, amp, omega_c, a1, a2, bias), make_par(m, inertia, bias=bias)]
    )
    gust = np.array([[0.02, -0.01, 0.03, 0.015, -0.025, 0.005]] * 2)
    u = np.array([[1.0, 2.0, 20.0, 0.3, -0.4, 0.5]] * 2)
    out = np.full((2, NX), np.nan)
    rhs_at_time(x, u, t, par, gust, G, out)
    assert np.all(np.isfinite(out))

    s = amp * math.sin(omega_c * t)
    factors = np.full(2, np.nan)
    sinusoid_factors(par, t, factors)
    np.testing.assert_allclose(factors, [s, 0.0], rtol=1e-15, atol=0)
    w_sin = s * (a1 * np.r_[p, e] - a2 * np.r_[v, w])
    ix, iy, iz = inertia
    wx, wy, wz = w
    gyro = np.array([(iz - iy) * wy * wz, (ix - iz) * wz * wx, (iy - ix) * wx * wy])
    quat = x[0, 3:7]
    quat_dot = 0.5 * np.array(
        [
            -quat[1] * wx - quat[2] * wy - quat[3] * wz,
            quat[0] * wx + quat[2] * wz - quat[3] * wy,
            quat[0] * wy + quat[3] * wx - quat[1] * wz,
            quat[0] * wz + quat[1] * wy - quat[2] * wx,
        ]
    )
    for i, dist in ((0, w_sin + gust[0] + bias), (1, gust[1] + bias)):
        np.testing.assert_allclose(out[i, 0:3], v, rtol=0, atol=1e-15)
        np.testing.assert_allclose(out[i, 3:7], quat_dot, rtol=0, atol=1e-15)
        v_dot = (u[i, :3] - dist[:3]) / m - np.array([0.0, 0.0, G])
        np.testing.assert_allclose(out[i, 7:10], v_dot, rtol=1e-13, atol=1e-14)
        omega_dot = (u[i, 3:] - dist[3:] - gyro) / inertia
        np.testing.assert_allclose(out[i, 10:13], omega_dot, rtol=1e-13, atol=1e-14)
    # the sinusoid acted on agent 0 only, and by a visible amount
    assert np.abs(out[0, 7:] - out[1, 7:]).max() > 1e-2


def reference_rhs_euler(t, y, u, par, gust, gravity):
    """Independent model on (p, Euler q, v, omega) per agent, flattened (N * 12)."""
    n = par.shape[0]
    y = y.reshape(n, 12)
    out = np.empty_like(y)
    for i in range(n):
        m, inertia = par[i, 0], par[i, 1:4]
        amp, omega_c, a1, a2 = par[i, 4:8]
        p, e, v, w = y[i, :3], y[i, 3:6], y[i, 6:9], y[i, 9:]
        dist = amp * math.sin(omega_c * t) * (a1 * np.r_[p, e] - a2 * np.r_[v, w])
        dist = dist + gust[i] + par[i, BIAS]
        out[i, :3] = v
        out[i, 3:6] = jq_ref(e[0], e[1]) @ w
        out[i, 6:9] = (u[i, :3] - dist[:3]) / m - np.array([0.0, 0.0, gravity])
        out[i, 9:] = (u[i, 3:] - dist[3:] - np.cross(w, inertia * w)) / inertia
    return out.ravel()


def test_rhs_matches_reference_at_random_states():
    rng = np.random.default_rng(20)
    n = 6
    e = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-3, 3, n)])
    p, v, w = rng.normal(size=(3, n, 3))
    x = make_state(p, e, v, w)
    par = np.column_stack(
        [
            rng.uniform(0.2, 2.0, n),
            rng.uniform(0.2, 2.0, (n, 3)),
            rng.uniform(0, 1, (n, 4)),
            rng.uniform(-0.5, 0.5, (n, 6)),
            rng.uniform(0, 1, n),  # gust sigma: not part of the right-hand side
        ]
    )
    assert par.shape == (n, NP)
    gust = rng.uniform(-0.3, 0.3, (n, 6))
    u = rng.normal(size=(n, 6)) * 3
    t = 1.234
    out = np.empty((n, NX))
    rhs_at_time(x, u, t, par, gust, G, out)
    ref = reference_rhs_euler(t, np.c_[p, e, v, w].ravel(), u, par, gust, G).reshape(n, 12)
    np.testing.assert_allclose(out[:, 0:3], ref[:, 0:3], atol=1e-14)
    np.testing.assert_allclose(out[:, 7:13], ref[:, 6:12], rtol=1e-12, atol=1e-12)
    for i in range(n):  # quaternion rate is 0.5 q (x) (0, omega)
        np.testing.assert_allclose(
            out[i, 3:7], 0.5 * hamilton(x[i, 3:7], np.r_[0.0, w[i]]), atol=1e-15
        )


# --------------------------------------------------------------------- conservation laws
def test_torque_free_asymmetric_body_conserves_energy_and_angular_momentum():
    """Tumbling near the intermediate axis (Dzhanibekov): omega changes a lot, yet
    kinetic energy and the inertial-frame spin angular momentum R I omega do not."""
    par = np.array([make_par(1.5, [0.4, 0.7, 1.0]), make_par(0.8, [1.3, 0.6, 0.9])])
    p0 = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 3.0]])
    v0 = np.array([[0.2, -0.1, 0.3], [-0.4, 0.5, 0.1]])
    w0 = np.array([[0.05, 2.0, 0.1], [1.1, -0.7, 1.6]])
    x = make_state(p0, [[0.3, -0.5, 1.0], [-1.2, 0.4, 2.5]], v0, w0)
    u = np.zeros((2, 6))
    gust = np.zeros((2, 6))
    mass, inertia = par[:, 0], par[:, 1:4]
    e0 = kinetic_energy(x, mass, inertia)
    l0 = angular_momentum_inertial(x, inertia)
    dt, n = 1e-3, 4000
    omegas = []
    e_dev = np.zeros(2)
    l_dev = np.zeros(2)

    def check(k, xx):
        nonlocal e_dev, l_dev
        if k % 50 == 0:
            e_dev = np.maximum(e_dev, np.abs(kinetic_energy(xx, mass, inertia) / e0 - 1.0))
            dl = np.linalg.norm(angular_momentum_inertial(xx, inertia) - l0, axis=1)
            l_dev = np.maximum(l_dev, dl / np.linalg.norm(l0, axis=1))
            omegas.append(xx[:, 10:13].copy())

    integrate(x, u, par, gust, 0.0, dt, n, callback=check)
    assert np.all(e_dev < 1e-8), e_dev
    assert np.all(l_dev < 1e-8), l_dev
    # linear motion: uniform
    np.testing.assert_allclose(x[:, 7:10], v0, atol=1e-13)
    np.testing.assert_allclose(x[:, 0:3], p0 + v0 * n * dt, atol=1e-11)
    # non-trivial rotational motion (the body frame omega swung around)
    omegas = np.array(omegas)
    assert np.ptp(omegas[:, 0, :], axis=0).max() > 1.0
    assert np.ptp(omegas[:, 1, :], axis=0).max() > 0.3


def test_kinetic_energy_and_angular_momentum_formulas():
    rng = np.random.default_rng(21)
    b, n = 3, 4
    q = rng.normal(size=(b, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    x = np.concatenate([rng.normal(size=(b, n, 3)), q, rng.normal(size=(b, n, 6))], axis=-1)
    par = np.concatenate([rng.uniform(0.2, 2, (b, n, 4)), np.zeros((b, n, NP - 4))], axis=-1)
    ke = kinetic_energy(x, par[..., 0], par[..., 1:4])
    lam = angular_momentum_inertial(x, par[..., 1:4])
    assert ke.shape == (b, n) and lam.shape == (b, n, 3)
    for i in range(b):
        for j in range(n):
            m, inertia = par[i, j, 0], np.diag(par[i, j, 1:4])
            v, w = x[i, j, 7:10], x[i, j, 10:13]
            assert ke[i, j] == pytest.approx(0.5 * m * v @ v + 0.5 * w @ inertia @ w, rel=1e-14)
            ref = quat_matrix(x[i, j, 3:7]) @ inertia @ w
            np.testing.assert_allclose(lam[i, j], ref, atol=1e-14)


# -------------------------------------------------------------------------- closed forms
def test_free_fall_matches_closed_form():
    rng = np.random.default_rng(22)
    n = 3
    par = np.array([make_par(m, rng.uniform(0.3, 1.5, 3)) for m in (0.3, 1.0, 4.0)])
    p0 = rng.normal(size=(n, 3))
    v0 = rng.normal(size=(n, 3))
    x = make_state(p0, rng.uniform(-1, 1, (n, 3)), v0, rng.normal(size=(n, 3)))
    dt, steps = 0.01, 200
    integrate(x, np.zeros((n, 6)), par, np.zeros((n, 6)), G, dt, steps)
    t = dt * steps
    ez = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(x[:, 0:3], p0 + v0 * t - 0.5 * G * t * t * ez, atol=1e-11)
    np.testing.assert_allclose(x[:, 7:10], v0 - G * t * ez, atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_force_and_torque_about_a_principal_axis(axis):
    """No gyroscopic coupling when spinning about a principal axis: the translation is a
    parabola under f - bias - gust - m g e_z, and R(t) = R0 R_axis(alpha(t)) with
    alpha = w0 t + (tau - bias - gust) t^2 / (2 I)."""
    m, inertia = 1.7, np.array([0.4, 0.9, 1.3])
    bias = np.array([0.2, -0.3, 0.1, 0.0, 0.0, 0.0])
    bias[3 + axis] = 0.15
    gust = np.array([0.05, 0.1, -0.07, 0.0, 0.0, 0.0])
    gust[3 + axis] = -0.04
    par = make_par(m, inertia, bias=bias)[None]
    e0 = np.array([0.4, -0.6, 1.1])
    p0, v0 = np.array([1.0, 2.0, -1.0]), np.array([0.3, -0.2, 0.5])
    w0 = np.zeros(3)
    w0[axis] = 0.8
    u = np.array([[0.7, -1.2, m * G + 2.0, 0.0, 0.0, 0.0]])
    u[0, 3 + axis] = 0.45
    x = make_state(p0, e0, v0, w0)
    dt, steps = 1e-3, 2000
    integrate(x, u, par, gust[None], G, dt, steps)
    t = dt * steps
    acc = (u[0, :3] - bias[:3] - gust[:3]) / m - np.array([0.0, 0.0, G])
    alpha_dd = (u[0, 3 + axis] - bias[3 + axis] - gust[3 + axis]) / inertia[axis]
    alpha = w0[axis] * t + 0.5 * alpha_dd * t * t
    w_t = np.zeros(3)
    w_t[axis] = w0[axis] + alpha_dd * t
    np.testing.assert_allclose(x[0, 0:3], p0 + v0 * t + 0.5 * acc * t * t, atol=1e-10)
    np.testing.assert_allclose(x[0, 7:10], v0 + acc * t, atol=1e-12)
    np.testing.assert_allclose(x[0, 10:13], w_t, atol=1e-12)
    r_expected = r_zyx(*e0) @ AXIS_ROT[axis](alpha)
    np.testing.assert_allclose(quat_matrix(x[0, 3:7]), r_expected, atol=1e-10)
    assert abs(alpha) > 1.0  # it really turned


# ------------------------------------------------------------------ RK4 order vs DOP853
def test_rk4_is_fourth_order_against_solve_ivp():
    """Open loop with the paper's state-dependent sinusoid (A, omega_c, a1, a2 all nonzero),
    bias, a held gust, gravity and constant u; the reference is DOP853 (rtol = atol = 1e-12)
    on an independently written Euler-angle model. Angles stay off the branch cut of the
    wrapped Euler angles and away from theta = +-pi/2 on this interval."""
    par = np.array(
        [
            make_par(
                1.3, [0.4, 0.7, 1.1], 0.8, 1.3, 0.7, 0.4, [0.1, -0.2, 0.05, 0.03, -0.02, 0.04]
            ),
            make_par(
                0.6, [0.9, 0.3, 0.5], 0.5, 2.1, 0.9, 0.8, [-0.1, 0.15, -0.05, 0.02, 0.01, -0.03]
            ),
        ]
    )
    gust = np.array([[0.05, 0.02, -0.03, 0.01, 0.02, -0.01], [0.0, -0.04, 0.02, -0.02, 0.01, 0.03]])
    u = np.array(
        [[0.3, -0.2, 1.3 * G + 0.5, 0.2, -0.1, 0.15], [0.1, 0.2, 0.6 * G - 0.3, -0.05, 0.1, 0.02]]
    )
    p0 = np.array([[0.5, -1.0, 0.3], [1.2, 0.4, -0.6]])
    e0 = np.array([[0.2, -0.3, 0.4], [-0.4, 0.25, 0.5]])
    v0 = np.array([[0.3, 0.1, -0.2], [-0.2, 0.4, 0.1]])
    w0 = np.array([[0.3, -0.4, 0.5], [0.4, 0.3, -0.2]])
    t_end = 2.0
    sol = solve_ivp(
        reference_rhs_euler,
        (0.0, t_end),
        np.c_[p0, e0, v0, w0].ravel(),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        args=(u, par, gust, G),
    )
    assert sol.success
    ref = sol.y[:, -1].reshape(2, 12)
    assert np.abs(ref[:, 3:6]).max() < 2.5  # the premise of the comparison
    errors = []
    for steps in (25, 50, 100, 200):
        x = make_state(p0, e0, v0, w0)
        integrate(x, u, par, gust, G, t_end / steps, steps)
        p, q, v, w = unpack_state(x)
        dq = np.vectorize(wrap_angle)(q - ref[:, 3:6])
        err = max(
            np.abs(p - ref[:, 0:3]).max(),
            np.abs(dq).max(),
            np.abs(v - ref[:, 6:9]).max(),
            np.abs(w - ref[:, 9:12]).max(),
        )
        errors.append(err)
    errors = np.array(errors)
    orders = np.log2(errors[:-1] / errors[1:])
    assert np.all((orders > 3.5) & (orders < 4.5)), (errors, orders)
    assert errors[-1] < 1e-8


def test_rk4_step_keeps_quaternions_unit_at_coarse_steps():
    """RK4 alone lets |quat| drift at coarse steps; the physics step renormalizes after
    every step."""
    par = np.array([make_par(1.0, [0.3, 0.8, 1.4]), make_par(1.0, [1.0, 0.5, 0.2])])
    x = make_state(
        np.zeros((2, 3)),
        [[0.1, 0.2, 0.3], [-1.0, 0.5, 2.0]],
        np.zeros((2, 3)),
        [[3.0, -4.0, 2.5], [-5.0, 1.0, 3.0]],
    )
    integrate(x, np.zeros((2, 6)), par, np.zeros((2, 6)), G, 0.05, 400)
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(np.linalg.norm(x[:, 3:7], axis=1), 1.0, rtol=0, atol=1e-14)


# ------------------------------------------------------------------ Euler singularity
def test_integration_through_gimbal_lock_stays_finite_and_correct():
    """Agent 0 pitches over the top (theta passes +pi/2) about its principal y axis:
    R(t) = Ry(1.3 + w t) exactly. Agent 1 does the same under the full disturbance (its
    torque depends on the Euler angles, which jump there). Agent 2 tumbles through
    theta = -pi/2 under a torque."""
    w_pitch = 1.0
    par = np.array(
        [
            make_par(1.0, [0.5, 0.8, 1.1]),
            make_par(1.0, [0.5, 0.8, 1.1], 0.9, 1.5, 0.8, 0.6, np.full(6, 0.05)),
            make_par(0.7, [0.3, 0.6, 0.9], 0.4, 2.0, 0.5, 0.3),
        ]
    )
    x = make_state(
        np.zeros((3, 3)),
        [[0.0, 1.3, 0.0], [0.0, 1.3, 0.0], [0.2, -1.45, -0.3]],
        np.zeros((3, 3)),
        [[0.0, w_pitch, 0.0], [0.0, w_pitch, 0.0], [0.3, -1.2, 0.4]],
    )
    u = np.zeros((3, 6))
    u[2, 3:] = [0.1, -0.2, 0.05]
    gust = np.zeros((3, 6))
    gust[1] = 0.02
    dt, steps = 1e-3, 3000
    theta_max = [0.0]
    theta_min = [0.0]

    def check(k, xx):
        assert np.all(np.isfinite(xx)), f"non-finite state at step {k}"
        np.testing.assert_allclose(np.linalg.norm(xx[:, 3:7], axis=1), 1.0, atol=1e-12)
        _, q, _, _ = unpack_state(xx)
        assert np.all(np.isfinite(q))
        theta_max[0] = max(theta_max[0], q[0, 1])
        theta_min[0] = min(theta_min[0], q[2, 1])
        if k % 100 == 0:
            r_true = ry(1.3 + w_pitch * k * dt)
            np.testing.assert_allclose(quat_matrix(xx[0, 3:7]), r_true, atol=1e-9)
            if abs(math.cos(q[0, 1])) > 1e-3:  # Euler angles read back describe R
                np.testing.assert_allclose(r_zyx(*q[0]), r_true, atol=1e-9)

    integrate(x, u, par, gust, G, dt, steps, callback=check)
    assert theta_max[0] > PI / 2 - 1e-3  # it reached the singularity (and went over)
    assert theta_min[0] < -PI / 2 + 0.05


@pytest.mark.parametrize("theta", [PI / 2, -PI / 2])
def test_unpack_state_finite_exactly_at_gimbal_lock(theta):
    rng = np.random.default_rng(23)
    n = 5
    p, v, w = rng.normal(size=(3, n, 3))
    e = np.column_stack([rng.uniform(-3, 3, n), np.full(n, theta), rng.uniform(-3, 3, n)])
    x = pack_state(p, e, v, w)
    assert x.shape == (1, n, NX)
    pp, q, vv, ww = unpack_state(x)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(q[..., 1], theta, atol=1e-7)
    np.testing.assert_array_equal(pp[0], p)
    np.testing.assert_array_equal(vv[0], v)
    np.testing.assert_array_equal(ww[0], w)
    # the right-hand side there, with the Euler-angle-dependent disturbance on: finite
    par = np.tile(make_par(1.0, [0.5, 0.7, 0.9], 1.0, 1.0, 1.0, 1.0), (n, 1))
    out = np.empty((n, NX))
    rhs_at_time(x[0], np.zeros((n, 6)), 0.5, par, np.zeros((n, 6)), G, out)
    assert np.all(np.isfinite(out))


def test_pack_unpack_round_trip_and_shapes():
    rng = np.random.default_rng(24)
    b, n = 3, 4
    p, v, w = rng.normal(size=(3, b, n, 3))
    e = np.stack(
        [rng.uniform(-3, 3, (b, n)), rng.uniform(-1.5, 1.5, (b, n)), rng.uniform(-3, 3, (b, n))],
        axis=-1,
    )
    x = pack_state(p, e, v, w)
    assert x.shape == (b, n, NX)
    for i in range(b):
        for j in range(n):
            qq = x[i, j, 3:7]
            np.testing.assert_allclose(quat_matrix(qq), r_zyx(*e[i, j]), atol=1e-14)
    pp, q, vv, ww = unpack_state(x)
    np.testing.assert_allclose(q, e, atol=1e-11)
    np.testing.assert_array_equal(pp, p)
    np.testing.assert_array_equal(vv, v)
    np.testing.assert_array_equal(ww, w)
    # one team, unbatched
    _, q1, _, _ = unpack_state(x[1])
    np.testing.assert_allclose(q1, e[1], atol=1e-11)


# ---------------------------------------------------------------------------------- gust
def test_gust_update_is_the_exact_ou_step_and_clipped():
    rng = np.random.default_rng(25)
    n = 50
    sigma = rng.uniform(0.1, 2.0, n)
    decay = math.exp(-0.02 / 0.5)
    clip = 1.0
    g0 = rng.uniform(-clip, clip, (n, 6))
    noise = rng.standard_normal((n, 6)) * 3.0
    g = g0.copy()
    gust_update(g, sigma, decay, noise, clip)
    raw = decay * g0 + sigma[:, None] * math.sqrt(1 - decay**2) * noise
    np.testing.assert_allclose(g, np.clip(raw, -clip, clip), rtol=1e-14, atol=1e-15)
    assert np.any(np.abs(raw) > clip)  # the clip was exercised
    assert np.any(np.abs(raw) < clip)
    # many huge kicks: always within the clip
    for _ in range(200):
        gust_update(g, sigma, decay, rng.standard_normal((n, 6)) * 100.0, clip)
        assert np.abs(g).max() <= clip


def test_gust_update_without_noise_decays_geometrically():
    rng = np.random.default_rng(26)
    n = 4
    decay = 0.8
    g0 = rng.uniform(-0.9, 0.9, (n, 6))
    g = g0.copy()
    noise = rng.standard_normal((n, 6))  # ignored with sigma = 0
    for k in range(1, 31):
        gust_update(g, np.zeros(n), decay, noise, 1.0)
        np.testing.assert_allclose(g, g0 * decay**k, rtol=1e-12, atol=1e-300)


def test_gust_stationary_variance_is_sigma_squared():
    rng = np.random.default_rng(27)
    n = 2000
    sigma = np.full(n, 0.4)
    decay = 0.9
    g = np.zeros((n, 6))
    for _ in range(150):  # decay^300 ~ 2e-14: stationary
        gust_update(g, sigma, decay, rng.standard_normal((n, 6)), 100.0)
    var = g.var()
    assert var == pytest.approx(0.16, rel=0.05)
    assert abs(g.mean()) < 0.02


# ------------------------------------------------------------------------ team parameters
# Drawn at every episode start (``TeamSimulator.reset``) into the plant rows.
DISTINCT_RANGES = dict(
    n_agents=5,
    mass=(1.0, 1.1),
    inertia=(2.0, 2.1),
    sinusoid_amplitude=(3.0, 3.1),
    sinusoid_frequency=(4.0, 4.1),
    sinusoid_a1=(5.0, 5.1),
    sinusoid_a2=(6.0, 6.1),
    bias=(7.0, 7.1),
    gust_sigma=(8.0, 8.1),
    gravity=3.5,
    gust_tau=0.7,
    gust_clip=9.0,
)


def _distinct_ranges(**overrides):
    return ppc_marl.load_scenario("default", **{**DISTINCT_RANGES, **overrides})


def _episode_starts(scn, seeds):
    sim = TeamSimulator(scn, len(seeds))
    sim.reset(seeds)
    return sim


def _check_within(sim, scn, batch):
    n = scn.n_agents
    par = sim.plant
    assert par.shape == (batch, n, NP)
    assert sim.gust.shape == (batch, n, 6)

    def within(a, rng_):
        lo, hi = rng_
        return np.all((a >= lo) & (a <= hi))

    assert within(par[..., 0], scn.mass)
    assert within(par[..., 1:4], scn.inertia)
    assert within(par[..., 4], scn.sinusoid_amplitude)
    assert within(par[..., 5], scn.sinusoid_frequency)
    assert within(par[..., 6], scn.sinusoid_a1)
    assert within(par[..., 7], scn.sinusoid_a2)
    assert within(np.abs(par[..., BIAS]), scn.bias)
    assert within(par[..., SIGMA], scn.gust_sigma)
    physics = sim.setup.physics
    assert physics.gravity == scn.gravity
    assert physics.gust_clip == scn.gust_clip
    if scn.gust_sigma[1] > 0:
        assert physics.gust_decay == pytest.approx(math.exp(-scn.control_period / scn.gust_tau))
    else:
        assert physics.gust_decay < 0  # gusts off
    assert np.abs(sim.gust).max() <= scn.gust_clip
    np.testing.assert_array_equal(PLANT.get(par, "mass"), par[..., 0])
    np.testing.assert_array_equal(PLANT.get(par, "inertia"), par[..., 1:4])


def test_team_parameters_sample_maps_each_range_to_its_column():
    scn = _distinct_ranges()
    sim = _episode_starts(scn, list(range(30, 70)))
    _check_within(sim, scn, 40)
    bias = sim.plant[..., BIAS]
    assert (bias > 0).any() and (bias < 0).any()  # symmetric sign draw
    frac_pos = (bias > 0).mean()
    assert 0.4 < frac_pos < 0.6
    # spread over the ranges, not a constant
    assert np.ptp(sim.plant[..., 0]) > 0.05 and np.ptp(sim.plant[..., 1:4]) > 0.05


@pytest.mark.parametrize("name", ["default", "paper_n4"])
def test_team_parameters_sample_within_scenario_ranges(name):
    scn = ppc_marl.load_scenario(name)
    sim = _episode_starts(scn, list(range(31, 31 + 64)))
    _check_within(sim, scn, 64)


def test_team_parameters_sample_is_deterministic_for_a_seed():
    scn = _distinct_ranges()
    a = _episode_starts(scn, [5, 6, 5])
    b = _episode_starts(scn, [5, 5, 5])
    for k in (0, 2):
        np.testing.assert_array_equal(a.plant[k], b.plant[0])
        np.testing.assert_array_equal(a.gust[k], b.gust[0])
        np.testing.assert_array_equal(a.x[k], b.x[0])
    np.testing.assert_array_equal(b.plant[1], b.plant[0])
    assert not np.array_equal(a.plant[1], a.plant[0])
    assert not np.array_equal(a.gust[1], a.gust[0])
    assert a.gust.shape == (3, 5, 6)
    assert np.abs(a.gust).max() <= scn.gust_clip
    assert np.any(a.gust != 0)


def test_team_parameters_are_the_documented_draws_of_the_seeds_generator():
    """paper_n4 gives its formation, so an episode's first draws from
    ``np.random.default_rng(seed)`` are the plant's: uniform in each range, field after
    field over the agents (mass, inertia x 3, A, omega_c, a1, a2, bias magnitudes x 6),
    then the bias signs (a fair bit each, 0: negative), the gust sigmas, and the initial
    gust ``clip(sigma z)``, z standard normal per agent and component."""
    scn = ppc_marl.load_scenario("paper_n4", gust_sigma=(0.1, 0.3), gust_clip=0.25)
    n = scn.n_agents
    seeds = [0, 7, 2024]
    sim = _episode_starts(scn, seeds)
    for b, seed in enumerate(seeds):
        rng = np.random.default_rng(seed)
        cols = [
            rng.uniform(*scn.mass, n),
            rng.uniform(*scn.inertia, (n, 3)),
            rng.uniform(*scn.sinusoid_amplitude, n),
            rng.uniform(*scn.sinusoid_frequency, n),
            rng.uniform(*scn.sinusoid_a1, n),
            rng.uniform(*scn.sinusoid_a2, n),
        ]
        bias = rng.uniform(*scn.bias, (n, 6))
        sign = rng.integers(0, 2, (n, 6), dtype=np.uint32)
        sigma = rng.uniform(*scn.gust_sigma, n)
        gust = np.clip(sigma[:, None] * rng.standard_normal((n, 6)), -0.25, 0.25)
        ref = np.column_stack([*cols, np.where(sign == 0, -bias, bias), sigma])
        np.testing.assert_array_equal(sim.plant[b], ref)
        np.testing.assert_array_equal(sim.gust[b], gust)
    assert np.any(np.abs(sim.gust) == 0.25) and np.any(np.abs(sim.gust) < 0.25)


def test_initial_gust_is_clipped_and_scaled_by_sigma():
    scn = _distinct_ranges(gust_clip=0.5)  # sigma ~ 8: nearly every draw clips
    sim = _episode_starts(scn, list(range(8, 28)))
    g = sim.gust
    assert np.abs(g).max() <= 0.5
    assert np.mean(np.abs(g) == 0.5) > 0.9
    # no gust at all without a gust sigma
    zero = _episode_starts(_distinct_ranges(gust_sigma=0.0), list(range(8, 28)))
    np.testing.assert_array_equal(zero.gust, 0.0)
    np.testing.assert_array_equal(zero.plant[..., SIGMA], 0.0)
