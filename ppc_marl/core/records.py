"""Named records that the compiled kernels take, and the column layouts of their arrays.

Records are ``typing.NamedTuple`` of arrays and scalars: numba types them as structs,
caches the kernels that take them, and passes them through ``prange`` loops when the
writes happen in a serial function called from the loop body. Each record holds few,
wide arrays whose columns are named by a :class:`~ppc_marl.core.layout.Layout` (see
there why); the ``*_`` constants below are those columns' offsets, derived from the
layouts. Shapes use ``B`` copies, ``N`` agents, ``M = N - 1`` edges, ``K`` the largest
degree. Every record is built in one place, :mod:`ppc_marl.scenario.packing`.

The state of one agent is ``NX = 13`` floats: ``X_P`` position [m], ``X_QUAT`` unit
quaternion ``(w, x, y, z)`` body to inertial, ``X_V`` inertial velocity [m/s], ``X_W``
body angular velocity [rad/s].
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from .layout import Layout

__all__ = [
    "NX",
    "X_P",
    "X_QUAT",
    "X_V",
    "X_W",
    "DESIGN",
    "PLANT",
    "MON_EDGE",
    "MON_AGENT",
    "RANGES",
    "SLOT",
    "OWN",
    "INIT",
    "EDGE_ERR",
    "Topology",
    "Physics",
    "TeamState",
    "Monitor",
    "Count",
    "COUNT_NAMES",
    "LocalView",
    "SamplingSpec",
    "Setup",
    "Batch",
    "Law",
]

NX = 13
X_P, X_QUAT, X_V, X_W = 0, 3, 7, 10

#: Per-edge design values (``Setup.design``, (M, width)), what every controller may know.
DESIGN = Layout(
    ("d2", 1),  # d_des^2 [m^2]
    ("c_col", 1),  # C_col [m^2]
    ("c_con", 1),  # C_con [m^2]
    ("rho_p_floor", 1),  # rho_p(inf) of the normalized envelope: rho_p_inf / max(C)
    ("l_p", 1),  # [1/s]
    ("rho_q0", 1),  # [rad]
    ("rho_q_inf", 1),  # [rad]
    ("l_q", 1),  # [1/s]
    ("q_des", 3),  # [rad]
    ("rho_p_inf", 1),  # steady-state band of |e_p| [m^2]
    ("d_col2", 1),  # squared collision distance [m^2]
    ("d_con2", 1),  # squared connectivity distance [m^2]
)
D_D2, D_C_COL, D_C_CON, D_RHO_P_FLOOR, D_L_P, D_RHO_Q0, D_RHO_Q_INF, D_L_Q, D_Q_DES = DESIGN.start(
    "d2", "c_col", "c_con", "rho_p_floor", "l_p", "rho_q0", "rho_q_inf", "l_q", "q_des"
)
D_RHO_P_INF, D_D_COL2, D_D_CON2 = DESIGN.start("rho_p_inf", "d_col2", "d_con2")

#: Each copy's team parameters (``Batch.plant``, (B, N, width)), drawn per episode and
#: unknown to every controller.
PLANT = Layout(
    ("mass", 1),  # [kg]
    ("inertia", 3),  # principal moments [kg m^2]
    ("amp", 1),  # sinusoid amplitude A
    ("freq", 1),  # sinusoid frequency omega_c [rad/s]
    ("a1", 1),
    ("a2", 1),
    ("bias", 6),  # constant bias [N, N m]
    ("gust_sigma", 1),  # stationary gust std [N, N m]
)
P_MASS, P_INERTIA, P_AMP, P_FREQ, P_A1, P_A2, P_BIAS, P_GUST_SIGMA = PLANT.start(
    "mass", "inertia", "amp", "freq", "a1", "a2", "bias", "gust_sigma"
)

#: Per-edge bookkeeping (``Monitor.edge``, (B, M, width)). ``win_*``: the current
#: control period (reset at its start); the others: the episode. Margins are
#: normalized (1 at zero error, 0 on the bound, negative outside); ``t_*`` are first
#: times of an event [s] (``inf``: never).
MON_EDGE = Layout(
    ("win_mp", 1),
    ("win_mq", 1),
    ("win_d2_min", 1),
    ("win_d2_max", 1),
    ("min_mp", 1),
    ("min_mq", 1),
    ("min_d2", 1),
    ("max_d2", 1),
    ("t_exit_p", 1),
    ("t_exit_q", 1),
    ("t_coll", 1),
    ("t_conn", 1),
)
(
    ME_WIN_MP,
    ME_WIN_MQ,
    ME_WIN_D2_MIN,
    ME_WIN_D2_MAX,
    ME_MIN_MP,
    ME_MIN_MQ,
    ME_MIN_D2,
    ME_MAX_D2,
    ME_T_EXIT_P,
    ME_T_EXIT_Q,
    ME_T_COLL,
    ME_T_CONN,
) = MON_EDGE.start(*MON_EDGE.names)
#: Per-agent bookkeeping of the controller's own envelope (``Monitor.agent``, (B, N, 2)).
MON_AGENT = Layout(("min_mv", 1), ("t_exit_v", 1))
MA_MIN_MV, MA_T_EXIT_V = MON_AGENT.start("min_mv", "t_exit_v")

#: Rows of ``SamplingSpec.ranges`` (each a [lo, hi] pair).
RANGES = Layout(
    ("mass", 1),
    ("inertia", 1),
    ("amp", 1),
    ("freq", 1),
    ("a1", 1),
    ("a2", 1),
    ("bias", 1),
    ("gust_sigma", 1),
)
R_MASS, R_INERTIA, R_AMP, R_FREQ, R_A1, R_A2, R_BIAS, R_GUST_SIGMA = RANGES.start(*RANGES.names)
#: Columns of an initial-state row (N, 12).
INIT = Layout(("p", 3), ("q", 3), ("v", 3), ("omega", 3))
I_P, I_Q, I_V, I_W = INIT.start("p", "q", "v", "omega")

#: A team's edge errors and envelopes at one state and time (work array (M, width)).
EDGE_ERR = Layout(("e_p", 1), ("e_q", 3), ("rho_p", 1), ("rho_q", 1))  # [m^2], [rad], -, [rad]
E_EP, E_EQ, E_RHO_P, E_RHO_Q = EDGE_ERR.start("e_p", "e_q", "rho_p", "rho_q")

#: One neighbour slot of a :class:`LocalView` (``slots``, (K, width)).
SLOT = Layout(
    ("rel_p", 3),  # p_i - p_j [m]
    ("e_q", 3),  # the edge's orientation error as seen from i, D_ik e_q,k [rad]
    ("e_p", 1),  # |p_i - p_j|^2 - d_k^2 [m^2]
    ("d2", 1),  # d_k^2 [m^2]
    ("c_col", 1),
    ("c_con", 1),
    ("rho_p", 1),  # normalized distance envelope
    ("rho_q", 1),  # orientation envelope [rad]
)
L_REL_P, L_E_Q, L_E_P, L_D2, L_C_COL, L_C_CON, L_RHO_P, L_RHO_Q = SLOT.start(*SLOT.names)
#: The agent's own part of a :class:`LocalView` (``own``, (width,)).
OWN = Layout(("vel", 6), ("euler", 3))  # v [m/s] (inertial), omega [rad/s] (body); ZYX [rad]
L_VEL, L_EULER = OWN.start("vel", "euler")


class Topology(NamedTuple):
    """The tree at t = 0 (``Graph``): edge ends and every agent's incidences.

    Edge ``k`` is ``ends[k] = (tail, head)``; agent ``i``'s incidences are rows
    ``ptr[i]:ptr[i + 1]`` of ``inc``: ``(neighbour, edge, sign)`` with ``sign = D[i, k]``
    (+1 at the tail, -1 at the head), by edge order.
    """

    ends: np.ndarray  # (M, 2) int64
    ptr: np.ndarray  # (N + 1,) int64
    inc: np.ndarray  # (2M, 3) int64
    max_degree: int


class Physics(NamedTuple):
    """Integration and actuator settings shared by every copy."""

    dt: float  # physics step [s]
    substeps: int  # physics steps per control period K
    gravity: float  # [m/s^2]
    gust_decay: float  # exp(-T / gust_tau) per period; < 0: gusts off
    gust_clip: float  # [N, N m]
    theta_max: float  # pi/2 - singularity_margin [rad]
    u_max: np.ndarray  # (6,) actuator limits [N, N m] (inf: none)


class Setup(NamedTuple):
    """The scenario's records, shared by every copy."""

    topo: Topology
    design: np.ndarray  # (M, DESIGN.width)
    physics: Physics


