"""Work arrays of the compiled closed loop and the plan of one call.

One set of work arrays per chunk of copies, reused.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from ..core.jit import kernel
from ..core.records import EDGE_ERR, NX, OWN, SLOT, LocalView

__all__ = [
    "Method",
    "LoopPlan",
    "Recording",
    "Work",
    "make_work",
    "ADAPTIVE_STAGES",
    "XS",
    "X1",
    "U",
    "U0",
    "NOISE",
    "new_work",
]

#: Stages of the adaptive method (Dormand-Prince 5(4)).
ADAPTIVE_STAGES = 7


class Method(IntEnum):
    """How the closed loop is integrated (see :mod:`ppc_marl.sim.closed_loop`)."""

    ZOH = 0  # controller once per control period, held for K fixed RK4 steps
    RK4 = 1  # fixed-step RK4 at dt, controller at every stage (not converged)
    ADAPTIVE = 2  # Dormand-Prince 5(4) with error control and domain-aware rejection


class LoopPlan(NamedTuple):
    """What one call of a closed-loop kernel does."""

    n_periods: int  # control periods to run
    method: int  # a Method
    first: bool  # the call starts the episodes: initialize the controller's memory
    track_own: bool  # also track the controller's own envelope (PPC: velocity level)
    stop_on_exit: bool  # ADAPTIVE: end a copy's run at its first envelope exit
    rtol: float  # ADAPTIVE tolerances
    atol: float
    h_min: float  # ADAPTIVE: smallest step [s]; below it an exit is declared


class Recording(NamedTuple):
    """State and action every ``every`` periods: R = ceil(n_periods / every) + 1 rows.

    The last one the final state; ``every = 0`` records nothing.
    """

    every: int
    x: np.ndarray  # (R, B, N, NX)
    u: np.ndarray  # (R, B, N, 6)
    t: np.ndarray  # (R, B) sample times [s] (an exit ends a copy's samples early: NaN)


# widths as plain ints (numba reads module-level ints as constants, not Layout objects)
_SLOT_W, _OWN_W, _ERR_W = SLOT.width, OWN.width, EDGE_ERR.width

#: Rows of ``Work.stage`` beyond the stage derivatives, and of ``Work.act``.
XS, X1 = ADAPTIVE_STAGES, ADAPTIVE_STAGES + 1
U, U0, NOISE = 0, 1, 2
#: Rows of ``Work.amp`` beyond the stage factors: the sinusoid's rotation state (sin and
#: cos of omega_c t and of half a step) and a scratch row.
A_SIN, A_COS, A_SIN_H, A_COS_H, A_SCRATCH = range(ADAPTIVE_STAGES, ADAPTIVE_STAGES + 5)
_AMP_ROWS = ADAPTIVE_STAGES + 5


class Work(NamedTuple):
    """Scratch of one copy at a time."""

    stage: (
        np.ndarray
    )  # (ADAPTIVE_STAGES + 2, N, NX): stage derivatives, stage point XS, candidate X1
    act: np.ndarray  # (3, N, 6): applied action U [N, N m], an adaptive step's first U0, NOISE
    euler: np.ndarray  # (N, 3) ZYX angles of the last evaluated state
    err: np.ndarray  # (M, EDGE_ERR.width) edge errors and envelopes of the last evaluated state
    amp: np.ndarray  # (ADAPTIVE_STAGES + 5, N) sinusoid factors at the stage times, A_* rows
    held: np.ndarray  # (2, 4) holds (distance, orientation, own): one evaluation; a step's
    #                   sum, and in row 1 column 3 the clipped components of its first stage
    local: LocalView


@kernel(internal=True, allocates=True)
def make_work(n: int, m: int, kmax: int) -> Work:
    """Work arrays for an N-agent, M-edge team with largest degree ``kmax``."""
    local = LocalView(np.zeros((max(kmax, 1), _SLOT_W)), np.zeros(_OWN_W))
    return Work(
        np.zeros((ADAPTIVE_STAGES + 2, n, NX)),
        np.zeros((3, n, 6)),
        np.zeros((n, 3)),
        np.zeros((m, _ERR_W)),
        np.zeros((_AMP_ROWS, n)),
        np.zeros((2, 4)),
        local,
    )


def new_work(n: int, m: int, kmax: int) -> Work:
    """:func:`make_work` for Python callers (``make_work`` has no Python entry point)."""
    k = max(int(kmax), 1)
    return Work(
        np.zeros((ADAPTIVE_STAGES + 2, n, NX)),
        np.zeros((3, n, 6)),
        np.zeros((n, 3)),
        np.zeros((m, _ERR_W)),
        np.zeros((_AMP_ROWS, n)),
        np.zeros((2, 4)),
        LocalView(np.zeros((k, _SLOT_W)), np.zeros(_OWN_W)),
    )
