"""The one packer: a scenario to the records that the compiled kernels read.

A validated :class:`~ppc_marl.scenario.model.Scenario` becomes the records of
:mod:`ppc_marl.core.records`, and fresh per-copy records for a batch. Nothing else
builds these records from a scenario.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.envelopes import rho_p_floor
from ..core.records import (
    DESIGN,
    INIT,
    MON_AGENT,
    MON_EDGE,
    NX,
    PLANT,
    RANGES,
    X_QUAT,
    Batch,
    Count,
    Monitor,
    Physics,
    SamplingSpec,
    Setup,
    TeamState,
    Topology,
)
from ..core.rng import STATE_SIZE

__all__ = [
    "pack_topology",
    "pack_design",
    "pack_physics",
    "pack_sampling",
    "pack_setup",
    "new_batch",
    "actuator_limits",
]


def _c(a, dtype=float) -> np.ndarray:
    """A writable C-contiguous copy of ``a``.

    Scenario arrays are read-only; a read-only array is another type to numba, and every
    kernel would be compiled twice.
    """
    return np.array(a, dtype=dtype, order="C", copy=True)


def pack_topology(scn) -> Topology:
    """The scenario's tree (``Graph.csr``) as a :class:`Topology`.

    Parameters
    ----------
    scn : Scenario
        A validated scenario.

    Returns
    -------
    Topology
        ``ends`` (M, 2), ``ptr`` (N + 1,) and ``inc`` (2M, 3) as int64, and the largest
        degree (at least 1).
    """
    g = scn.graph
    ptr, nbr, edge, sign = g.csr
    inc = np.stack([nbr, edge, np.rint(sign)], axis=1)
    return Topology(
        _c(g.edges, np.int64), _c(ptr, np.int64), _c(inc, np.int64), int(max(g.max_degree, 1))
    )


def pack_design(scn) -> np.ndarray:
    """Per-edge design values, (M, DESIGN.width) (the envelope floor computed here).

    Parameters
    ----------
    scn : Scenario
        A validated scenario.

    Returns
    -------
    (M, DESIGN.width) float array
        Per edge, the columns of ``DESIGN``: ``d_des^2``, ``C_col``, ``C_con``, the
        distance envelope's floor, ``l_p``, ``rho_q0``, ``rho_q_inf``, ``l_q``, ``q_des``
        (3), ``rho_p_inf``, ``d_col^2`` and ``d_con^2``.
    """
    d = np.zeros((scn.n_edges, DESIGN.width))
    for name, value in (
        ("d2", scn.d_des**2),
        ("c_col", scn.c_col),
        ("c_con", scn.c_con),
        ("rho_p_floor", rho_p_floor(scn.rho_p_inf, scn.c_col, scn.c_con)),
        ("l_p", scn.l_p),
        ("rho_q0", scn.rho_q0),
        ("rho_q_inf", scn.rho_q_inf),
        ("l_q", scn.l_q),
        ("q_des", scn.q_des),
        ("rho_p_inf", scn.rho_p_inf),
        ("d_col2", scn.d_col**2),
        ("d_con2", scn.d_con**2),
    ):
        d[:, DESIGN.slice(name)] = np.asarray(value, dtype=float).reshape(scn.n_edges, -1)
    return d


def actuator_limits(scn) -> np.ndarray:
    """``(force_max x 3, torque_max x 3)`` [N, N m], ``inf`` where unbounded.

    Parameters
    ----------
    scn : Scenario
        A validated scenario.

    Returns
    -------
    (6,) float array
        The limit per component of ``u = (f, tau)``.
    """
    return np.array([scn.force_max] * 3 + [scn.torque_max] * 3, dtype=float)


def pack_physics(scn) -> Physics:
    """Integration and actuator settings.

    Parameters
    ----------
    scn : Scenario
        A validated scenario.

    Returns
    -------
    Physics
        ``dt`` [s], substeps per control period, gravity [m/s^2], the gust's decay per
        period (``exp(-T / gust_tau)``; -1 without gusts), its clip, ``theta_max = pi/2 -
        singularity_margin`` [rad] and the actuator limits (:func:`actuator_limits`).
    """
    gust_on = scn.gust_sigma[1] > 0
    decay = math.exp(-scn.control_period / scn.gust_tau) if gust_on else -1.0
    return Physics(
        float(scn.dt),
        int(scn.substeps),
        float(scn.gravity),
        float(decay),
        float(scn.gust_clip),
        math.pi / 2 - scn.singularity_margin,
        actuator_limits(scn),
    )


def pack_sampling(scn) -> SamplingSpec:
    """How episodes are drawn (formation ranges, parameter ranges, initial gust).

    Parameters
    ----------
    scn : Scenario
        A validated scenario.

    Returns
    -------
    SamplingSpec
        The explicit initial state (N, 12) when the scenario gives one, else the
        formation's sampling ranges; the plant's parameter ranges and the gust settings.
    """
    init = np.zeros((scn.n_agents, INIT.width))
    if not scn.is_sampled:
        st = scn.explicit_initial_state()
        init = np.concatenate([st.p, st.q, st.v, st.omega], axis=1).astype(float)
    if scn.is_sampled:
        lo, hi = scn.distance_range
        draw = (
            scn.clearance,
            lo,
            hi,
            scn.attitude_range,
            scn.attitude_spread,
            scn.speed_range,
            scn.angular_speed_range,
        )
    else:  # the formation is given: the sampling fields are unset and unused
        draw = (0.0,) * 7
    clearance, lo, hi, att_range, spread, speed, ang_speed = (float(v) for v in draw)
    ranges = np.zeros((RANGES.width, 2))
    for name, rng in (
        ("mass", scn.mass),
        ("inertia", scn.inertia),
        ("amp", scn.sinusoid_amplitude),
        ("freq", scn.sinusoid_frequency),
        ("a1", scn.sinusoid_a1),
        ("a2", scn.sinusoid_a2),
        ("bias", scn.bias),
        ("gust_sigma", scn.gust_sigma),
    ):
        ranges[RANGES.start(name)] = rng
    return SamplingSpec(
        explicit=not scn.is_sampled,
        init=_c(init),
        radius=_c(scn.radius),
        q_des=_c(scn.q_des),
        ranges=ranges,
        clearance=clearance,
        dist_lo=lo,
        dist_hi=hi,
        att_range=att_range,
        att_spread=spread,
        theta_max=math.pi / 2 - scn.singularity_margin,
        speed=speed,
        ang_speed=ang_speed,
        gust_on=bool(scn.gust_sigma[1] > 0),
        gust_clip=float(scn.gust_clip),
    )


def pack_setup(scn) -> Setup:
    """The shared records of a scenario.

    Parameters
    ----------
    scn : Scenario
        A validated scenario.

    Returns
    -------
    Setup
        :func:`pack_topology`, :func:`pack_design` and :func:`pack_physics` of ``scn``.
    """
    return Setup(pack_topology(scn), pack_design(scn), pack_physics(scn))


def new_batch(scn, n_copies: int) -> Batch:
    """Zeroed per-copy records for ``n_copies`` copies (every copy needs an episode start).

    Parameters
    ----------
    scn : Scenario
        A validated scenario.
    n_copies : int
        Number of copies B.

    Returns
    -------
    Batch
        Unit masses and inertias, identity attitudes, zero states and gusts; the edge
        monitor's minima at ``inf`` and maxima at ``-inf``.
    """
    b, n, m = int(n_copies), scn.n_agents, scn.n_edges
    plant = np.zeros((b, n, PLANT.width))
    plant[..., PLANT.slice("mass")] = 1.0
    plant[..., PLANT.slice("inertia")] = 1.0
    x = np.zeros((b, n, NX))
    x[..., X_QUAT] = 1.0
    state = TeamState(
        x,
        np.zeros((b, n, 6)),
        np.zeros(b, np.int64),
        np.zeros((b, n, INIT.width)),
        np.zeros((b, STATE_SIZE), np.uint64),
    )
    edge = np.full((b, m, MON_EDGE.width), np.inf)
    for name in ("win_d2_max", "max_d2"):
        edge[..., MON_EDGE.start(name)] = -np.inf
    monitor = Monitor(edge, np.full((b, n, MON_AGENT.width), np.inf), np.zeros((b, len(Count))))
    return Batch(plant, state, monitor)
