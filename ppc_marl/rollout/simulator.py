"""B copies of a scenario's team in closed loop with a registered controller.

Knows nothing of rewards or observations. An episode draws from each copy's own
stream (:mod:`ppc_marl.core.rng`) in a fixed order: the initial formation (unless the
scenario or the caller gives it), the team parameters, the initial gust, then one
gust-noise block per control period, drawn at the period's end. Copy ``b`` reset with
seed ``s`` therefore starts exactly as ``parallel_env(...).reset(seed=s)``.
"""

from __future__ import annotations

import numpy as np

from ..controllers import controller as get_controller
from ..core.records import (
    INIT,
    MA_MIN_MV,
    ME_MAX_D2,
    ME_MIN_D2,
    ME_MIN_MP,
    ME_MIN_MQ,
    NX,
    Count,
    Law,
)
from ..core.rng import seeded_states
from ..scenario import InitialState, Scenario
from ..scenario.packing import new_batch, pack_sampling, pack_setup
from ..sim.closed_loop import closed_loop, closed_loop_parallel
from ..sim.episode import start_copies
from ..sim.work import LoopPlan, Method, Recording

__all__ = ["TeamSimulator", "METHODS", "PARALLEL_MIN_COPIES", "DEFAULT_RTOL", "DEFAULT_ATOL"]

#: ``simulate``'s methods (see :mod:`ppc_marl.sim.closed_loop`).
METHODS = {"zoh": Method.ZOH, "rk4": Method.RK4, "continuous": Method.ADAPTIVE}
#: Batches at least this large run on every core.
PARALLEL_MIN_COPIES = 16
#: Chunks of copies the multi-core kernel hands out.
CHUNKS = 64
#: Default tolerances of ``method="continuous"`` (see the README's reproduction table).
DEFAULT_RTOL = 1e-10
DEFAULT_ATOL = 1e-11
#: Smallest adaptive step [s]; a step that would need to be smaller is an envelope exit.
DEFAULT_H_MIN = 1e-12


