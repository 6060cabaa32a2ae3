"""The sampled-data guarantee: drift bounds, the one-period certificate and T*.

See ``docs/theory/sampled_data.md`` for the derivation; every constant here is named
there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.jit import kernel

__all__ = ["DriftBounds", "drift_bounds", "certified_interval"]


@dataclass(frozen=True)
class DriftBounds:
    """Bounds on what acts on one velocity error within a period, besides the input.

    Attributes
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
        """Drift bounds of ``e_v`` (6,): ``force / m_lo + ref_acc`` [m/s^2] x3, then
        ``torque / i_lo + ref_ang_acc`` [rad/s^2] x3 (gravity and Euler's coupling are
        accounted for separately: both are known functions of the sample)."""
        lin = self.force / self.m_lo + self.ref_acc
        ang = self.torque / self.i_lo + self.ref_ang_acc
        return np.array([lin, lin, lin, ang, ang, ang])


def drift_bounds(scenario, disturbance_scale: float = 1.0) -> DriftBounds:
    """Drift bounds of ``scenario`` (placeholder constants for the reference rates)."""
    s = scenario
    amp = disturbance_scale * float(np.max(s.sinusoid_amplitude))
    a1 = float(np.max(s.sinusoid_a1))
    a2 = float(np.max(s.sinusoid_a2))
    gust = disturbance_scale * float(s.gust_clip)
    bias = disturbance_scale * float(np.max(s.bias))
    p_max, v_max, w_max = 10.0, 3.0, 3.0
    force = amp * (a1 * p_max + a2 * v_max) + gust + bias
    torque = amp * (a1 * math.pi + a2 * w_max) + gust + bias
    return DriftBounds(force, torque, 2.0, 2.0, float(s.mass[0]), float(s.inertia[0]))


@kernel(inline=True)
def certified_interval(e, rho_end, period, m_lo, m_hi, bias, drift, u_max):
    """The held inputs that keep one velocity error inside its funnel for one period.

    Over ``[t_k, t_k + T]`` with ``u`` held, ``e_dot = u / m + bias + delta`` with the
    unknown ``m`` in ``[m_lo, m_hi]`` and ``|delta| <= drift``; the funnel's radius is at
    least ``rho_end`` at the period's end and, being convex in time, at least the chord
    from ``rho(t_k) > |e|`` to ``rho_end`` in between. So ``|e(t)| < rho(t)`` on the whole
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
