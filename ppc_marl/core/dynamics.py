"""The disturbed rigid-body team (``eq:system``), batched over B copies x N agents.

Per agent ``i`` (body frame for rotations, inertial frame for translations)::

    p_dot     = v                                         [m/s]
    quat_dot  = 0.5 quat (x) (0, omega)                   (q_dot = J_q(q) omega, eq:system_1)
    m v_dot   = f - m g e_z - w_f                         [N]
    I omega_dot + omega x I omega = tau - w_tau           [N m]

``u = (f, tau)`` is the generalized force. The disturbance ``w = w_sin + w_gust + w_bias``
(unknown to every controller) has three parts, all drawn per episode:

* the paper's state-dependent sinusoid ``w_sin = A sin(omega_c t) (a1 x - a2 x_dot)`` with
  ``x = (p, q)``; for ``x_dot`` we use ``(v, omega)``: identical in the linear part, and
  bounded at the Euler singularity in the angular part, where ``q_dot`` is not;
* a gust: an Ornstein-Uhlenbeck process per component (std ``sigma``, time constant
  ``gust_tau``), advanced exactly once per control period and held in between, clipped
  to ``+-gust_clip`` (bounded, as the theorem requires);
* a constant bias per component drawn in ``+-[bias_lo, bias_hi]``.

State per agent: ``NX = 13`` floats (:mod:`ppc_marl.core.records`: ``p``, unit quaternion
scalar first, ``v``, ``omega``). Team parameters: one copy's rows of the plant array
(N, ``PLANT.width``). Principal axes of inertia are the body axes.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .kinematics import euler_from_quat, euler_near, quat_derivative, quat_from_euler
from .records import (
    NX,
    P_A1,
    P_A2,
    P_AMP,
    P_BIAS,
    P_FREQ,
    P_INERTIA,
    P_MASS,
    X_P,
    X_QUAT,
    X_V,
    X_W,
)

__all__ = [
    "pack_state",
    "unpack_state",
    "euler_batch",
    "sinusoid_factors",
    "rhs",
    "rhs_given",
    "EULER_COMPUTED",
    "EULER_GIVEN",
    "EULER_NEAR",
    "euler_rows",
    "euler_rows_near",
    "rhs_at_time",
    "finish_step",
    "gust_update",
    "kinetic_energy",
    "angular_momentum_inertial",
    "DIVERGENCE_BOUND",
    "QUAT_NORM_TOLERANCE",
]

#: A state component beyond this magnitude counts as diverged [SI units].
DIVERGENCE_BOUND = 1e12
#: A physics step after which a quaternion's norm is off 1 by more than this did not
#: resolve the rotation (|omega| dt far too large): the state counts as diverged.
QUAT_NORM_TOLERANCE = 0.1


def pack_state(p, q, v, omega) -> np.ndarray:
    """Stack positions, Euler angles, velocities and body rates into ``(B, N, NX)``.

    Accepts (N, 3) or (B, N, 3) arrays (always returns the batched form); Euler angles
    become unit quaternions.
    """
    p = np.asarray(p, dtype=float)
    p, q, v, omega = (
        np.asarray(a, dtype=float).reshape((-1,) + p.shape[-2:]) for a in (p, q, v, omega)
    )
    b, n = p.shape[:2]
    x = np.empty((b, n, NX))
    x[..., X_P : X_P + 3] = p
    x[..., X_V : X_V + 3] = v
    x[..., X_W : X_W + 3] = omega
    _quats_from_euler(np.ascontiguousarray(q), x)
    return x


@kernel
def _quats_from_euler(q, x) -> None:
    for bi in range(q.shape[0]):
        for i in range(q.shape[1]):
            qw, qx, qy, qz = quat_from_euler(q[bi, i, 0], q[bi, i, 1], q[bi, i, 2])
            x[bi, i, X_QUAT], x[bi, i, X_QUAT + 1] = qw, qx
            x[bi, i, X_QUAT + 2], x[bi, i, X_QUAT + 3] = qy, qz


@kernel(inline=True)
def euler_rows(x, out) -> None:
    """ZYX Euler angles of one team's agents into ``out`` (N, 3), from ``x`` (N, NX)."""
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = euler_from_quat(x[i, 3], x[i, 4], x[i, 5], x[i, 6])


@kernel(inline=True)
def euler_rows_near(x, base, euler) -> None:
    """ZYX Euler angles of ``x`` (N, NX) into ``euler`` (N, 3), from a nearby state's.

    ``euler`` holds those of the nearby state ``base`` (N, NX) (a step's start;
    :func:`~ppc_marl.core.kinematics.euler_near`).
    """
    for i in range(x.shape[0]):
        euler[i, 0], euler[i, 1], euler[i, 2] = euler_near(
            x[i, 3], x[i, 4], x[i, 5], x[i, 6], base[i, 3], base[i, 4], base[i, 5], base[i, 6],
            euler[i, 0], euler[i, 1], euler[i, 2],
        )  # fmt: skip


