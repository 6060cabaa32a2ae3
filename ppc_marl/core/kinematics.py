"""Attitude kinematics: ZYX Euler angles, the paper's ``J_q`` and unit quaternions.

Conventions (one source of truth for the whole package):

* ``q = (phi, theta, psi)`` are ZYX Euler angles, ``R = Rz(psi) Ry(theta) Rx(phi)``
  maps body-frame vectors to the inertial frame.
* ``omega`` is the angular velocity in the **body** frame and ``q_dot = J_q(q) omega``
  (the paper's ``J_q`` in ``eq:system``).
* The plant integrates a scalar-first unit quaternion ``(w, x, y, z)`` so it never meets
  the Euler singularity at ``theta = +-pi/2``; Euler angles are read off the quaternion.

Every function here is a numba ``njit`` kernel on plain float64 arrays, usable from
Python and from the compiled closed loop alike.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel

__all__ = [
    "wrap_angle",
    "wrap_angles",
    "rotation_matrix",
    "jq",
    "jq_inv",
    "jq_inv_apply",
    "euler_from_quat",
    "quat_from_euler",
    "quat_derivative",
]


@kernel(inline=True)
def wrap_angle(a: float) -> float:
    """Wrap an angle to the half-open interval (-pi, pi] [rad]."""
    two_pi = 2.0 * math.pi
    w = a - two_pi * math.floor((a + math.pi) / two_pi)  # in [-pi, pi)
    if w == -math.pi:
        w = math.pi
    return w


def wrap_angles(a) -> np.ndarray:
    """:func:`wrap_angle` for arrays (numpy), the same half-open interval (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = a - 2.0 * np.pi * np.floor((a + np.pi) / (2.0 * np.pi))
    return np.where(w == -np.pi, np.pi, w)


@kernel
def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """``R = Rz(psi) Ry(theta) Rx(phi)``, shape (3, 3), body to inertial."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    r = np.empty((3, 3))
    r[0, 0] = cp * ct
    r[0, 1] = cp * st * sf - sp * cf
    r[0, 2] = cp * st * cf + sp * sf
    r[1, 0] = sp * ct
    r[1, 1] = sp * st * sf + cp * cf
    r[1, 2] = sp * st * cf - cp * sf
    r[2, 0] = -st
    r[2, 1] = ct * sf
    r[2, 2] = ct * cf
    return r


@kernel
def jq(phi: float, theta: float) -> np.ndarray:
    """The paper's ``J_q`` (``eq:system``): body rates to ZYX Euler rates, shape (3, 3).

    Unbounded as ``cos(theta) -> 0``; the plant never uses it (it integrates a quaternion).
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    m = np.empty((3, 3))
    m[0, 0], m[0, 1], m[0, 2] = 1.0, sf * tt, cf * tt
    m[1, 0], m[1, 1], m[1, 2] = 0.0, cf, -sf
    m[2, 0], m[2, 1], m[2, 2] = 0.0, sf / ct, cf / ct
    return m


@kernel
def jq_inv(phi: float, theta: float) -> np.ndarray:
    """Closed-form ``J_q^{-1}`` (Euler rates to body rates), shape (3, 3); bounded everywhere.

    ``[[1, 0, -s_theta], [0, c_phi, s_phi c_theta], [0, -s_phi, c_phi c_theta]]``.
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    m = np.empty((3, 3))
    m[0, 0], m[0, 1], m[0, 2] = 1.0, 0.0, -st
    m[1, 0], m[1, 1], m[1, 2] = 0.0, cf, sf * ct
    m[2, 0], m[2, 1], m[2, 2] = 0.0, -sf, cf * ct
    return m


@kernel(inline=True)
def jq_inv_apply(phi: float, theta: float, b0: float, b1: float, b2: float):
    """``J_q^{-1}(phi, theta) b`` for a vector ``b`` of Euler rates, as a tuple (no array)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return b0 - st * b2, cf * b1 + sf * ct * b2, -sf * b1 + cf * ct * b2


@kernel
def euler_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles ``(phi, theta, psi)`` of a unit quaternion; ``theta`` in [-pi/2, pi/2].

    At gimbal lock (``|theta| = pi/2`` to 1e-12) only ``psi - phi`` (or ``psi + phi``) is
    defined: ``phi = 0`` is returned with the ``psi`` that reproduces the rotation.
    """
    s = 2.0 * (w * y - z * x)
    if abs(s) > 1.0 - 1e-12:
        # R01 = 2(xy - wz), R11 = 1 - 2(x^2 + z^2); with phi = 0, psi = atan2(-R01, R11)
        return (
            0.0,
            math.copysign(0.5 * math.pi, s),
            math.atan2(-2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z)),
        )
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


#: Largest tangent of an angle change (and sine of a pitch change) that
#: :func:`euler_near` sums as a series; beyond it, or near gimbal lock, it calls
#: :func:`euler_from_quat`. Through the 23rd power the first dropped term is below
#: 2e-19 at 0.2, far under the rounding of the angle.
NEAR_LIMIT = 0.2
#: Below it the series stop at the 11th power (a step's change usually is): the first
#: dropped term is below 1e-17 of the angle at 0.05.
SHORT_LIMIT = 0.05


@kernel(inline=True)
def _atan_small(z: float) -> float:
    """``atan(z)`` for ``|z| <= NEAR_LIMIT``: its Taylor series by Horner's rule.

    Through z^23, the coefficients ``(-1)^n / (2n + 1)`` written out (a straight line of
    FMAs); for ``|z| <= SHORT_LIMIT`` through z^11 (the first dropped term is below 1e-17 of
    z).
    """
    z2 = z * z
    if z2 <= SHORT_LIMIT * SHORT_LIMIT:
        r = -0.09090909090909091
    else:
        r = -0.043478260869565216
        r = r * z2 + 0.047619047619047616
        r = r * z2 + -0.05263157894736842
        r = r * z2 + 0.058823529411764705
        r = r * z2 + -0.06666666666666667
        r = r * z2 + 0.07692307692307693
        r = r * z2 + -0.09090909090909091
    r = r * z2 + 0.1111111111111111
    r = r * z2 + -0.14285714285714285
    r = r * z2 + 0.2
    r = r * z2 + -0.3333333333333333
    r = r * z2 + 1.0
    return z * r


@kernel(inline=True)
def _asin_small(d: float) -> float:
    """``asin(d)`` for ``|d| <= NEAR_LIMIT``: its Taylor series by Horner's rule.

    Through d^23, the coefficients ``(2n)! / (4^n (n!)^2 (2n + 1))`` written out; for ``|d|
    <= SHORT_LIMIT`` through d^11.
    """
    d2 = d * d
    if d2 <= SHORT_LIMIT * SHORT_LIMIT:
        r = 0.022372159090909092
    else:
        r = 0.0073125258735988454
        r = r * d2 + 0.008390335809616815
        r = r * d2 + 0.009761609529194078
        r = r * d2 + 0.011551800896139705
        r = r * d2 + 0.01396484375
        r = r * d2 + 0.017352764423076924
        r = r * d2 + 0.022372159090909092
    r = r * d2 + 0.030381944444444444
    r = r * d2 + 0.044642857142857144
    r = r * d2 + 0.075
    r = r * d2 + 0.16666666666666666
    r = r * d2 + 1.0
    return d * r


@kernel(inline=True)
def _wrap_pi(a: float) -> float:
    """``a`` wrapped into (-pi, pi] (it is at most one turn off)."""
    if a > math.pi:
        return a - 2.0 * math.pi
    if a <= -math.pi:
        return a + 2.0 * math.pi
    return a


@kernel(inline=True)
def euler_near(w, x, y, z, w0, x0, y0, z0, phi0, theta0, psi0):
    """:func:`euler_from_quat` of ``(w, x, y, z)`` from a nearby quaternion's known angles.

    The known angles ``(phi0, theta0, psi0)`` are those of ``(w0, x0, y0, z0)``: each angle
    is the known one plus the small change between them, summed as a series (an RK4 stage is
    a fraction of a step from its base state). Equal to the direct formulas to rounding;
    falls back to them for a large change or near gimbal lock.
    """
    s = 2.0 * (w * y - z * x)
    s0 = 2.0 * (w0 * y0 - z0 * x0)
    if abs(s) > 1.0 - 1e-6 or abs(s0) > 1.0 - 1e-6:
        return euler_from_quat(w, x, y, z)
    # phi = atan2(Y, X): the change from (X0, Y0) to (X, Y) is atan(cross / dot)
    xp, yp = 1.0 - 2.0 * (x * x + y * y), 2.0 * (w * x + y * z)
    xp0, yp0 = 1.0 - 2.0 * (x0 * x0 + y0 * y0), 2.0 * (w0 * x0 + y0 * z0)
    cross, dot = xp0 * yp - yp0 * xp, xp0 * xp + yp0 * yp
    # psi likewise
    xs, ys = 1.0 - 2.0 * (y * y + z * z), 2.0 * (w * z + x * y)
    xs0, ys0 = 1.0 - 2.0 * (y0 * y0 + z0 * z0), 2.0 * (w0 * z0 + x0 * y0)
    cross_s, dot_s = xs0 * ys - ys0 * xs, xs0 * xs + ys0 * ys
    # theta = asin(s): sin(theta - theta0) = s cos(theta0) - cos(theta) s0
    d = s * math.sqrt(1.0 - s0 * s0) - math.sqrt(1.0 - s * s) * s0
    lim = NEAR_LIMIT
    if not (abs(cross) <= lim * dot and abs(cross_s) <= lim * dot_s and abs(d) <= lim):
        return euler_from_quat(w, x, y, z)
    phi = _wrap_pi(phi0 + _atan_small(cross / dot))
    psi = _wrap_pi(psi0 + _atan_small(cross_s / dot_s))
    return phi, theta0 + _asin_small(d), psi


@kernel
def quat_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` of ZYX Euler angles, as a tuple."""
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    )


@kernel(inline=True)
def quat_derivative(
    w: float, x: float, y: float, z: float, wx: float, wy: float, wz: float
) -> tuple[float, float, float, float]:
    """``d/dt quat = 0.5 quat (x) (0, omega)`` for body-frame ``omega`` [1/s]."""
    return (
        0.5 * (-x * wx - y * wy - z * wz),
        0.5 * (w * wx + y * wz - z * wy),
        0.5 * (w * wy + z * wx - x * wz),
        0.5 * (w * wz + x * wy - y * wx),
    )
