"""The environments' compiled step and episode start, shared by every env.

:func:`step_range` (and :func:`step_parallel`, chunks of copies on every core), per
copy and with no Python work per copy: clip and scale the actions, run one control
period with them held (:func:`~ppc_marl.sim.closed_loop.held_period`: K RK4 steps,
bookkeeping at each), draw the period's gust noise from the copy's own stream, score
the period (:func:`~ppc_marl.task.reward.score`), decide the episode's end and
observe; a copy whose episode ended starts its next one at once when the task says
``autoreset`` (its terminal observation kept in ``term_obs``), in the same parallel
pass. A ``frozen`` copy (finished, without autoreset) is only observed.

:func:`start_range` starts new episodes in chosen copies (draws from each copy's
stream, or the initial state given in ``state.init``) and observes them: an env's
``reset`` and the batched env's ``reset``.

:class:`~ppc_marl.environments.parallel.FormationParallelEnv` is the one-copy view of
these kernels, :class:`~ppc_marl.environments.batch.FormationBatchEnv` the batched one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from ..core.arrays import copy2, fill2
from ..core.jit import kernel
from ..core.layout import Layout
from ..core.records import E_EP, E_EQ, ME_WIN_MP, ME_WIN_MQ, Batch, Count, Setup
from ..sim.closed_loop import draw_gust, held_period
from ..sim.episode import start_copy
from ..sim.monitor import reset_window
from ..sim.work import NOISE, U, make_work
from ..task.actions import clip_and_scale
from ..task.observation import observe, observe_state
from ..task.reward import score
from ..task.termination import end_reason

__all__ = [
    "TaskSpec",
    "StepInput",
    "StepOutput",
    "AGENT_OUT",
    "EDGE_OUT",
    "COPY_OUT",
    "step_range",
    "step_parallel",
    "start_range",
    "CHUNKS",
]

#: Chunks of copies handed to the threads by :func:`step_parallel`.
CHUNKS = 64


class TaskSpec(NamedTuple):
    """The task's settings of an env (shared by every copy)."""

    weights: np.ndarray  # (N_TERMS,) reward weights
    terminate: np.ndarray  # (len(REASONS),) bool, termination.terminate_mask
    box: np.ndarray  # (4, 6) task.actions.action_box
    team_reward: bool
    max_cycles: int
    n_slots: int
    with_position: bool
    autoreset: bool  # a finished copy starts its next episode within the step


class StepInput(NamedTuple):
    """What one call steps with, per copy."""

    frozen: np.ndarray  # (B,) bool: only observed (finished, without autoreset)
    actions: np.ndarray  # (B, N, 6) float64 raw actions


#: Columns of ``StepOutput.agent`` (B, N, width), ``.edge`` (B, M, width), ``.copy`` (B, width).
AGENT_OUT = Layout(("reward", 1), ("cost", 1), ("saturated", 1))
EDGE_OUT = Layout(("e_p", 1), ("e_q", 3), ("margin", 1))  # at the step's end; worst margin of it
COPY_OUT = Layout(("reason", 1), ("truncated", 1), ("done", 1), ("failed", 1), ("periods", 1))
A_REWARD, A_COST, A_SATURATED = AGENT_OUT.start("reward", "cost", "saturated")
O_EP, O_EQ, O_MARGIN = EDGE_OUT.start("e_p", "e_q", "margin")
C_REASON, C_TRUNCATED, C_DONE, C_FAILED, C_PERIODS = COPY_OUT.start(*COPY_OUT.names)


class StepOutput(NamedTuple):
    """What one call returns, per copy (written by the kernel)."""

    obs: np.ndarray  # (B, N, size) after the step (after an autoreset: the new episode's)
    term_obs: np.ndarray  # (B, N, size) the last observation of an episode that ended
    term_x: np.ndarray  # (B, N, NX) its last state (written only under autoreset)
    agent: np.ndarray  # (B, N, AGENT_OUT) reward, cost, saturated (the action was clipped)
    terms: np.ndarray  # (B, N_TERMS, N) reward terms
    u: np.ndarray  # (B, N, 6) applied force and torque [N, N m]
    edge: np.ndarray  # (B, M, EDGE_OUT) e_p [m^2], e_q [rad], worst normalized margin
    flags: np.ndarray  # (B, M, 3) task.reward.FLAG_NAMES
    copy: np.ndarray  # (B, COPY_OUT) int64: reason (task.termination.REASONS), truncated,
    #                   done, failed (the autoreset could not draw a valid formation),
    #                   periods (the episode's length at the step's end, before a reset)


@kernel(internal=True)
def _clear(b, out) -> None:
    fill2(out.agent[b], 0.0)
    fill2(out.terms[b], 0.0)
    fill2(out.flags[b], 0.0)
    fill2(out.u[b], 0.0)
    fill2(out.edge[b], 0.0)
    for c in range(out.copy.shape[1]):
        out.copy[b, c] = 0