@kernel
def euler_batch(x):
    """ZYX Euler angles of every agent, ``(B, N, 3)`` from ``(B, N, NX)``."""
    out = np.empty((x.shape[0], x.shape[1], 3))
    for b in range(x.shape[0]):
        for i in range(x.shape[1]):
            out[b, i, 0], out[b, i, 1], out[b, i, 2] = euler_from_quat(
                x[b, i, 3], x[b, i, 4], x[b, i, 5], x[b, i, 6]
            )
    return out


def unpack_state(x: np.ndarray):
    """``(p, q, v, omega)`` from a ``(..., N, NX)`` state; ``q`` as ZYX Euler angles."""
    x = np.asarray(x, dtype=float)
    flat = x.reshape((-1,) + x.shape[-2:])
    q = euler_batch(np.ascontiguousarray(flat)).reshape(x.shape[:-1] + (3,))
    return (
        x[..., X_P : X_P + 3].copy(),
        q,
        x[..., X_V : X_V + 3].copy(),
        x[..., X_W : X_W + 3].copy(),
    )


@kernel
def sinusoid_factors(plant, t, amp) -> None:
    """``amp_i = A_i sin(omega_c,i t)``, the time factor of a team's sinusoid, (N,).

    ``plant`` (N, PLANT.width).
    """
    for i in range(amp.shape[0]):
        amp[i] = plant[i, P_AMP] * math.sin(plant[i, P_FREQ] * t)


#: How :func:`rhs_given` has the ZYX angles of ``x`` (its ``mode``): computed from ``x``,
#: given in ``euler``, or near those in ``euler`` of the nearby state ``base``.
EULER_COMPUTED, EULER_GIVEN, EULER_NEAR = 0, 1, 2


@kernel(internal=True)
def rhs_given(x, u, amp, euler, mode, base, plant, gust, gravity, out) -> None:
    """Right-hand side of ``eq:system`` for one team: ``out = dx/dt`` (N, NX).

    The way the ZYX angles of ``x`` are had is a run-time argument (every caller reaches
    this one compiled kernel).

    Parameters
    ----------
    x : (N, NX) array
        The state.
    u : (N, 6) array
        Generalized force ``(f [N], tau [N m])``.
    amp : (N,) array
        Sinusoid factors at this time (:func:`sinusoid_factors`).
    euler, mode, base
        How the ZYX angles of ``x`` are had: ``EULER_COMPUTED``, ``EULER_GIVEN`` in
        ``euler`` (N, 3), ``EULER_NEAR`` from ``euler``, the angles of the nearby state
        ``base`` (N, NX) (an RK4 stage's base,
        :func:`~ppc_marl.core.kinematics.euler_near`: a few multiplications instead of
        three inverse trigonometric calls per agent, equal to rounding).
    plant : (N, PLANT.width) array
        Team parameters.
    gust : (N, 6) array
        The held gust.
    gravity : float [m/s^2]
        Gravitational acceleration.
    out : (N, NX) array
        Written: ``dx/dt``.
    """
    for i in range(x.shape[0]):
        m = plant[i, P_MASS]
        ix, iy, iz = plant[i, P_INERTIA], plant[i, P_INERTIA + 1], plant[i, P_INERTIA + 2]
        qw, qx, qy, qz = x[i, 3], x[i, 4], x[i, 5], x[i, 6]
        vx, vy, vz = x[i, 7], x[i, 8], x[i, 9]
        wx, wy, wz = x[i, 10], x[i, 11], x[i, 12]
        # disturbance w = A sin(omega_c t)(a1 x - a2 x_dot) + gust + bias
        a = amp[i]
        if a != 0.0:
            a1, a2 = plant[i, P_A1], plant[i, P_A2]
            if mode == EULER_GIVEN:
                phi, theta, psi = euler[i, 0], euler[i, 1], euler[i, 2]
            elif mode == EULER_NEAR:
                phi, theta, psi = euler_near(
                    qw, qx, qy, qz, base[i, 3], base[i, 4], base[i, 5], base[i, 6],
                    euler[i, 0], euler[i, 1], euler[i, 2],
                )  # fmt: skip
            else:
                phi, theta, psi = euler_from_quat(qw, qx, qy, qz)
            s0 = a * (a1 * x[i, 0] - a2 * vx)
            s1 = a * (a1 * x[i, 1] - a2 * vy)
            s2 = a * (a1 * x[i, 2] - a2 * vz)
            s3 = a * (a1 * phi - a2 * wx)
            s4 = a * (a1 * theta - a2 * wy)
            s5 = a * (a1 * psi - a2 * wz)
        else:
            s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        w0 = s0 + gust[i, 0] + plant[i, P_BIAS]
        w1 = s1 + gust[i, 1] + plant[i, P_BIAS + 1]
        w2 = s2 + gust[i, 2] + plant[i, P_BIAS + 2]
        w3 = s3 + gust[i, 3] + plant[i, P_BIAS + 3]
        w4 = s4 + gust[i, 4] + plant[i, P_BIAS + 4]
        w5 = s5 + gust[i, 5] + plant[i, P_BIAS + 5]
        out[i, 0] = vx
        out[i, 1] = vy
        out[i, 2] = vz
        dq = quat_derivative(qw, qx, qy, qz, wx, wy, wz)
        out[i, 3] = dq[0]
        out[i, 4] = dq[1]
        out[i, 5] = dq[2]
        out[i, 6] = dq[3]
        out[i, 7] = (u[i, 0] - w0) / m
        out[i, 8] = (u[i, 1] - w1) / m
        out[i, 9] = (u[i, 2] - w2) / m - gravity
        # Euler's equations: I w_dot = tau - w_tau - w x I w
        out[i, 10] = (u[i, 3] - w3 - (wy * iz * wz - wz * iy * wy)) / ix
        out[i, 11] = (u[i, 4] - w4 - (wz * ix * wx - wx * iz * wz)) / iy
        out[i, 12] = (u[i, 5] - w5 - (wx * iy * wy - wy * ix * wx)) / iz


