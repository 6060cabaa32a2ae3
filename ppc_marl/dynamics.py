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

State per agent, ``NX = 13`` floats: ``p (3), quat (4, scalar first), v (3), omega (3)``.
Team parameters per agent, ``NP = 14`` floats: ``m, Ixx, Iyy, Izz, A, omega_c, a1, a2,
bias (6)``. Principal axes of inertia are the body axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .kinematics import euler_from_quat, quat_derivative, quat_from_euler

__all__ = [
    "NX",
    "NP",
    "TeamParameters",
    "pack_state",
    "unpack_state",
    "rhs_team",
    "rhs_team_at",
    "sinusoid_amplitudes",
    "rk4_step",
    "gust_update",
    "kinetic_energy",
    "angular_momentum_inertial",
]

NX = 13
NP = 14


@dataclass(frozen=True, eq=False)
class TeamParameters:
    """Masses, inertias and disturbance parameters of B copies of an N-agent team.

    Attributes
    ----------
    params : (B, N, NP) float64
        ``m, Ixx, Iyy, Izz, A, omega_c, a1, a2, bias[6]`` per agent.
    gust_sigma : (B, N) float64
        OU stationary standard deviation per agent [N or N m].
    gravity, gust_tau, gust_clip : float
    """

    params: np.ndarray
    gust_sigma: np.ndarray
    gravity: float
    gust_tau: float
    gust_clip: float

    @property
    def mass(self) -> np.ndarray:
        return self.params[..., 0]

    @property
    def inertia(self) -> np.ndarray:
        return self.params[..., 1:4]

    @classmethod
    def sample(cls, scenario, rng: np.random.Generator, batch: int = 1) -> TeamParameters:
        """Draw B copies from the scenario's ranges with ``rng`` (uniform in each range;
        bias signs +-1 with equal odds)."""
        from .rng import state_from, store_state
        from .sampling import sample_team

        s = scenario
        par = np.empty((batch, s.n_agents, NP))
        sigma = np.empty((batch, s.n_agents))
        st = state_from(rng)
        sample_team(st, par, sigma, *(np.asarray(r, dtype=float) for r in (
            s.mass, s.inertia, s.sinusoid_amplitude, s.sinusoid_frequency, s.sinusoid_a1,
            s.sinusoid_a2, s.bias, s.gust_sigma)))  # fmt: skip
        store_state(rng, st)
        return cls(par, sigma, s.gravity, s.gust_tau, s.gust_clip)

    def initial_gust(self, rng: np.random.Generator) -> np.ndarray:
        """A stationary draw of the gust, shape (B, N, 6), clipped."""
        z = rng.standard_normal(self.params.shape[:2] + (6,))
        return np.clip(self.gust_sigma[..., None] * z, -self.gust_clip, self.gust_clip)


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
    x[..., 0:3] = p
    x[..., 7:10] = v
    x[..., 10:13] = omega
    _quats_from_euler(np.ascontiguousarray(q), x)
    return x


@njit(cache=True)
def _quats_from_euler(q: np.ndarray, x: np.ndarray) -> None:
    for bi in range(q.shape[0]):
        for i in range(q.shape[1]):
            x[bi, i, 3:7] = quat_from_euler(q[bi, i, 0], q[bi, i, 1], q[bi, i, 2])