class TeamState(NamedTuple):
    """Each copy's dynamic state."""

    x: np.ndarray  # (B, N, NX)
    gust: np.ndarray  # (B, N, 6) held gust [N, N m]
    periods: np.ndarray  # (B,) int64 control periods since the episode started
    init: np.ndarray  # (B, N, 12) the episode's initial state (INIT columns)
    stream: np.ndarray  # (B, STATE_SIZE) uint64 random stream (ppc_marl.core.rng)


class Count(IntEnum):
    """Columns of ``Monitor.counts``: events counted over the episode."""

    HELD_P = 0  # distance errors a controller held at their bound (every evaluation)
    HELD_Q = 1  # orientation errors held
    HELD_V = 2  # velocity errors held (PPC's own envelope)
    SAT_COMPONENTS = 3  # saturated force/torque components (every evaluation)
    SAT_EVALS = 4  # evaluations with any component saturated
    EVALS = 5  # controller evaluations (or held actions applied)
    VIOL_STEPS = 6  # physics steps with a distance/orientation envelope left
    VVIOL_STEPS = 7  # physics steps with the controller's own envelope left
    COLL_STEPS = 8  # physics steps with an edge at or below d_col
    CONN_STEPS = 9  # physics steps with an edge at or beyond d_con
    SING_STEPS = 10  # physics steps with an agent within singularity_margin of |theta| = pi/2
    STEPS = 11  # physics steps taken (accepted steps of an adaptive method)
    U2 = 12  # integral of sum_i |u_i|^2 dt
    DIVERGED = 13  # 1 when the state became non-finite or degenerate (the copy stopped)
    REJECTED = 14  # adaptive method: steps rejected for their error estimate
    DOMAIN_REJECTED = 15  # adaptive method: steps rejected because a stage left a domain
    RHS_EVALS = 16  # right-hand-side evaluations of the closed loop
    EXITED = 17  # adaptive method: 1 when the run ended at an envelope exit


