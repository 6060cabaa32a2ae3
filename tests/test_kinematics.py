"""Attitude kinematics (ppc_marl.core.kinematics) against independent truth.

Conventions under test (DESIGN.md): ZYX Euler angles ``q = (phi, theta, psi)``,
``R = Rz(psi) Ry(theta) Rx(phi)`` body to inertial, body-frame angular velocity
``omega`` with ``q_dot = J_q(q) omega``, scalar-first unit quaternions and angles
wrapped to (-pi, pi].

Every reference here is built from scratch in numpy (elementary rotations, the
standard quaternion-to-matrix formula, scipy's matrix exponential, finite differences);
nothing is compared with numbers the package produced earlier.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rotations import hamilton, quat_matrix, r_zyx
from scipy.linalg import expm

from ppc_marl.core.kinematics import (
    euler_from_quat,
    jq,
    jq_inv,
    jq_inv_apply,
    quat_derivative,
    quat_from_euler,
    rotation_matrix,
    wrap_angle,
    wrap_angles,
)

PI = math.pi


# ----------------------------------------------------------------------------- references


def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(s):
    return np.array([s[2, 1] - s[1, 2], s[0, 2] - s[2, 0], s[1, 0] - s[0, 1]]) / 2.0


def matrix_quat(r):
    """Unit quaternion (w >= 0 branch not enforced) of a rotation matrix (Shepperd)."""
    tr = np.trace(r)
    cands = [tr, r[0, 0], r[1, 1], r[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return np.array(q)


def random_unit_quats(rng, n):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_euler(rng, n, theta_max=1.4):
    return np.column_stack(
        [
            rng.uniform(-PI, PI, n),
            rng.uniform(-theta_max, theta_max, n),
            rng.uniform(-PI, PI, n),
        ]
    )


# ------------------------------------------------------------------------ rotation matrix
def test_rotation_matrix_is_rz_ry_rx_and_orthonormal():
    rng = np.random.default_rng(0)
    for phi, theta, psi in random_euler(rng, 50, theta_max=PI / 2):
        r = rotation_matrix(phi, theta, psi)
        np.testing.assert_allclose(r, r_zyx(phi, theta, psi), atol=1e-14)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-14)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-13)


# ------------------------------------------------------------------------------------ J_q
def test_jq_maps_body_frame_rates_to_euler_rates():
    """dR/dt along q_dot = J_q(q) omega is R skew(omega): omega is the BODY-frame rate."""
    rng = np.random.default_rng(1)
    h = 1e-6
    for (phi, theta, psi), w in zip(
        random_euler(rng, 40), rng.uniform(-2, 2, (40, 3)), strict=True
    ):
        q = np.array([phi, theta, psi])
        qdot = jq(phi, theta) @ w
        r_plus = r_zyx(*(q + h * qdot))
        r_minus = r_zyx(*(q - h * qdot))
        rdot = (r_plus - r_minus) / (2 * h)
        r = r_zyx(*q)
        np.testing.assert_allclose(rdot, r @ skew(w), atol=1e-7)
        # ... and not the inertial-frame rate (guards against a frame mix-up)
        if np.linalg.norm(r @ skew(w) - skew(w) @ r) > 1e-3:
            assert np.abs(rdot - skew(w) @ r).max() > 1e-5


def test_jq_matches_paper_formula():
    rng = np.random.default_rng(2)
    for phi, theta, _ in random_euler(rng, 20):
        sf, cf = math.sin(phi), math.cos(phi)
        tt, ct = math.tan(theta), math.cos(theta)
        paper = np.array([[1, sf * tt, cf * tt], [0, cf, -sf], [0, sf / ct, cf / ct]])
        np.testing.assert_allclose(jq(phi, theta), paper, rtol=1e-14, atol=1e-14)
        # the paper's determinant 1 / cos(theta)
        assert np.linalg.det(jq(phi, theta)) == pytest.approx(1.0 / ct, rel=1e-10)


def test_jq_inv_is_the_inverse_of_jq():
    rng = np.random.default_rng(3)
    for phi, theta, _ in random_euler(rng, 50, theta_max=1.5):
        np.testing.assert_allclose(
            jq_inv(phi, theta), np.linalg.inv(jq(phi, theta)), rtol=1e-10, atol=1e-12
        )
        np.testing.assert_allclose(jq_inv(phi, theta) @ jq(phi, theta), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("theta", [PI / 2, -PI / 2, PI / 2 - 1e-9, -PI / 2 + 1e-12])
def test_jq_inv_bounded_at_and_near_the_singularity(theta):
    rng = np.random.default_rng(4)
    for phi in rng.uniform(-PI, PI, 20):
        m = jq_inv(phi, theta)
        assert np.all(np.isfinite(m))
        assert np.abs(m).max() <= 1.0 + 1e-15
        cf, sf, ct, s = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        closed = np.array([[1, 0, -s], [0, cf, sf * ct], [0, -sf, cf * ct]])
        np.testing.assert_allclose(m, closed, atol=1e-15)


@pytest.mark.parametrize("theta_kind", ["random", "plus_lock", "minus_lock"])
def test_jq_inv_maps_euler_rates_to_body_rates_everywhere(theta_kind):
    """omega = vee(R^T dR/dt) from finite differences, valid at theta = +-pi/2 too."""
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(30):
        phi, psi = rng.uniform(-PI, PI, 2)
        theta = {"random": rng.uniform(-1.5, 1.5), "plus_lock": PI / 2, "minus_lock": -PI / 2}[
            theta_kind
        ]
        q = np.array([phi, theta, psi])
        qdot = rng.uniform(-2, 2, 3)
        rdot = (r_zyx(*(q + h * qdot)) - r_zyx(*(q - h * qdot))) / (2 * h)
        omega_true = vee(r_zyx(*q).T @ rdot)
        np.testing.assert_allclose(jq_inv(phi, theta) @ qdot, omega_true, atol=1e-8)
        # the matrix-free form used by the compiled loop: the same map, as a tuple
        np.testing.assert_allclose(jq_inv_apply(phi, theta, *qdot), omega_true, atol=1e-8)


def test_jq_inv_apply_is_the_inverse_of_jq_applied_to_a_vector():
    rng = np.random.default_rng(13)
    for phi, theta, _ in random_euler(rng, 50, theta_max=1.5):
        b = rng.uniform(-3, 3, 3)
        out = jq_inv_apply(phi, theta, *b)
        assert isinstance(out, tuple) and len(out) == 3
        np.testing.assert_allclose(out, np.linalg.solve(jq(phi, theta), b), rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------- quaternions
def quat_of(phi, theta, psi) -> np.ndarray:
    """``quat_from_euler`` (a 4-tuple ``(w, x, y, z)``) as an array."""
    q = quat_from_euler(phi, theta, psi)
    assert isinstance(q, tuple) and len(q) == 4
    return np.array(q)


def test_quat_from_euler_is_unit_and_matches_rotation_matrix():
    rng = np.random.default_rng(6)
    for phi, theta, psi in random_euler(rng, 100, theta_max=PI / 2):
        q = quat_of(phi, theta, psi)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(quat_matrix(q), r_zyx(phi, theta, psi), atol=1e-14)


def test_euler_quat_round_trip():
    rng = np.random.default_rng(7)
    for e in random_euler(rng, 200, theta_max=1.5):
        q = quat_of(*e)
        back = np.array(euler_from_quat(*q))
        np.testing.assert_allclose(back, e, atol=1e-11)


def test_euler_from_arbitrary_quaternion_reconstructs_its_rotation():
    """Both hemispheres (q and -q are the same rotation), ranges of the ZYX convention."""
    rng = np.random.default_rng(8)
    for q in random_unit_quats(rng, 200):
        for qq in (q, -q):
            phi, theta, psi = euler_from_quat(*qq)
            assert -PI <= phi <= PI and -PI <= psi <= PI
            assert -PI / 2 <= theta <= PI / 2
            np.testing.assert_allclose(r_zyx(phi, theta, psi), quat_matrix(qq), atol=1e-10)


@pytest.mark.parametrize("theta", [PI / 2, -PI / 2])
def test_euler_from_quat_represents_the_attitude_at_gimbal_lock(theta):
    """At theta = +-pi/2 only phi -+ psi is defined, but the angles returned must still
    be *an* Euler triple of the quaternion's rotation (and finite)."""
    rng = np.random.default_rng(9)
    worst = 0.0
    for phi, psi in rng.uniform(-3.0, 3.0, (50, 2)):
        # the quaternion built independently as qz(psi) * qy(theta) * qx(phi)
        q = matrix_quat(r_zyx(phi, theta, psi))
        e = euler_from_quat(*q)
        assert np.all(np.isfinite(e))
        assert e[1] == pytest.approx(theta, abs=1e-6)
        worst = max(worst, np.abs(r_zyx(*e) - quat_matrix(q)).max())
    assert worst < 1e-6, f"Euler angles at gimbal lock off by {worst:.3g} in R"


