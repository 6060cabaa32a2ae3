"""The classic analytic baseline: distance gradient with damping, orientation consensus.

A second-order distance gradient with damping plus orientation consensus (Krick, Broucke
& Francis 2009; Dimarogonas & Johansson 2009 for trees). It has no performance
guarantee: no envelope, no collision or connectivity bound.

Per agent ``i``, from the same local view as PPC::

    f_i   = -k_p sum_j e_p,k (p_i - p_j) - k_v v_i + m_hat g e_z
    tau_i = -k_q J_q^{-1}(q_i) sum_j D_ik e_q,k - k_w omega_i

``m_hat`` is a *nominal* mass (the middle of the scenario's mass range) used for gravity
feed-forward: the one piece of model knowledge this baseline has and PPC does not.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ..core.jit import kernel
from ..core.kinematics import jq_inv_apply
from ..core.records import L_D2, L_E_Q, L_EULER, L_REL_P, L_VEL

__all__ = ["Params", "MEM_WIDTH", "DEFAULTS", "pack", "init", "act", "margin"]

#: Default gains ``k_p`` [N/m^3], ``k_v`` [N s/m], ``k_q`` [N m/rad], ``k_w`` [N m s/rad],
#: hand-tuned on ``default`` at its 20 ms period (10 seeds: final distance errors about
#: 0.04 m, no saturation); a stiff ``k_p`` is what holds the formation against the
#: mass-dependent part of gravity the nominal feed-forward misses.
DEFAULTS = {"k_p": 10.0, "k_v": 8.0, "k_q": 10.0, "k_w": 4.0}
MEM_WIDTH = 0


class Params(NamedTuple):
    """The gradient law's gains and nominal weight.

    Parameters
    ----------
    k_p : float [N/m^3]
        Distance gain.
    k_v : float [N s/m]
        Velocity damping.
    k_q : float [N m/rad]
        Orientation consensus gain.
    k_w : float [N m s/rad]
        Body-rate damping.
    mg : float [N]
        Nominal weight ``m_hat g`` (the middle of the mass range), fed forward.
    """

    k_p: float
    k_v: float
    k_q: float
    k_w: float
    mg: float  # nominal weight m_hat g [N]


def pack(scenario, **gains) -> Params:
    """Gains (``DEFAULTS`` overridden by ``gains``); unknown names raise ``TypeError``.

    Parameters
    ----------
    scenario : Scenario
        Its mass range and gravity give the nominal weight.
    **gains
        ``k_p``, ``k_v``, ``k_q``, ``k_w`` (each >= 0).

    Returns
    -------
    Params
        The gains and ``m_hat g``.

    Raises
    ------
    TypeError
        If a gain name is unknown.
    ValueError
        If a gain is negative (or NaN).
    """
    unknown = sorted(set(gains) - set(DEFAULTS))
    if unknown:
        raise TypeError(f"unknown gradient gain(s) {unknown}; valid: {sorted(DEFAULTS)}")
    g = {**DEFAULTS, **gains}
    for k, val in g.items():
        if not float(val) >= 0:
            raise ValueError(f"gradient gain {k} must be >= 0, got {val}")
    m_hat = 0.5 * (scenario.mass[0] + scenario.mass[1])
    return Params(
        float(g["k_p"]), float(g["k_v"]), float(g["k_q"]), float(g["k_w"]), m_hat * scenario.gravity
    )


@kernel(internal=True)
def init(ns, view, t, params, i, mem) -> None:
    """No memory."""


@kernel(internal=True)
def act(ns, view, t, params, i, mem, u, held) -> None:
    """The gradient law of one agent: ``u`` (6,) [N, N m]."""
    a0 = a1 = a2 = 0.0
    b0 = b1 = b2 = 0.0
    sl, own = view.slots, view.own
    for s in range(ns):
        rx, ry, rz = sl[s, L_REL_P], sl[s, L_REL_P + 1], sl[s, L_REL_P + 2]
        ep = rx * rx + ry * ry + rz * rz - sl[s, L_D2]
        a0 += ep * rx
        a1 += ep * ry
        a2 += ep * rz
        b0 += sl[s, L_E_Q]
        b1 += sl[s, L_E_Q + 1]
        b2 += sl[s, L_E_Q + 2]
    j0, j1, j2 = jq_inv_apply(own[L_EULER], own[L_EULER + 1], b0, b1, b2)
    v = L_VEL
    u[0] = -params.k_p * a0 - params.k_v * own[v]
    u[1] = -params.k_p * a1 - params.k_v * own[v + 1]
    u[2] = -params.k_p * a2 - params.k_v * own[v + 2] + params.mg
    u[3] = -params.k_q * j0 - params.k_w * own[v + 3]
    u[4] = -params.k_q * j1 - params.k_w * own[v + 4]
    u[5] = -params.k_q * j2 - params.k_w * own[v + 5]


@kernel(internal=True)
def margin(ns, view, t, params, i, mem) -> float:
    """No envelope of its own."""
    return math.inf