@kernel(inline=True)
def _step(b, actions, batch, setup, task, out, w, scratch) -> None:
    """One control period of copy ``b`` with its actions (N, 6) (see the module docstring).

    ``scratch`` (2, N, 6): normalized actions; costs and clipping flags.
    """
    state, monitor, physics = batch.state, batch.monitor, setup.physics
    x = state.x[b]
    norm, costs, sat = scratch[0], scratch[1, :, 0], scratch[1, :, 1]
    u = w.act[U]
    clip_and_scale(actions[b], task.box, norm, u, sat)
    copy2(out.u[b], u)
    period = physics.substeps * physics.dt
    me = monitor.edge[b]
    if state.periods[b] > 0:  # the first period's window already holds t = 0
        reset_window(me)
    sing_before = monitor.counts[b, Count.SING_STEPS]
    monitor.counts[b, Count.EVALS] += 1
    alive = held_period(b, state.periods[b] * period, batch, setup, w)
    if alive:
        draw_gust(state, b, batch.plant[b], physics, w.act[NOISE])
    state.periods[b] += 1
    diverged = not alive
    oe = out.edge[b]
    for k in range(oe.shape[0]):  # the last step's bookkeeping left the errors at t1
        oe[k, O_EP] = np.inf if diverged else w.err[k, E_EP]
        for c in range(3):
            oe[k, O_EQ + c] = np.nan if diverged else w.err[k, E_EQ + c]
        oe[k, O_MARGIN] = min(me[k, ME_WIN_MP], me[k, ME_WIN_MQ])
    score(
        w.err,
        norm,
        me,
        setup.design,
        setup.topo,
        task.weights,
        task.team_reward,
        diverged,
        out.terms[b],
        costs,
        out.flags[b],
    )
    oa = out.agent[b]
    for i in range(x.shape[0]):
        r = 0.0
        for j in range(out.terms.shape[1]):
            r += out.terms[b, j, i]
        oa[i, A_REWARD] = r
        oa[i, A_COST] = costs[i]
        oa[i, A_SATURATED] = sat[i]
    singular = monitor.counts[b, Count.SING_STEPS] > sing_before
    code = end_reason(diverged, out.flags[b], singular, task.terminate)
    truncated = code == 0 and state.periods[b] >= task.max_cycles
    out.copy[b, C_REASON] = code
    out.copy[b, C_TRUNCATED] = truncated
    out.copy[b, C_DONE] = code > 0 or truncated
    if diverged:
        fill2(out.obs[b], 0.0)  # finite; the state itself is not
    else:
        observe(
            x, state.periods[b] * period, task.n_slots, task.with_position, setup, w, out.obs[b]
        )
    if code > 0 or truncated:
        copy2(out.term_obs[b], out.obs[b])


@kernel
def step_range(
    lo, hi, inputs, plant, state, monitor, topo, design, physics, spec, task, out
) -> None:
    """Copies ``lo .. hi - 1`` (serial): one control period each with its raw actions.

    Or only an observation where frozen (``inputs``: :class:`StepInput`); under
    ``task.autoreset`` a copy that finished starts its next episode (``spec``: the
    scenario's :class:`~ppc_marl.core.records.SamplingSpec`). The records come unpacked (a
    ``Batch`` and a ``Setup``): numba's ``prange`` cannot pass nested records to
    :func:`step_parallel`'s body.
    """
    batch, setup = Batch(plant, state, monitor), Setup(topo, design, physics)
    n = batch.state.x.shape[1]
    w = make_work(n, setup.topo.ends.shape[0], setup.topo.max_degree)
    scratch = np.zeros((2, n, 6))
    period = setup.physics.substeps * setup.physics.dt
    frozen = inputs.frozen
    for b in range(lo, hi):
        _clear(b, out)
        if frozen[b] and batch.monitor.counts[b, Count.DIVERGED] > 0:
            fill2(out.obs[b], 0.0)  # as at its last step: the state itself is not finite
        elif frozen[b]:
            observe_state(
                batch.state.x[b],
                batch.state.periods[b] * period,
                task.n_slots,
                task.with_position,
                setup,
                w,
                out.obs[b],
            )
        else:
            _step(b, inputs.actions, batch, setup, task, out, w, scratch)
        out.copy[b, C_PERIODS] = batch.state.periods[b]  # before an autoreset zeroes it
        if task.autoreset and out.copy[b, C_DONE] > 0:  # never a frozen copy (_clear)
            copy2(out.term_x[b], batch.state.x[b])
            if start_copy(b, False, spec, batch, setup, w):
                x = batch.state.x[b]
                observe(x, 0.0, task.n_slots, task.with_position, setup, w, out.obs[b])
            else:
                out.copy[b, C_FAILED] = 1


@kernel(parallel=True)
def step_parallel(
    n_chunks, inputs, plant, state, monitor, topo, design, physics, spec, task, out
) -> None:
    """:func:`step_range` with ``n_chunks`` chunks of copies spread over the cores.

    The parallel body is only that call: the writes happen in the serial kernel.
    """
    nb = inputs.frozen.shape[0]
    for ch in prange(n_chunks):
        step_range(
            ch * nb // n_chunks,
            (ch + 1) * nb // n_chunks,
            inputs,
            plant,
            state,
            monitor,
            topo,
            design,
            physics,
            spec,
            task,
            out,
        )


@kernel
def start_range(copies, given, spec, batch, setup, task, obs, failed) -> None:
    """A new episode in each copy of ``copies`` (K,) int64, its first observation in ``obs``.

    ``obs`` is (B, N, size); ``given``: ``state.init`` of those copies holds their initial
    states (validated, streams past the formation draw); ``failed`` (K,) bool is set where
    no valid formation was found.
    """
    n = batch.state.x.shape[1]
    w = make_work(n, setup.topo.ends.shape[0], setup.topo.max_degree)
    for k in range(copies.shape[0]):
        b = copies[k]
        failed[k] = not start_copy(b, given, spec, batch, setup, w)
        if not failed[k]:
            observe(batch.state.x[b], 0.0, task.n_slots, task.with_position, setup, w, obs[b])