@kernel
def rhs(x, u, amp, plant, gust, gravity, out) -> None:
    """Right-hand side of ``eq:system`` (:func:`rhs_given`), Euler angles computed."""
    rhs_given(x, u, amp, out, EULER_COMPUTED, x, plant, gust, gravity, out)


@kernel
def rhs_at_time(x, u, t, plant, gust, gravity, out) -> None:
    """:func:`rhs` at time ``t`` [s] (computes the sinusoid factors and Euler angles)."""
    amp = np.empty(x.shape[0])
    sinusoid_factors(plant, t, amp)
    rhs(x, u, amp, plant, gust, gravity, out)


@kernel(inline=True)
def finish_step(x, renormalize=True) -> bool:
    """Renormalize every quaternion after a step; return whether the state is sound.

    In place; not when ``renormalize`` is False, as between the steps of one adaptive
    period. Sound: finite, within ``DIVERGENCE_BOUND``, and no quaternion norm off 1 by more
    than ``QUAT_NORM_TOLERANCE`` (the step resolved the rotation).
    """
    ok = True
    for i in range(x.shape[0]):
        for c in range(NX):
            v = x[i, c]
            if not (abs(v) <= DIVERGENCE_BOUND):  # also catches NaN
                ok = False
        nrm = math.sqrt(x[i, 3] ** 2 + x[i, 4] ** 2 + x[i, 5] ** 2 + x[i, 6] ** 2)
        if not (abs(nrm - 1.0) <= QUAT_NORM_TOLERANCE):
            ok = False
        if renormalize and nrm > 0.0:
            for c in range(3, 7):
                x[i, c] /= nrm
    return ok


@kernel(inline=True)
def gust_update(gust, sigma, decay: float, noise, clip: float) -> None:
    """Exact OU step over one control period, clipped: ``g <- a g + sigma sqrt(1 - a^2) z``.

    gust, noise : (N, 6); sigma : (N,); decay ``a = exp(-T / tau)``.
    """
    c = math.sqrt(max(0.0, 1.0 - decay * decay))
    for i in range(gust.shape[0]):
        for j in range(6):
            g = decay * gust[i, j] + sigma[i] * c * noise[i, j]
            gust[i, j] = min(clip, max(-clip, g))


def kinetic_energy(x: np.ndarray, mass: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """Kinetic energy per agent ``0.5 m |v|^2 + 0.5 omega^T I omega`` [J], shape x.shape[:-1]."""
    v = x[..., X_V : X_V + 3]
    w = x[..., X_W : X_W + 3]
    return 0.5 * mass * (v**2).sum(-1) + 0.5 * (inertia * w**2).sum(-1)


def angular_momentum_inertial(x: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """Spin angular momentum ``R I omega`` in the inertial frame [kg m^2/s], shape (..., 3)."""
    qw, qx, qy, qz = (x[..., c] for c in range(X_QUAT, X_QUAT + 4))
    h = inertia * x[..., X_W : X_W + 3]
    # rotate body vector h by quaternion: h' = h + 2 r x (r x h + w h), r = (qx, qy, qz)
    r = np.stack([qx, qy, qz], axis=-1)
    t = 2.0 * np.cross(r, h)
    return h + qw[..., None] * t + np.cross(r, t)