#: Names of the counts, in column order (lower case of :class:`Count`).
COUNT_NAMES = tuple(c.name.lower() for c in Count)


class Monitor(NamedTuple):
    """Envelope bookkeeping of every copy, updated at every physics step."""

    edge: np.ndarray  # (B, M, MON_EDGE.width)
    agent: np.ndarray  # (B, N, MON_AGENT.width)
    counts: np.ndarray  # (B, len(Count)) float64


class Batch(NamedTuple):
    """The per-copy records (leading axis B)."""

    plant: np.ndarray  # (B, N, PLANT.width)
    state: TeamState
    monitor: Monitor


class LocalView(NamedTuple):
    """What agent ``i`` knows: one row per neighbour slot (work arrays, reused).

    Filled from the team state (:func:`ppc_marl.core.formation.gather_view`) or from an
    observation (:func:`ppc_marl.task.observation.view_from_observation`); every
    controller's law reads only this.
    """

    slots: np.ndarray  # (K, SLOT.width)
    own: np.ndarray  # (OWN.width,)


class SamplingSpec(NamedTuple):
    """How a scenario draws an episode (formation, team parameters, initial gust)."""

    explicit: bool  # the formation is given (init), not drawn
    init: np.ndarray  # (N, 12) the given initial state (INIT columns)
    radius: np.ndarray  # (N,) [m]
    q_des: np.ndarray  # (M, 3) [rad]
    ranges: np.ndarray  # (len(RANGES), 2) [lo, hi] per RANGES row; bias: magnitudes
    clearance: float  # [m]
    dist_lo: float  # [m]
    dist_hi: float
    att_range: float  # [rad]
    att_spread: float  # [rad]
    theta_max: float  # [rad]
    speed: float  # [m/s]
    ang_speed: float  # [rad/s]
    gust_on: bool
    gust_clip: float


class Law(NamedTuple):
    """A controller's compiled parameters and its per-agent memory (B, N, width)."""

    params: tuple
    mem: np.ndarray
