"""Compiled episode starts: one copy's draws, state and fresh bookkeeping.

A copy's start draws, from its own stream and in this order: the initial formation
(unless the scenario gives it, or the caller did), the team parameters
(:func:`~ppc_marl.core.sampling.sample_plant`) and the stationary initial gust. Then
it sets the state, zero time and fresh bookkeeping with the initial state tracked,
so the first period's window includes ``t = 0``.
"""

from __future__ import annotations

from ..core.arrays import copy2
from ..core.jit import kernel
from ..core.kinematics import quat_from_euler
from ..core.records import I_Q, I_V, I_W, P_GUST_SIGMA, X_QUAT, X_V, X_W
from ..core.rng import standard_normal
from ..core.sampling import sample_formation, sample_plant
from .monitor import reset_monitor, track
from .work import make_work

__all__ = ["start_copy", "start_copies"]


@kernel(internal=True)
def start_copy(b, given, spec, batch, setup, w) -> bool:
    """Start a new episode in copy ``b`` (see the module docstring).

    ``given``: ``batch.state.init[b]`` already holds the initial state (validated by
    the caller, whose stream is past the formation draw). Returns False when no valid
    formation was found (the copy's rows are then partly written).
    """
    state = batch.state
    st = state.stream[b]
    init = state.init[b]
    if not given:
        if spec.explicit:
            copy2(init, spec.init)
        elif not sample_formation(st, spec, setup.topo, init):
            return False
    x = state.x[b]
    for i in range(x.shape[0]):
        for c in range(3):
            x[i, c] = init[i, c]
            x[i, X_V + c] = init[i, I_V + c]
            x[i, X_W + c] = init[i, I_W + c]
        qw, qx, qy, qz = quat_from_euler(init[i, I_Q], init[i, I_Q + 1], init[i, I_Q + 2])
        x[i, X_QUAT], x[i, X_QUAT + 1], x[i, X_QUAT + 2], x[i, X_QUAT + 3] = qw, qx, qy, qz
    plant = batch.plant[b]
    sample_plant(st, spec, plant)
    gust = state.gust[b]
    for i in range(x.shape[0]):
        for c in range(6):
            if spec.gust_on:
                g = plant[i, P_GUST_SIGMA] * standard_normal(st)
                gust[i, c] = min(spec.gust_clip, max(-spec.gust_clip, g))
            else:
                gust[i, c] = 0.0
    state.periods[b] = 0
    reset_monitor(batch.monitor, b)
    track(x, 0.0, b, setup, batch.monitor, w, False)
    return True


@kernel
def start_copies(copies, given, spec, batch, setup, failed) -> None:
    """:func:`start_copy` for every copy in ``copies`` (K,) int64.

    ``failed`` (K,) is set where no formation was found. Serial: a few microseconds per
    copy.
    """
    w = make_work(batch.state.x.shape[1], setup.topo.ends.shape[0], setup.topo.max_degree)
    for k in range(copies.shape[0]):
        failed[k] = not start_copy(copies[k], given, spec, batch, setup, w)
