"""A sufficient control period T*, computed from the scenario's stated bounds.

The proof (``docs/theory/sampled_data.md``) has two levels:

* **Velocity level** (the shield's certificate,
  :func:`~ppc_marl.controllers.sampled_bound.certified_interval`): the certificate is
  *recursively feasible* at period ``T`` when, for every error inside the certified funnel
  ``funnel * rho_v`` at a sample, some held input within the actuator limits keeps it
  inside over the next period for every mass and every drift within the bound. The drift
  bound is derived (:func:`drift_from_reach`) from :mod:`~ppc_marl.controllers.reach`, on
  the hypothesis that every edge holds its envelope. Then every velocity error stays in
  its funnel, by induction over the periods.
* **Edge level** (every edge inside its envelope, given the velocity errors): the
  team-level argument ``V = e^T L_e^{-1} e`` (``L_e``: the tree's edge Laplacian) holds
  for any positive per-edge gains, so it covers ``ppc_sd``'s capped law, but its sublevel
  set lies inside the box of envelopes only where ``sqrt(cond(L_e)) |e(0)|_2 < rho(0)``
  (:func:`edge_condition`); per-edge (max-norm) arguments fail at degree 4 for any law
  with bounded gains.

T* is the largest period (a multiple of the physics step) at which both levels hold, at
every shorter multiple too; ``0`` when none does, with :attr:`SamplingBound.limited_by`
saying which inequality fails and by how much.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .reach import ReachBounds, reach_bounds
from .sampled_bound import certified_interval, drift_bounds, funnel_floor

__all__ = [
    "FUNNEL_POINTS",
    "PERIOD_MAX",
    "SamplingBound",
    "sampling_bound",
    "drift_from_reach",
    "velocity_feasible",
    "velocity_level",
    "edge_condition",
]

#: Points of the funnel radius at which the certificate's feasibility is checked.
FUNNEL_POINTS = 64


def drift_from_reach(scenario, reach: ReachBounds, disturbance_scale: float = 1.0):
    """The drift bounds of the velocity errors on the reach set.

    :func:`~ppc_marl.controllers.sampled_bound.drift_bounds` over the reach set: per
    component, ``|w_f| <= s (A (a1 |p| + a2 |v|) + gust_clip + bias)`` and
    ``|w_tau| <= s (A (a1 pi + a2 |omega|) + gust_clip + bias)``
    (:mod:`ppc_marl.core.dynamics`; ``s = disturbance_scale``), the references' rates of
    ``reach``, and the gyroscopic coupling ``(I_hi - I_lo) |omega|^2 / I_lo``.

    Parameters
    ----------
    scenario : Scenario
    reach : ReachBounds
    disturbance_scale : float
        Factor on every disturbance amplitude.

    Returns
    -------
    (DriftBounds, float)
        The drift record and the gyroscopic term [rad/s^2].
    """
    state = {
        "position": reach.position,
        "speed": reach.speed,
        "body_rate": reach.body_rate,
        "ref_acc": reach.v_des_rate,
        "ref_ang_acc": reach.omega_des_rate,
    }
    i_lo, i_hi = (float(x) for x in scenario.inertia)
    gyro = (i_hi - i_lo) * reach.body_rate**2 / i_lo
    return drift_bounds(scenario, disturbance_scale, state), gyro


def velocity_feasible(scenario, drift, gyro, funnel: float = 0.5):
    """Whether the one-period certificate is recursively feasible on ``scenario``.

    For each velocity component, the held inputs certified for the errors
    ``+-funnel rho_v`` (the worst: the interval's ends move with ``e`` and the condition is
    monotone in it) must intersect. The width of the certified set grows with ``rho_v``
    (by ``(2 - T l_v) / T`` against ``l_v m_hi / m_lo`` per unit of radius), so its
    smallest radius, ``min(rho_v0_offset, rho_v_inf)``, decides; :data:`FUNNEL_POINTS`
    radii up to four times ``rho_v_inf`` are checked as well.

    Parameters
    ----------
    scenario : Scenario
        Its control period, mass and inertia ranges, gravity, velocity funnel
        (``l_v``, ``rho_v_inf``, ``rho_omega_inf``, ``rho_v0_offset``) and actuator
        limits.
    drift : DriftBounds
        The drift bounds of the velocity errors (:func:`drift_from_reach`).
    gyro : float
        The gyroscopic coupling's bound, added to the angular components [rad/s^2].
    funnel : float
        The certified velocity funnel's share of ``rho_v``, in (0, 1].

    Returns
    -------
    (bool, float)
        Feasible, and the smallest ratio ``hi - lo`` of the certified interval over the
        worst case (negative: by how much it is empty) [N or N m].
    """
    s = scenario
    T = float(s.control_period)
    per = drift.per_component()
    worst = math.inf
    for c in range(6):
        lin = c < 3
        lo_m, hi_m = (float(x) for x in (s.mass if lin else s.inertia))
        bias = -float(s.gravity) if c == 2 else 0.0
        d = per[c] + (0.0 if lin else gyro)
        rho_inf = float(np.max(s.rho_v_inf if lin else s.rho_omega_inf))
        l_v = float(np.min(s.l_v))
        u_max = float(s.force_max if lin else s.torque_max)
        rho_lo = min(float(s.rho_v0_offset), rho_inf)
        for rho_v in np.linspace(rho_lo, max(rho_lo, rho_inf) * 4.0, FUNNEL_POINTS):
            rho_end = funnel * funnel_floor(rho_v, rho_inf, l_v, T)
            for e in (-funnel * rho_v, funnel * rho_v):
                ok, lo, hi = certified_interval(e, rho_end, T, lo_m, hi_m, bias, d, u_max)
                worst = min(worst, hi - lo)
    return worst > 0.0, worst


def edge_condition(scenario):
    """The team-level edge argument's initial condition, per level.

    ``V = e^T L_e^{-1} e`` does not increase along ``e_dot = -L_e K e`` for any positive
    diagonal ``K``; its sublevel set through ``e(0)`` lies in the box ``|e_k| < rho`` when
    ``sqrt(cond(L_e)) |e(0)|_2 < rho(0)``. With the sampler's largest initial errors
    (orientation: ``attitude_spread`` per edge and component), the ratio
    ``sqrt(cond) |e(0)|_2 / rho_q0`` must be below 1.

    Parameters
    ----------
    scenario : Scenario
        Its graph (the edge Laplacian ``L_e = B B^T``), its initial attitudes (explicit,
        or the sampler's ``attitude_spread`` [rad]) and its ``rho_q0`` [rad].

    Returns
    -------
    dict
        ``cond`` (of ``L_e``), ``lambda_min``, ``orientation_ratio`` (the ratio above).
    """
    s = scenario
    b = np.asarray(s.graph.incidence, dtype=float)
    b = b if b.shape[0] == s.graph.m else b.T
    lam = np.linalg.eigvalsh(b @ b.T)
    cond = float(lam[-1] / lam[0])
    if s.positions is not None:  # an explicit initial state
        q = np.asarray(s.attitudes, dtype=float)
        e0 = float(np.linalg.norm(q[s.graph.tails] - q[s.graph.heads] - np.asarray(s.q_des)))
    else:
        e0 = math.sqrt(s.graph.m) * float(s.attitude_spread)
    ratio = math.sqrt(cond) * e0 / float(np.min(s.rho_q0))
    return {"cond": cond, "lambda_min": float(lam[0]), "orientation_ratio": ratio}


@dataclass(frozen=True)
class SamplingBound:
    """A sufficient control period and what limits it (:func:`sampling_bound`).

    Parameters
    ----------
    period : float
        T* [s]: every multiple of the physics step up to it keeps every envelope, provably
        (under the hypotheses listed in :mod:`ppc_marl.controllers.reach`); ``0.0`` when
        no period is proven.
    velocity_period : float
        The largest such period of the velocity level alone [s] (``0.0``: none).
    scenario_period : float
        The scenario's control period [s].
    reach : ReachBounds
        The state bounds at the scenario's period.
    certificate_width : float
        The certified interval's smallest width at the scenario's period [N or N m]
        (negative: empty by that much).
    edge : dict
        :func:`edge_condition`'s figures.
    limited_by : str
        The inequality that fails, with its numbers.
    """

    period: float
    velocity_period: float
    scenario_period: float
    reach: ReachBounds
    certificate_width: float
    edge: dict
    limited_by: str

    @property
    def inside(self) -> bool:
        """Whether the scenario's own period is proven (``T <= T*``)."""
        return self.period > 0.0 and self.scenario_period <= self.period + 1e-12


def velocity_level(scenario, disturbance_scale=1.0, funnel=0.5, pitch_max=1.0):
    """``(feasible, width, reach)`` of the velocity certificate at ``scenario``'s period.

    Parameters
    ----------
    scenario : Scenario
        Its stated bounds, at its own control period.
    disturbance_scale : float
        Factor on every disturbance amplitude (:func:`drift_from_reach`).
    funnel : float
        The certified velocity funnel's share of ``rho_v``, in (0, 1].
    pitch_max : float
        The pitch bound assumed [rad], in (0, pi/2).

    Returns
    -------
    (bool, float, ReachBounds)
        Feasible, the certified interval's smallest width [N or N m] (negative: empty by
        that much; :func:`velocity_feasible`), and the state bounds
        (:func:`~ppc_marl.controllers.reach.reach_bounds`).

    Raises
    ------
    ValueError
        If ``funnel`` or ``pitch_max`` is out of range
        (:func:`~ppc_marl.controllers.reach.reach_bounds`).
    """
    reach = reach_bounds(scenario, funnel, pitch_max)
    drift, gyro = drift_from_reach(scenario, reach, disturbance_scale)
    ok, width = velocity_feasible(scenario, drift, gyro, funnel)
    return ok, width, reach


#: The largest period [s] :func:`sampling_bound` scans (multiples of the physics step).
PERIOD_MAX = 0.2

#: Controllers :func:`sampling_bound` covers.
CONTROLLERS = ("ppc_sd", "ppc")


def sampling_bound(
    scenario,
    controller: str = "ppc_sd",
    disturbance_scale: float = 1.0,
    *,
    funnel: float = 0.5,
    pitch_max: float = 1.0,
) -> SamplingBound:
    """A sufficient control period T* for ``controller`` on ``scenario``.

    Scans the multiples ``K dt`` of the physics step up to :data:`PERIOD_MAX` and returns
    the largest ``K dt`` such that the velocity certificate is recursively feasible at it
    and at every shorter multiple (:func:`velocity_feasible`, with the drift bound of
    :func:`drift_from_reach` at that period: ``ppc_sd``'s caps scale with ``1 / T``) and the
    edge level's condition holds (:func:`edge_condition`). The proof and its hypotheses:
    ``docs/theory/sampled_data.md``.

    Parameters
    ----------
    scenario : Scenario or str
        The scenario (its stated bounds) or a shipped scenario's name.
    controller : {"ppc_sd", "ppc"}
        ``"ppc_sd"`` under the shield's velocity certificate; ``"ppc"`` has no sampled-data
        bound (its gains grow without bound towards the envelopes): ``period`` is 0 and
        ``limited_by`` gives T_u, above which it provably diverges.
    disturbance_scale : float
        Factor on every disturbance amplitude (>= 0).
    funnel : float
        The certified velocity funnel's share of ``rho_v``, in (0, 1].
    pitch_max : float
        The pitch bound assumed [rad], in (0, pi/2).

    Returns
    -------
    SamplingBound

    Raises
    ------
    ValueError
        For an unknown controller or an argument out of range.

    Examples
    --------
    >>> import ppc_marl
    >>> bound = ppc_marl.sampling_bound("default")
    >>> bound.period, bound.inside
    (0.0, False)
    """
    from ..scenario.loading import load_scenario
    from .sampled_bound import ppc_unstable_period

    s = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if controller not in CONTROLLERS:
        raise ValueError(f"sampling_bound covers controller in {CONTROLLERS}, got {controller!r}")
    if not disturbance_scale >= 0.0:
        raise ValueError(f"disturbance_scale must be >= 0, got {disturbance_scale}")
    ok, width, reach = velocity_level(s, disturbance_scale, funnel, pitch_max)
    edge = edge_condition(s)
    if controller == "ppc":
        tu = ppc_unstable_period(s).period
        return SamplingBound(
            0.0,
            0.0,
            float(s.control_period),
            reach,
            width,
            edge,
            f"ppc: no sufficient period (unbounded gains); unstable above T_u = {tu:.4g} s",
        )
    dt = float(s.dt)
    t_v = 0.0
    for k in range(1, int(PERIOD_MAX / dt + 1e-9) + 1):
        feasible, _, _ = velocity_level(s.replace(control_period=k * dt), disturbance_scale,
                                        funnel, pitch_max)  # fmt: skip
        if not feasible:
            break
        t_v = k * dt
    edge_ok = edge["orientation_ratio"] < 1.0
    period = t_v if edge_ok else 0.0
    reasons = []
    if t_v == 0.0:
        reasons.append(
            f"velocity certificate infeasible at every period from {dt:g} s "
            f"(at {s.control_period:g} s its interval is empty by {-width:.3g}; the drift "
            f"bound's reference rate is {reach.v_des_rate:.3g} m/s^2 on the whole envelope)"
        )
    if not edge_ok:
        reasons.append(
            "edge level: sqrt(cond(L_e)) |e_q(0)|_2 / rho_q0 = "
            f"{edge['orientation_ratio']:.3g} >= 1 (cond {edge['cond']:.3g})"
        )
    return SamplingBound(
        period,
        t_v,
        float(s.control_period),
        reach,
        width,
        edge,
        "; ".join(reasons) or "proven",
    )
