"""The records of an env's copies and the calls of the compiled step.

Shared by the ParallelEnv, with one copy, and the batched env.
"""

from __future__ import annotations

import numpy as np

from ..core.records import NX
from ..core.rng import seeded_states
from ..scenario.packing import new_batch, pack_sampling, pack_setup
from ..task.actions import action_box
from ..task.reward import N_TERMS, RewardWeights
from ..task.termination import terminate_mask
from .kernels import StepKernels
from .step import (
    AGENT_OUT,
    CHUNKS,
    COPY_OUT,
    EDGE_OUT,
    StepInput,
    StepOutput,
    TaskSpec,
    step_parallel,
)

__all__ = ["StepEngine", "PARALLEL_MIN_COPIES"]

#: Batches at least this large run on every core.
PARALLEL_MIN_COPIES = 16


class StepEngine:
    """``n_copies`` copies of a scenario's environment step.

    Parameters
    ----------
    scenario : Scenario
    n_copies : int
    weights : RewardWeights
    team_reward : bool
    terminate_on : tuple of str
    max_cycles : int
    n_slots : int
    observe_position : bool
    obs_dtype : numpy dtype (float32 or float64)
    autoreset : bool
    """

    def __init__(
        self,
        scenario,
        n_copies,
        *,
        weights: RewardWeights,
        team_reward: bool,
        terminate_on,
        max_cycles: int,
        n_slots: int,
        observe_position: bool,
        obs_dtype,
        autoreset: bool,
    ):
        self.scenario = scn = scenario
        self.n_copies = b = int(n_copies)
        self.setup = pack_setup(scn)
        self.spec = pack_sampling(scn)
        self.batch = new_batch(scn, b)
        # unseeded copies draw from fresh entropy, as np.random.default_rng() would
        fresh = np.random.SeedSequence().generate_state(b, dtype=np.uint64)
        self.batch.state.stream[:] = seeded_states([int(s) for s in fresh])
        self.box = action_box(self.setup.physics.u_max)
        self.task = TaskSpec(
            weights.as_array(),
            terminate_mask(terminate_on),
            self.box,
            bool(team_reward),
            int(max_cycles),
            int(n_slots),
            bool(observe_position),
            bool(autoreset),
        )
        self.obs_dtype = np.dtype(obs_dtype)
        self.obs_size = None
        n, m = scn.n_agents, scn.n_edges
        self._kernels = None  # StepKernels, for the records of the first start or step
        self._shapes = dict(
            agent=((b, n, AGENT_OUT.width), np.float64),
            terms=((b, N_TERMS, n), np.float64),
            u=((b, n, 6), np.float64),
            edge=((b, m, EDGE_OUT.width), np.float64),
            flags=((b, m, 3), np.float64),
            copy=((b, COPY_OUT.width), np.int64),
        )

    @property
    def kernels(self) -> StepKernels | None:
        """The builds the engine calls (None before its first start or step)."""
        return self._kernels

    @property
    def state(self):
        """Each copy's dynamic state (the batch's ``TeamState``)."""
        return self.batch.state

    @property
    def monitor(self):
        """Each copy's envelope bookkeeping (the batch's ``Monitor``)."""
        return self.batch.monitor

    @property
    def plant(self) -> np.ndarray:
        """Each copy's team parameters (B, N, PLANT.width)."""
        return self.batch.plant

    @property
    def t(self) -> np.ndarray:
        """Each copy's time since its episode started, (B,) [s]."""
        ph = self.setup.physics
        return self.batch.state.periods * (ph.substeps * ph.dt)

    def seed(self, copies, seeds) -> None:
        """Give copies ``copies`` the streams of ``np.random.default_rng(seed)``."""
        self.batch.state.stream[np.asarray(copies, dtype=np.int64)] = seeded_states(seeds)

    def step(self, frozen: np.ndarray, actions: np.ndarray, size: int) -> StepOutput:
        """One control period of every copy not ``frozen`` (B,) bool, raw actions (B, N, 6).

        The actions are float64; with ``autoreset`` a copy that finished starts its next
        episode (``copy[:, C_FAILED]`` marks one whose formation could not be drawn). Every
        output array is fresh (the caller may keep them).
        """
        b = self.n_copies
        out, args = self.step_arguments(frozen, actions, size)
        kernels = self._builds()
        serial = kernels.step(args)
        if b >= PARALLEL_MIN_COPIES and kernels.parallel_ready(args):
            step_parallel(min(b, CHUNKS), *args)
        else:
            serial(0, b, *args)
        return out

    def _builds(self) -> StepKernels:
        """The kernels' builds for the current records (chosen again if one was replaced).

        ``max_cycles`` replaces the task record.
        """
        records = (self.batch, self.setup, self.spec, self.task)
        if self._kernels is None or not self._kernels.owns(records):
            self._kernels = StepKernels(records)
        return self._kernels

    def step_arguments(self, frozen, actions, size: int) -> tuple[StepOutput, tuple]:
        """Fresh outputs and the arguments of the step kernels after the chunk bounds.

        ``frozen`` and ``actions`` made C-contiguous bool and float64: a compiled build is
        chosen once for these types, see :class:`StepKernels`.
        """
        b = self.n_copies
        n = self.scenario.n_agents
        out = StepOutput(
            obs=np.empty((b, n, size), self.obs_dtype),
            term_obs=np.empty((b, n, size), self.obs_dtype),
            term_x=np.empty((b, n, NX)),
            **{k: np.empty(shape, dtype) for k, (shape, dtype) in self._shapes.items()},
        )
        inputs = StepInput(
            np.ascontiguousarray(frozen, dtype=np.bool_).reshape(b),
            np.ascontiguousarray(actions, dtype=np.float64).reshape(b, n, 6),
        )
        return out, (inputs, *self.batch, *self.setup, self.spec, self.task, out)

    def start(self, copies, obs: np.ndarray, given: bool = False) -> np.ndarray:
        """New episodes in ``copies``, their first observations into ``obs`` (B, N, size).

        ``given``: their ``state.init`` rows hold validated initial states (streams past the
        formation draw). Returns the failed flags (a formation could not be drawn).
        """
        idx = np.ascontiguousarray(copies, dtype=np.int64)
        failed = np.zeros(len(idx), dtype=bool)
        if len(idx):
            args = (idx, bool(given), self.spec, self.batch, self.setup, self.task, obs, failed)
            self._builds().start(args)(*args)
        return failed