def test_quat_derivative_matches_rotation_at_constant_body_rate():
    """R(t) = R0 expm(t skew(omega)); the derivative of its (continuous) quaternion at t=0."""
    rng = np.random.default_rng(10)
    h = 1e-5
    for q0, w in zip(random_unit_quats(rng, 40), rng.uniform(-3, 3, (40, 3)), strict=True):
        r0 = quat_matrix(q0)

        def quat_at(t, q0=q0, r0=r0, w=w):
            q = matrix_quat(r0 @ expm(t * skew(w)))
            return q if q @ q0 >= 0 else -q

        fd = (quat_at(h) - quat_at(-h)) / (2 * h)
        dq = np.array(quat_derivative(*q0, *w))
        np.testing.assert_allclose(dq, fd, atol=1e-8)
        # the same as the Hamilton product 0.5 q (x) (0, omega), and tangent to the sphere
        np.testing.assert_allclose(dq, 0.5 * hamilton(q0, np.r_[0.0, w]), atol=1e-15)
        assert abs(dq @ q0) < 1e-14


def test_quat_derivative_gives_the_euler_rate_relation():
    """d/dt euler_from_quat(quat) along quat_derivative equals J_q(q) omega."""
    rng = np.random.default_rng(11)
    h = 1e-6
    for e, w in zip(random_euler(rng, 40, theta_max=1.3), rng.uniform(-2, 2, (40, 3)), strict=True):
        e[0] = np.clip(e[0], -3.0, 3.0)  # stay off the atan2 branch cut of phi and psi
        e[2] = np.clip(e[2], -3.0, 3.0)
        q = quat_of(*e)
        dq = np.array(quat_derivative(*q, *w))

        def euler_at(s, q=q, dq=dq):
            qq = q + s * dq
            return np.array(euler_from_quat(*(qq / np.linalg.norm(qq))))

        fd = (euler_at(h) - euler_at(-h)) / (2 * h)
        np.testing.assert_allclose(fd, jq(e[0], e[1]) @ w, atol=1e-7)