@njit(cache=True)
def _euler_team(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = euler_from_quat(x[i, 3], x[i, 4], x[i, 5], x[i, 6])


@njit(cache=True)
def euler_batch(x: np.ndarray) -> np.ndarray:
    """ZYX Euler angles of every agent, ``(B, N, 3)`` from ``(B, N, NX)``."""
    out = np.empty((x.shape[0], x.shape[1], 3))
    for b in range(x.shape[0]):
        _euler_team(x[b], out[b])
    return out


def unpack_state(x: np.ndarray):
    """``(p, q, v, omega)`` from a ``(..., N, NX)`` state; ``q`` as ZYX Euler angles."""
    x = np.asarray(x)
    flat = x.reshape((-1,) + x.shape[-2:])
    q = euler_batch(np.ascontiguousarray(flat)).reshape(x.shape[:-1] + (3,))
    return x[..., 0:3].copy(), q, x[..., 7:10].copy(), x[..., 10:13].copy()


@njit(cache=True)
def rhs_team(
    x: np.ndarray,
    u: np.ndarray,
    t: float,
    par: np.ndarray,
    gust: np.ndarray,
    gravity: float,
    out: np.ndarray,
) -> None:
    """Right-hand side of ``eq:system`` for one team: ``out = d x / dt``.

    Parameters
    ----------
    x : (N, NX) state; u : (N, 6) generalized force ``(f [N], tau [N m])``;
    t : time [s]; par : (N, NP) team parameters; gust : (N, 6) held gust;
    gravity : [m/s^2]; out : (N, NX), written.
    """
    n = x.shape[0]
    amp = np.empty(n)
    sinusoid_amplitudes(par, t, amp)
    rhs_team_at(x, u, amp, x[:, :3], False, par, gust, gravity, out)


@njit(cache=True)
def sinusoid_amplitudes(par: np.ndarray, t: float, amp: np.ndarray) -> None:
    """``amp_i = A_i sin(omega_c,i t)``, the time factor of the sinusoid, (N,)."""
    for i in range(par.shape[0]):
        amp[i] = par[i, 4] * math.sin(par[i, 5] * t)


@njit(cache=True)
def rhs_team_at(x, u, amp, euler, euler_given, par, gust, gravity, out) -> None:
    """:func:`rhs_team` with the time factor ``amp`` (N,) given (from
    :func:`sinusoid_amplitudes`) and, when ``euler_given``, the ZYX angles ``euler``
    (N, 3) of ``x`` (the compiled loop has them from its bookkeeping)."""
    for i in range(x.shape[0]):
        m = par[i, 0]
        ix, iy, iz = par[i, 1], par[i, 2], par[i, 3]
        qw, qx, qy, qz = x[i, 3], x[i, 4], x[i, 5], x[i, 6]
        vx, vy, vz = x[i, 7], x[i, 8], x[i, 9]
        wx, wy, wz = x[i, 10], x[i, 11], x[i, 12]
        # disturbance w = A sin(omega_c t)(a1 x - a2 x_dot) + gust + bias
        a = amp[i]
        a1 = par[i, 6]
        a2 = par[i, 7]
        if a != 0.0:
            if euler_given:
                phi, theta, psi = euler[i, 0], euler[i, 1], euler[i, 2]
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
        w0 = s0 + gust[i, 0] + par[i, 8]
        w1 = s1 + gust[i, 1] + par[i, 9]
        w2 = s2 + gust[i, 2] + par[i, 10]
        w3 = s3 + gust[i, 3] + par[i, 11]
        w4 = s4 + gust[i, 4] + par[i, 12]
        w5 = s5 + gust[i, 5] + par[i, 13]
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


@njit(cache=True)
def normalize_quaternions(x: np.ndarray) -> None:
    """Project every agent's quaternion back onto the unit sphere (in place)."""
    for i in range(x.shape[0]):
        nrm = math.sqrt(x[i, 3] ** 2 + x[i, 4] ** 2 + x[i, 5] ** 2 + x[i, 6] ** 2)
        for c in range(3, 7):
            x[i, c] /= nrm


@njit(cache=True)
def rk4_step(
    x: np.ndarray,
    u: np.ndarray,
    t: float,
    dt: float,
    par: np.ndarray,
    gust: np.ndarray,
    gravity: float,
    work: np.ndarray,
) -> None:
    """One classical RK4 step of one team with ``u`` held (open loop), in place.

    ``work`` is scratch of shape (5, N, NX). Quaternions are renormalized afterwards.
    """
    k1, k2, k3, k4, xs = work[0], work[1], work[2], work[3], work[4]
    n = x.shape[0]
    rhs_team(x, u, t, par, gust, gravity, k1)
    for i in range(n):
        for c in range(NX):
            xs[i, c] = x[i, c] + 0.5 * dt * k1[i, c]
    rhs_team(xs, u, t + 0.5 * dt, par, gust, gravity, k2)
    for i in range(n):
        for c in range(NX):
            xs[i, c] = x[i, c] + 0.5 * dt * k2[i, c]
    rhs_team(xs, u, t + 0.5 * dt, par, gust, gravity, k3)
    for i in range(n):
        for c in range(NX):
            xs[i, c] = x[i, c] + dt * k3[i, c]
    rhs_team(xs, u, t + dt, par, gust, gravity, k4)
    for i in range(n):
        for c in range(NX):
            x[i, c] += dt / 6.0 * (k1[i, c] + 2.0 * k2[i, c] + 2.0 * k3[i, c] + k4[i, c])
    normalize_quaternions(x)


@njit(cache=True)
def gust_update(
    gust: np.ndarray, sigma: np.ndarray, decay: float, noise: np.ndarray, clip: float
) -> None:
    """Exact OU step over one control period, clipped: ``g <- a g + sigma sqrt(1 - a^2) z``.

    gust, noise : (N, 6); sigma : (N,); decay ``a = exp(-T / tau)``.
    """
    c = math.sqrt(max(0.0, 1.0 - decay * decay))
    for i in range(gust.shape[0]):
        for j in range(6):
            g = decay * gust[i, j] + sigma[i] * c * noise[i, j]
            gust[i, j] = min(clip, max(-clip, g))


def kinetic_energy(x: np.ndarray, par: np.ndarray) -> np.ndarray:
    """Kinetic energy per agent ``0.5 m |v|^2 + 0.5 omega^T I omega`` [J], shape x.shape[:-1]."""
    v = x[..., 7:10]
    w = x[..., 10:13]
    return 0.5 * par[..., 0] * (v**2).sum(-1) + 0.5 * (par[..., 1:4] * w**2).sum(-1)


def angular_momentum_inertial(x: np.ndarray, par: np.ndarray) -> np.ndarray:
    """Spin angular momentum ``R I omega`` in the inertial frame [kg m^2/s], shape (..., 3)."""
    qw, qx, qy, qz = (x[..., c] for c in range(3, 7))
    h = par[..., 1:4] * x[..., 10:13]
    # rotate body vector h by quaternion: h' = h + 2 r x (r x h + w h), r = (qx, qy, qz)
    r = np.stack([qx, qy, qz], axis=-1)
    t = 2.0 * np.cross(r, h)
    return h + qw[..., None] * t + np.cross(r, t)
