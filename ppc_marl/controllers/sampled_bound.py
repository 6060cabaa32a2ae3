"""The sampled-data velocity certificate: drift bounds and the one-period interval.

Per agent and velocity component, over one held period ``[t_k, t_k + T]``::

    e_v' = u / m + bias + delta,    m in [m_lo, m_hi],  |delta| <= drift

(``bias``: gravity on the vertical component, known; ``delta``: the disturbance divided
by the mass plus the rate of the reference ``v_des``, unknown). :func:`certified_interval`
gives the held inputs under which ``|e_v| < rho_v`` on the whole period, for every such
mass and drift; :func:`certify_rows` applies it to a policy's forces (the shield).

**What is and is not proven.** Given the drift bound, the interval is exact (a proof in
:func:`certified_interval`'s docstring, checked against hand-derived values and
simulated worst cases in ``tests/test_sampled_data.py``). The drift bound the shield
runs with, :func:`drift_bounds`, takes the disturbance amplitudes from the scenario but
bounds the state-dependent part and the reference's rate with the stated assumptions
:data:`ASSUMED` (absolute position, speed and body rate, reference acceleration), and
Euler's gyroscopic term at the sample's body rate. The bound derived from the envelopes
alone (:func:`ppc_marl.controllers.sampling_period.drift_from_reach`) is three to five
orders of magnitude larger and leaves no input certified at any period:
:func:`ppc_marl.sampling_bound` reports it (``docs/theory/sampled_data.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..core.jit import kernel
from ..core.records import L_VEL
from ..task.observation import observation_time, view_from_observation
from . import ppc_sd

__all__ = [
    "ASSUMED",
    "DriftBounds",
    "PlantBounds",
    "drift_bounds",
    "plant_bounds",
    "certified_interval",
    "certify_rows",
    "funnel_floor",
    "UnstablePeriod",
    "ppc_unstable_period",
]


@dataclass(frozen=True)
class DriftBounds:
    """Bounds on what acts on one velocity error within a period, besides the input.

    Parameters
    ----------
    force : float
        Largest disturbance force per component [N].
    torque : float
        Largest disturbance torque per component [N m].
    ref_acc : float
        Largest rate of a linear reference ``|d/dt v_des,c|`` [m/s^2].
    ref_ang_acc : float
        Largest rate of an angular reference ``|d/dt omega_des,c|`` [rad/s^2].
    m_lo, i_lo : float
        Smallest stated mass [kg] and principal inertia [kg m^2].
    """

    force: float
    torque: float
    ref_acc: float
    ref_ang_acc: float
    m_lo: float
    i_lo: float

    def per_component(self) -> np.ndarray:
        """Drift bounds of ``e_v`` per velocity component.

        Gravity and Euler's coupling are accounted for separately: both are known
        functions of the sample.

        Returns
        -------
        (6,) float array
            ``force / m_lo + ref_acc`` [m/s^2] x3, then ``torque / i_lo + ref_ang_acc``
            [rad/s^2] x3.
        """
        lin = self.force / self.m_lo + self.ref_acc
        ang = self.torque / self.i_lo + self.ref_ang_acc
        return np.array([lin, lin, lin, ang, ang, ang])


#: Stated assumptions of :func:`drift_bounds`, the shield's operating bounds (not derived:
#: see the module docstring):
#: absolute position ``|p_c|`` [m], speed ``|v_c|`` [m/s] and body rate ``|omega_c|``
#: [rad/s] per component, and the reference rates ``|d/dt v_des,c|`` [m/s^2] and
#: ``|d/dt omega_des,c|`` [rad/s^2].
ASSUMED = {"position": 10.0, "speed": 3.0, "body_rate": 3.0, "ref_acc": 2.0, "ref_ang_acc": 2.0}


def drift_bounds(scenario, disturbance_scale: float = 1.0, state=None) -> DriftBounds:
    """Drift bounds of ``scenario``: its disturbance amplitudes over a state's ranges.

    The disturbance amplitudes (times ``disturbance_scale``) over the state ranges and
    reference rates of ``state`` (:data:`ASSUMED` by default, the shield's operating
    bounds; :func:`ppc_marl.controllers.sampling_period.drift_from_reach` passes the
    derived ones).

    The disturbance per component is ``A sin(w t) (a1 x - a2 x_dot) + gust + bias``
    (:mod:`ppc_marl.core.dynamics`), so ``|w_f| <= A (a1 |p| + a2 |v|) + gust_clip + bias``
    and ``|w_tau| <= A (a1 pi + a2 |omega|) + gust_clip + bias`` (Euler angles within
    ``pi``).

    Parameters
    ----------
    scenario : Scenario
        Its disturbance amplitudes (``sinusoid_amplitude``, ``sinusoid_a1``,
        ``sinusoid_a2``, ``gust_clip``, ``bias``) and its smallest mass and inertia.
    disturbance_scale : float
        Factor on the disturbance amplitudes (``A``, ``gust_clip`` and ``bias``).
    state : mapping, optional
        ``position`` [m], ``speed`` [m/s], ``body_rate`` [rad/s] per component and the
        reference rates ``ref_acc`` [m/s^2], ``ref_ang_acc`` [rad/s^2], keyed as in
        :data:`ASSUMED` (the default).

    Returns
    -------
    DriftBounds
        The force [N] and torque [N m] bounds per component, the reference rates of
        ``state``, and the smallest mass [kg] and inertia [kg m^2].
    """
    s = scenario
    amp = disturbance_scale * float(np.max(s.sinusoid_amplitude))
    a1 = float(np.max(s.sinusoid_a1))
    a2 = float(np.max(s.sinusoid_a2))
    gust = disturbance_scale * float(s.gust_clip)
    bias = disturbance_scale * float(np.max(s.bias))
    a = ASSUMED if state is None else state
    force = amp * (a1 * a["position"] + a2 * a["speed"]) + gust + bias
    torque = amp * (a1 * math.pi + a2 * a["body_rate"]) + gust + bias
    return DriftBounds(
        force, torque, a["ref_acc"], a["ref_ang_acc"], float(s.mass[0]), float(s.inertia[0])
    )


@kernel(inline=True)
def funnel_floor(rho, rho_inf, rate, period):
    """The end of a line below the funnel on one period, from ``rho = rho(t_k)``.

    The funnel ``rho(t) = (rho(t_k) - rho_inf) exp(-rate t) + rho_inf`` stays above the
    line on ``[t_k, t_k + period]``.

    Shrinking (``rho > rho_inf``) the funnel is convex, above its tangent, which ends at
    ``rho - period rate (rho - rho_inf)``; rising towards ``rho_inf`` it is concave and
    increasing, above the constant ``rho``. The smaller of the two covers both.
    """
    return min(rho, rho - period * rate * (rho - rho_inf))


@kernel(inline=True)
def certified_interval(e, rho_end, period, m_lo, m_hi, bias, drift, u_max):
    """The held inputs that keep one velocity error inside its funnel for one period.

    Over ``[t_k, t_k + T]`` with ``u`` held, ``e_dot = u / m + bias + delta`` with the
    unknown ``m`` in ``[m_lo, m_hi]`` and ``|delta| <= drift``; the funnel's radius is at
    least ``rho_end`` at the period's end and at least the chord from ``rho(t_k) > |e|`` to
    ``rho_end`` in between (:func:`funnel_floor`). So ``|e(t)| < rho(t)`` on the whole
    period when ``|e + T (u / m + bias +- drift)| < rho_end`` for every such ``m``.

    Returns
    -------
    (ok, lo, hi) : (bool, float, float)
        ``ok`` when the open interval ``(lo, hi)`` of such inputs, intersected with
        ``[-u_max, u_max]``, is not empty.
    """
    a = (rho_end - e) / period - bias - drift  # u / m < a for every m
    b = (-rho_end - e) / period - bias + drift  # u / m > b for every m
    hi = a * m_lo if a > 0.0 else a * m_hi
    lo = b * m_lo if b < 0.0 else b * m_hi
    hi = min(hi, u_max)
    lo = max(lo, -u_max)
    return lo < hi, lo, hi


class PlantBounds(NamedTuple):
    """The stated plant bounds a one-period certificate uses (compiled record).

    Parameters
    ----------
    period : float
        The control period ``T`` [s].
    m_lo, m_hi : float
        The stated mass range [kg].
    i_lo, i_hi : float
        The stated principal inertia range [kg m^2].
    gravity : float
        Gravitational acceleration [m/s^2].
    drift : (6,) float array
        Drift bounds of ``e_v`` [m/s^2] x3, [rad/s^2] x3
        (:meth:`DriftBounds.per_component`).
    u_max : (6,) float array
        Actuator limits ``force_max`` x3 [N], ``torque_max`` x3 [N m].
    funnel : float
        The certified funnel's share of ``ppc_sd``'s ``rho_v``, in (0, 1].
    """

    period: float  # control period T [s]
    m_lo: float  # [kg]
    m_hi: float
    i_lo: float  # [kg m^2]
    i_hi: float
    gravity: float  # [m/s^2]
    drift: np.ndarray  # (6,) drift bounds of e_v [m/s^2, rad/s^2] (DriftBounds)
    u_max: np.ndarray  # (6,) actuator limits [N, N m]
    funnel: float  # the certified funnel's share of ppc_sd's rho_v, (0, 1]


def plant_bounds(scenario, disturbance_scale: float = 1.0, funnel: float = 1.0) -> PlantBounds:
    """The record :func:`certify_rows` takes, from ``scenario``'s stated bounds.

    Parameters
    ----------
    scenario : Scenario
        Its control period, mass and inertia ranges, gravity, actuator limits and
        disturbance amplitudes (:func:`drift_bounds`).
    disturbance_scale : float
        Factor on the disturbance amplitudes (:func:`drift_bounds`).
    funnel : float
        The certified funnel's share of ``ppc_sd``'s ``rho_v``, in (0, 1].

    Returns
    -------
    PlantBounds
        The compiled record.
    """
    s = scenario
    d = drift_bounds(s, disturbance_scale)
    u = np.array([s.force_max] * 3 + [s.torque_max] * 3, dtype=float)
    return PlantBounds(
        float(s.control_period),
        float(s.mass[0]),
        float(s.mass[1]),
        float(s.inertia[0]),
        float(s.inertia[1]),
        float(s.gravity),
        d.per_component(),
        u,
        float(funnel),
    )


@kernel
def certify_rows(obs, own_size, n_slots, params, agent_of_row, mem, bounds, view, u, changed):
    """Clip each row's generalized force to the inputs certified for the next period.

    Each row's ``u`` (R, 6) [N, N m] is clipped to the held inputs that keep that agent's
    velocity error inside ``ppc_sd``'s funnel over the next period
    (:func:`certified_interval`; ``params``, ``mem``: ``ppc_sd``'s, as its last call on
    these rows left them). ``changed`` (R,) int: 0 where ``u`` is certified as it is, 1
    where a component was clipped, 2 where no input is certified for some component (the
    velocity error is already outside the certified funnel; ``u`` is left as it was).
    """
    T = bounds.period
    for r in range(obs.shape[0]):
        o = obs[r]
        ns = view_from_observation(o, own_size, n_slots, view)
        t = observation_time(o)
        i = agent_of_row[r]
        _, _, d0, d1, d2, d3, d4, d5 = ppc_sd.desired_velocity(ns, view, params)
        vdes = (d0, d1, d2, d3, d4, d5)
        a = params.agent
        l_v = a[i, ppc_sd.A_L_V]
        decay = math.exp(-l_v * t)
        changed[r] = 0
        for c in range(6):
            rho_inf = a[i, ppc_sd.A_RHO_INF + c]
            rho_v = (mem[r, ppc_sd.M_RHO0 + c] - rho_inf) * decay + rho_inf
            rho_end = bounds.funnel * funnel_floor(rho_v, rho_inf, l_v, T)
            e = view.own[L_VEL + c] - vdes[c]
            drift = bounds.drift[c]
            if c < 3:
                lo_m, hi_m = bounds.m_lo, bounds.m_hi
                bias = -bounds.gravity if c == 2 else 0.0
            else:
                lo_m, hi_m = bounds.i_lo, bounds.i_hi
                bias = 0.0
                j = L_VEL + 3 + (c - 2) % 3
                k = L_VEL + 3 + (c - 1) % 3
                drift += abs(view.own[j] * view.own[k]) * (hi_m - lo_m) / lo_m
            ok, lo, hi = certified_interval(e, rho_end, T, lo_m, hi_m, bias, drift, bounds.u_max[c])
            if not ok:
                changed[r] = 2
            elif u[r, c] < lo or u[r, c] > hi:
                u[r, c] = min(hi, max(lo, u[r, c]))
                changed[r] = max(changed[r], 1)


@dataclass(frozen=True)
class UnstablePeriod:
    """Where PPC's sampled velocity loop is unstable at its steady state.

    A *necessary* condition for PPC under zero-order hold, not a sufficient one.

    Parameters
    ----------
    period : float
        ``T_u`` [s]: above it, the lightest body's linearized velocity loop diverges.
    translational, rotational : float
        ``T_u`` of the force and of the torque loop [s] (``period`` is the smaller).
    gain : float
        PPC's velocity gain at zero error and steady state, ``4 gamma / rho_v_inf^2``
        [N s/m] (the smallest over agents).
    """

    period: float
    translational: float
    rotational: float
    gain: float


def ppc_unstable_period(scenario) -> UnstablePeriod:
    """``T_u`` of PPC's velocity loop on ``scenario`` (see :class:`UnstablePeriod`).

    Near zero error ``eps(xi) = 2 xi + O(xi^3)`` and ``r(xi) = 2 + O(xi^2)``, so PPC's
    ``u = -gamma r eps / rho_v`` is ``-k e_v`` with ``k = 4 gamma / rho_v^2``. Held for
    ``T``, the error of a body of mass ``m`` (without the outer loop and the disturbance)
    follows ``e_{n+1} = (1 - k T / m) e_n``: it diverges once ``k T / m > 2``, first for the
    lightest body, i.e. for ``T > T_u = 2 m_min / k`` (``I_min`` for the torque loop), with
    ``rho_v`` at its floor ``rho_v_inf`` (the largest gain PPC reaches inside the funnel's
    centre). The outer loop and the disturbances do not make it stable again.

    Parameters
    ----------
    scenario : Scenario
        Its ``gamma``, velocity floors ``rho_v_inf`` [m/s] and ``rho_omega_inf``
        [rad/s], and its smallest mass [kg] and inertia [kg m^2].

    Returns
    -------
    UnstablePeriod
        ``T_u`` [s], of the force and the torque loop, and PPC's steady-state gain.
    """
    s = scenario
    gamma = np.asarray(s.gamma, dtype=float) * np.ones(s.n_agents)
    k_v = 4.0 * gamma / np.asarray(s.rho_v_inf, dtype=float) ** 2
    k_w = 4.0 * gamma / np.asarray(s.rho_omega_inf, dtype=float) ** 2
    t_v = float(np.min(2.0 * float(s.mass[0]) / k_v))
    t_w = float(np.min(2.0 * float(s.inertia[0]) / k_w))
    return UnstablePeriod(min(t_v, t_w), t_v, t_w, float(np.min(k_v)))