# --------------------------------------------------------------------------------- wrap
@pytest.mark.parametrize(
    ("a", "expected"),
    [
        (0.0, 0.0),
        (PI, PI),
        (-PI, PI),
        (3 * PI, PI),
        (-3 * PI, PI),
        (5 * PI, PI),
        (-5 * PI, PI),
        (2 * PI, 0.0),
        (-2 * PI, 0.0),
        (PI / 2, PI / 2),
        (-PI / 2, -PI / 2),
        (1.5 * PI, -PI / 2),
        (-1.5 * PI, PI / 2),
        (7.0, 7.0 - 2 * PI),
        (-7.0, -7.0 + 2 * PI),
    ],
)
def test_wrap_angle_special_values(a, expected):
    w = wrap_angle(a)
    assert -PI < w <= PI
    assert w == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_just_past_the_ends():
    eps = 1e-9
    assert wrap_angle(PI + eps) == pytest.approx(-PI + eps, abs=1e-12)
    assert wrap_angle(-PI - eps) == pytest.approx(PI - eps, abs=1e-12)
    assert wrap_angle(PI - eps) == pytest.approx(PI - eps, abs=1e-15)
    assert wrap_angle(-PI + eps) == pytest.approx(-PI + eps, abs=1e-15)


def test_wrap_angle_random_against_remainder():
    rng = np.random.default_rng(12)
    for a in rng.uniform(-100.0, 100.0, 2000):
        ref = math.remainder(a, 2 * PI)  # in [-pi, pi]
        if abs(abs(ref) - PI) < 1e-9:
            continue
        w = wrap_angle(a)
        assert -PI < w <= PI
        assert w == pytest.approx(ref, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_wrap_angle_property(a):
    w = wrap_angle(a)
    assert -PI < w <= PI
    # same angle: a - w is a whole number of turns
    turns = (a - w) / (2 * PI)
    assert abs(turns - round(turns)) < 1e-11 * max(1.0, abs(a))


def test_wrap_angles_is_wrap_angle_elementwise():
    """The numpy twin: the same half-open interval (-pi, pi], any array shape."""
    special = np.array([0.0, PI, -PI, 3 * PI, -3 * PI, 2 * PI, -2 * PI, 1.5 * PI, -1.5 * PI])
    expected = np.array([0.0, PI, PI, PI, PI, 0.0, 0.0, -PI / 2, PI / 2])
    np.testing.assert_allclose(wrap_angles(special), expected, atol=1e-12)
    rng = np.random.default_rng(14)
    a = rng.uniform(-100.0, 100.0, (40, 3))
    w = wrap_angles(a)
    assert w.shape == a.shape
    assert np.all((w > -PI) & (w <= PI))
    ref = np.vectorize(math.remainder)(a, 2 * PI)
    far = np.abs(np.abs(ref) - PI) > 1e-9
    np.testing.assert_allclose(w[far], ref[far], atol=1e-12)
    np.testing.assert_allclose(w[far], np.vectorize(wrap_angle)(a)[far], rtol=0, atol=1e-13)
    assert float(wrap_angles(-PI)) == PI


# ------------------------------------------------------------------ euler_near (RK4 stages)
@functools.cache
def _both_kernel():
    from numba import njit

    from ppc_marl.core.kinematics import euler_near

    @njit
    def both(q, q0):
        a = euler_from_quat(q0[0], q0[1], q0[2], q0[3])
        e = euler_from_quat(q[0], q[1], q[2], q[3])
        n = euler_near(q[0], q[1], q[2], q[3], q0[0], q0[1], q0[2], q0[3], a[0], a[1], a[2])
        return np.array(e), np.array(n)

    return both


def _near_and_direct(q, q0):
    return _both_kernel()(q, q0)


@pytest.mark.parametrize("scale", [1e-7, 1e-4, 1e-3, 1e-2, 5e-2, 0.2, 1.0])
def test_euler_near_equals_the_direct_formulas_to_rounding(scale):
    """An RK4 stage's angles from its base state's: the direct ZYX formulas of the
    (unnormalized) stage quaternion, to rounding, for small and large steps (the series
    and its fallback), across the +-pi wrap and near gimbal lock."""
    rng = np.random.default_rng(int(scale * 1e7) + 11)
    for _ in range(2000):
        q0 = rng.normal(size=4)
        q0 /= np.linalg.norm(q0)
        q = q0 + scale * rng.normal(size=4)
        direct, near = _near_and_direct(q, q0)
        np.testing.assert_allclose(near, direct, rtol=0, atol=1e-14)


def test_euler_near_at_the_wrap_and_at_gimbal_lock():
    cases = [
        ((np.pi - 1e-9, 0.3, -np.pi + 1e-9), (2e-8, 1e-3, -2e-8)),  # phi and psi cross +-pi
        ((0.2, np.pi / 2 - 1e-7, 0.1), (1e-3, 2e-7, 1e-3)),  # pitch through gimbal lock
        ((-0.5, -0.4, 2.0), (0.0, 0.0, 0.0)),  # no change at all
    ]
    for base, step in cases:
        q0 = np.array(quat_from_euler(*base))
        q = np.array(quat_from_euler(*(np.add(base, step))))
        direct, near = _near_and_direct(q, q0)
        np.testing.assert_allclose(near, direct, rtol=0, atol=1e-14)