class TeamSimulator:
    """B copies of a scenario's team, their episode records and bookkeeping.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario.
    n_copies : int
        Number of independent copies B, at least 1.

    Raises
    ------
    ValueError
        If ``n_copies`` is a bool or below 1.
    """

    def __init__(self, scenario: Scenario, n_copies: int = 1):
        if isinstance(n_copies, bool) or int(n_copies) < 1:
            raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        self.scenario = scenario
        self.n_copies = int(n_copies)
        self.setup = pack_setup(scenario)
        self.spec = pack_sampling(scenario)
        self.batch = new_batch(scenario, self.n_copies)
        fresh = np.random.SeedSequence().generate_state(self.n_copies, dtype=np.uint64)
        self.batch.state.stream[:] = seeded_states([int(s) for s in fresh])
        self._laws: dict[str, Law] = {}
        self._fresh: set[str] = set()

    # ------------------------------------------------------------------ views
    @property
    def x(self) -> np.ndarray:
        """State (B, N, NX)."""
        return self.batch.state.x

    @property
    def t(self) -> np.ndarray:
        """Time of each copy since its episode started, (B,) [s]."""
        ph = self.setup.physics
        return self.batch.state.periods * (ph.substeps * ph.dt)

    @property
    def plant(self) -> np.ndarray:
        """Team parameters (B, N, PLANT.width)."""
        return self.batch.plant

    @property
    def gust(self) -> np.ndarray:
        """The gust held in the current control period (B, N, 6) [N, N m]."""
        return self.batch.state.gust

    @property
    def counts(self) -> np.ndarray:
        """Event counts (B, len(Count))."""
        return self.batch.monitor.counts

    @property
    def min_mp(self) -> np.ndarray:
        """Smallest normalized distance margin of each edge so far (B, M)."""
        return self.batch.monitor.edge[..., ME_MIN_MP]

    @property
    def min_mq(self) -> np.ndarray:
        """Smallest normalized orientation margin of each edge so far (B, M)."""
        return self.batch.monitor.edge[..., ME_MIN_MQ]

    @property
    def min_mv(self) -> np.ndarray:
        """Smallest normalized margin of the controller's own envelope per agent (B, N)."""
        return self.batch.monitor.agent[..., MA_MIN_MV]

    @property
    def min_d2(self) -> np.ndarray:
        """Smallest squared length of each edge so far (B, M) [m^2]."""
        return self.batch.monitor.edge[..., ME_MIN_D2]

    @property
    def max_d2(self) -> np.ndarray:
        """Largest squared length of each edge so far (B, M) [m^2]."""
        return self.batch.monitor.edge[..., ME_MAX_D2]

    @property
    def initial_states(self) -> list[InitialState]:
        """Each copy's initial state of its current episode."""
        return [
            InitialState(*(np.array(a[:, INIT.slice(k)]) for k in INIT.names))
            for a in self.batch.state.init
        ]

    def memory(self, controller: str) -> np.ndarray | None:
        """A controller's per-agent memory (PPC: ``rho_v(0)``), or None.

        Parameters
        ----------
        controller : str
            A registered controller's name.

        Returns
        -------
        (B, N, width) float array or None
            The memory of the law (not a copy), or None when the controller has not run
            on this batch.
        """
        law = self._laws.get(controller)
        return None if law is None else law.mem

    # ------------------------------------------------------------------ episode
    def reset(
        self,
        seeds=None,
        *,
        streams: np.ndarray | None = None,
        initial: InitialState | list[InitialState] | None = None,
    ) -> None:
        """Start an episode in every copy.

        Parameters
        ----------
        seeds : sequence of int, optional
            Copy ``b`` draws from ``np.random.default_rng(seeds[b])``; default
            ``range(B)``.
        streams : (B, STATE_SIZE) uint64 array, optional
            Generator states to continue instead (they win over ``seeds``).
        initial : InitialState or list of InitialState, optional
            One state for every copy, or one per copy (validated); replaces the
            scenario's own formation.

        Raises
        ------
        ValueError
            If there is not one seed or one initial state per copy, an initial state
            violates a t = 0 condition, or a valid formation could not be sampled.
        """
        b = self.n_copies
        if streams is not None:
            self.batch.state.stream[:] = np.asarray(streams, dtype=np.uint64).reshape(b, -1)
        else:
            seeds = list(range(b)) if seeds is None else list(seeds)
            if len(seeds) != b:
                raise ValueError(f"need one seed per copy ({b}), got {len(seeds)}")
            self.batch.state.stream[:] = seeded_states(seeds)
        given = initial is not None
        if given:
            inits = list(initial) if isinstance(initial, (list, tuple)) else [initial] * b
            if len(inits) != b:
                raise ValueError(f"need one initial state per copy ({b}), got {len(inits)}")
            for k, st in enumerate(inits):
                self.scenario.check_initial_state(st)
                self.batch.state.init[k] = np.concatenate([st.p, st.q, st.v, st.omega], axis=1)
        failed = np.zeros(b, dtype=bool)
        start_copies(np.arange(b, dtype=np.int64), given, self.spec, self.batch, self.setup, failed)
        if failed.any():
            raise ValueError(
                f"scenario {self.scenario.name!r}: could not sample a valid initial formation "
                f"for copy {int(np.argmax(failed))}"
            )
        self._fresh = set(self._laws)

    # ------------------------------------------------------------------ stepping
    def law(self, controller: str, options: dict | None = None) -> Law:
        """The compiled law of ``controller`` for this batch (memory kept per episode).

        Parameters
        ----------
        controller : str
            A registered controller's name.
        options : dict, optional
            The controller's options; given, the parameters are packed again and the
            memory is cleared.

        Returns
        -------
        Law
            ``(params, mem)``, ``mem`` of shape (B, N, ``mem_width``) (NaN until the law
            initializes it).

        Raises
        ------
        ValueError
            If ``controller`` is not registered.
        TypeError
            If an option is unknown.
        """
        ctrl = get_controller(controller)
        if controller not in self._laws or options:
            params = ctrl.pack(self.scenario, **(options or {}))
            mem = np.full((self.n_copies, self.scenario.n_agents, ctrl.mem_width), np.nan)
            self._laws[controller] = Law(params, mem)
            self._fresh.add(controller)
        return self._laws[controller]

    def advance(
        self,
        n_periods: int,
        controller: str = "ppc",
        method: str = "zoh",
        *,
        record_every: int = 0,
        options: dict | None = None,
        rtol: float = DEFAULT_RTOL,
        atol: float = DEFAULT_ATOL,
        h_min: float = DEFAULT_H_MIN,
        stop_on_exit: bool = True,
    ) -> Recording:
        """Run ``n_periods`` control periods of every copy in place with ``controller``.

        Parameters
        ----------
        n_periods : int
            Control periods to run.
        controller : str
            A registered controller's name.
        method : {"zoh", "rk4", "continuous"}
            The controller once per control period, held over K RK4 steps
            (``"zoh"``); fixed-step RK4 at ``dt`` with the controller at every stage
            (``"rk4"``); or Dormand-Prince 5(4) with error control, the controller in
            continuous time (``"continuous"``).
        record_every : int
            Record every ``record_every``-th period start (0: no recording).
        options : dict, optional
            The controller's options.
        rtol, atol, h_min : float
            The adaptive method's tolerances and smallest step [s].
        stop_on_exit : bool
            The adaptive method ends a copy's run at an envelope exit.

        Returns
        -------
        Recording
            Every ``record_every``-th period start plus the final state (or, after an
            envelope exit ended a ``"continuous"`` run, the last state before it), shapes
            (R, B, N, NX), (R, B, N, 6) and times (R, B), R = ceil(n_periods /
            record_every) + 1 (rows a copy did not reach are NaN); empty with
            ``record_every=0``.

        Raises
        ------
        ValueError
            If ``method`` or ``controller`` is unknown.
        """
        if method not in METHODS:
            raise ValueError(f"method must be one of {tuple(METHODS)}, got {method!r}")
        ctrl = get_controller(controller)
        law = self.law(controller, options)
        b, n = self.n_copies, self.scenario.n_agents
        if record_every > 0:
            n_rec = -(-int(n_periods) // int(record_every)) + 1
            rec = Recording(
                int(record_every),
                np.full((n_rec, b, n, NX), np.nan),
                np.full((n_rec, b, n, 6), np.nan),
                np.full((n_rec, b), np.nan),
            )
        else:
            rec = Recording(0, np.zeros((0, b, n, NX)), np.zeros((0, b, n, 6)), np.zeros((0, b)))
        plan = LoopPlan(
            int(n_periods),
            int(METHODS[method]),
            controller in self._fresh,
            bool(ctrl.own_envelope),
            bool(stop_on_exit),
            float(rtol),
            float(atol),
            float(h_min),
        )
        self._fresh.discard(controller)
        if b >= PARALLEL_MIN_COPIES:
            closed_loop_parallel(min(b, CHUNKS), *law, *self.batch, *self.setup, plan, rec)
        else:
            closed_loop(0, b, *law, *self.batch, *self.setup, plan, rec)
        return rec

    def stats(self, b: int = 0) -> dict:
        """Copy ``b``'s event counts by name (``Count``), as Python numbers.

        Parameters
        ----------
        b : int
            Copy index.

        Returns
        -------
        dict of str to int or float
            ``Count``'s names in lower case; ``u2`` (the integral of ``|u|^2``) is a
            float, the others are ints.
        """
        c = self.counts[b]
        return {k.name.lower(): (float(c[k]) if k == Count.U2 else int(c[k])) for k in Count}
