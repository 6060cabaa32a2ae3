"""Batched simulator state: B copies of one scenario's team, advanced by the compiled loop.

Knows nothing of rewards or observations. One episode's randomness is drawn from the
caller's generator in a fixed order: initial states (copy by copy), team parameters,
the initial gust, then one gust-noise block per control period (only when gusts are on).
"""

from __future__ import annotations

import math

import numpy as np

from . import closed_loop as cl
from .controllers.gradient import pack_gains
from .controllers.ppc import make_scratch, pack_agents, pack_edges, rho_v0_rule
from .controllers.ppc import team_desired_velocity as _tdv
from .copy_reset import reset_spec, start_copies
from .dynamics import NX, TeamParameters, pack_state
from .scenario import InitialState, Scenario

__all__ = ["TeamSimulator", "CONTROLLERS", "METHODS"]

CONTROLLERS = {"ppc": cl.PPC, "gradient": cl.GRADIENT, "zero": cl.ZERO, "external": cl.EXTERNAL}
METHODS = {"continuous": cl.CONTINUOUS, "zoh": cl.ZOH}


class TeamSimulator:
    """B copies of a scenario's team with their episode parameters and bookkeeping.

    Parameters
    ----------
    scenario : Scenario
    batch : int
        Number of independent copies B.
    gradient_gains : dict, optional
        Gains of the gradient baseline (see ``controllers.gradient.GRADIENT_DEFAULTS``).
    """

    def __init__(self, scenario: Scenario, batch: int = 1, gradient_gains: dict | None = None):
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.scenario = scenario
        self.batch = int(batch)
        g = scenario.graph
        self.edges = np.ascontiguousarray(g.edges, dtype=np.int64)
        self.ptr, self.nbr, self.edg, self.sgn = g.csr
        self.edge_f = pack_edges(scenario)
        self.agent_f = pack_agents(scenario)
        self.gains = pack_gains(scenario, **(gradient_gains or {}))
        self.u_max = np.array([scenario.force_max] * 3 + [scenario.torque_max] * 3, dtype=float)
        self.d_col2 = scenario.d_col**2
        self.d_con2 = scenario.d_con**2
        self.theta_max = math.pi / 2 - scenario.singularity_margin
        self.gust_on = scenario.gust_sigma[1] > 0
        self.gust_decay = (
            math.exp(-scenario.control_period / scenario.gust_tau) if self.gust_on else -1.0
        )
        self._scratch = make_scratch(scenario.n_agents, scenario.n_edges, g.max_degree)
        self.x = np.zeros((self.batch, scenario.n_agents, NX))
        self.periods = np.zeros(self.batch, dtype=np.int64)
        self._substeps = scenario.substeps
        self._period = scenario.substeps * scenario.dt  # the control period as the loop steps it

    @property
    def t(self) -> np.ndarray:
        """Time of each copy since its episode started, (B,) [s]."""
        return self.periods * self._period

    # ------------------------------------------------------------------ episode
    def reset(
        self, rng: np.random.Generator, initial: InitialState | list[InitialState] | None = None
    ) -> None:
        """Start an episode: initial states, team parameters, gusts, PPC's ``rho_v(0)``.

        ``initial`` (one state for every copy, or one per copy) replaces the scenario's
        own draw; it is validated against the t=0 conditions first.
        """
        scn = self.scenario
        if initial is None:
            inits = [scn.sample_initial_state(rng) for _ in range(self.batch)]
        else:
            inits = list(initial) if isinstance(initial, (list, tuple)) else [initial] * self.batch
            if len(inits) != self.batch:
                raise ValueError(
                    f"need one initial state per copy ({self.batch}), got {len(inits)}"
                )
            for st in inits:
                scn.check_initial_state(st)
        self.init = np.stack([np.concatenate([s.p, s.q, s.v, s.omega], axis=1) for s in inits])
        x = pack_state(
            np.stack([s.p for s in inits]),
            np.stack([s.q for s in inits]),
            np.stack([s.v for s in inits]),
            np.stack([s.omega for s in inits]),
        )
        self.team = TeamParameters.sample(scn, rng, self.batch)
        self.gust = self.team.initial_gust(rng) if self.gust_on else np.zeros(x.shape[:2] + (6,))
        self.x = x
        self.periods[:] = 0
        self.rho_v0 = self.ppc_rho_v0(x, 0.0)
        self.stats = cl.new_stats(self.batch)
        self.min_mp = np.full((self.batch, scn.n_edges), np.inf)
        self.min_mq = np.full((self.batch, scn.n_edges), np.inf)
        self.min_mv = np.full((self.batch, scn.n_agents), np.inf)
        self.min_d2 = np.full((self.batch, scn.n_edges), np.inf)
        self.max_d2 = np.full((self.batch, scn.n_edges), -np.inf)
        self.tracked = np.zeros(self.batch, dtype=bool)

    @property
    def initial_states(self) -> list[InitialState]:
        """Each copy's initial state of its current episode."""
        return [InitialState(*(np.array(a[:, c : c + 3]) for c in (0, 3, 6, 9)))
                for a in self.init]  # fmt: skip

    @property
    def reset_state(self) -> tuple:
        """The per-copy arrays a compiled episode start writes (``copy_reset``'s ``state``)."""
        return (self.x, self.team.params, self.team.gust_sigma, self.gust, self.init,
                self.rho_v0, self.stats, self.min_mp, self.min_mq, self.min_mv, self.min_d2,
                self.max_d2, self.periods, self.tracked)  # fmt: skip

    @property
    def graph_arrays(self) -> tuple:
        return (self.edges, self.edge_f, self.ptr, self.nbr, self.edg, self.sgn)

    def reset_copies(self, copies, streams: np.ndarray) -> None:
        """Start a new episode in each copy ``b`` of ``copies``, drawing from ``streams[b]``.

        ``streams`` (B, STATE_SIZE): :mod:`ppc_marl.rng` streams, advanced in place. The
        other copies are untouched. Each copy draws in the same order as :meth:`reset`
        does for a single team, so copy ``b`` with the stream of ``default_rng(s)``
        starts exactly as a one-copy simulator reset with ``default_rng(s)``.
        """
        if not hasattr(self, "team"):
            raise RuntimeError("reset() must be called once before reset_copies()")
        idx = np.asarray(list(copies), dtype=np.int64)
        if len(idx) == 0:
            return
        failed = np.zeros(len(idx), dtype=bool)
        start_copies(idx, streams, self.reset_spec, self.graph_arrays, self.reset_state,
                     self.scenario.rho_v0_gain, self.scenario.rho_v0_offset, failed)  # fmt: skip
        if failed.any():
            raise ValueError(
                f"scenario {self.scenario.name!r}: could not sample a valid initial formation "
                f"for copy {int(idx[np.argmax(failed)])}"
            )

    @property
    def reset_spec(self) -> tuple:
        if not hasattr(self, "_reset_spec"):
            self._reset_spec = reset_spec(self.scenario, self.gust_on)
        return self._reset_spec

    def ppc_desired_velocity(self, x: np.ndarray, t: float) -> np.ndarray:
        """PPC's ``v_des`` (B, N, 6) at state ``x`` (B, N, NX) and time ``t``."""
        out = np.zeros(x.shape[:2] + (6,))
        counters = np.zeros(3)
        for b in range(x.shape[0]):
            _tdv(
                x[b],
                t,
                self.edges,
                self.edge_f,
                self.ptr,
                self.nbr,
                self.edg,
                self.sgn,
                self._scratch,
                out[b],
                counters,
            )
        return out

    def ppc_rho_v0(self, x: np.ndarray, t: float) -> np.ndarray:
        """The paper's ``rho_v(0) = gain |e_v(0)| + offset`` (B, N, 6)."""
        scn = self.scenario
        return rho_v0_rule(x, self.ppc_desired_velocity(x, t), scn.rho_v0_gain, scn.rho_v0_offset)

    # ------------------------------------------------------------------ stepping
    def step_external(self, u: np.ndarray, noise: np.ndarray) -> None:
        """One control period with the given held actions ``u`` (B, N, 6) [N, N m].

        The lean path of an environment step (no recording); same physics as
        ``advance(1, noise, "external", "zoh", u_ext=u)``.
        """
        scn = self.scenario
        if not hasattr(self, "_no_rec"):
            self._no_rec = (np.zeros((0, 1, 1, NX)), np.zeros((0, 1, 1, 6)))
        cl.closed_loop_kernel(self.batch)(
            self.x, self.t, 1, self._substeps, scn.dt, cl.ZOH, cl.EXTERNAL,
            self.edges, self.edge_f, self.ptr, self.nbr, self.edg, self.sgn, self.agent_f,
            self.rho_v0, self.gains, self.u_max, u.reshape((1,) + self.x.shape[:2] + (6,)),
            self.team.params, self.gust, self.team.gust_sigma, self.gust_decay,
            self.team.gust_clip, noise, scn.gravity,
            self.d_col2, self.d_con2, self.theta_max,
            0, self._no_rec[0], self._no_rec[1],
            self.stats, self.min_mp, self.min_mq, self.min_mv, self.min_d2, self.max_d2,
            ~self.tracked, False,
        )  # fmt: skip
        self.tracked[:] = True
        self.periods += 1

    def draw_noise(self, rng: np.random.Generator, n_periods: int) -> np.ndarray:
        """Gust noise for ``n_periods`` periods, (P, B, N, 6) (empty when gusts are off)."""
        if not self.gust_on:
            return np.zeros((n_periods, 1, 1, 6))
        return rng.standard_normal((n_periods, self.batch, self.scenario.n_agents, 6))

    def advance(
        self,
        n_periods: int,
        noise: np.ndarray,
        controller: str = "ppc",
        method: str = "zoh",
        u_ext: np.ndarray | None = None,
        record_every: int = 0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run ``n_periods`` control periods in place; return the recorded (x, u) arrays.

        Records hold every ``record_every``-th period start plus the final state:
        shapes (R, B, N, NX) and (R, B, N, 6), R = ceil(n_periods / record_every) + 1.
        """
        scn = self.scenario
        ctrl = CONTROLLERS[controller]
        mode = METHODS[method]
        if ctrl == cl.EXTERNAL:
            if u_ext is None:
                raise ValueError("controller='external' needs u_ext")
            u_ext = np.ascontiguousarray(u_ext, dtype=float).reshape(
                n_periods, self.batch, scn.n_agents, 6
            )
        else:
            u_ext = np.zeros((1, 1, 1, 6))
        if record_every > 0:
            n_rec = -(-n_periods // record_every) + 1
            rec_x = np.full((n_rec, self.batch, scn.n_agents, NX), np.nan)
            rec_u = np.full((n_rec, self.batch, scn.n_agents, 6), np.nan)
        else:
            rec_x = np.zeros((0, 1, 1, NX))
            rec_u = np.zeros((0, 1, 1, 6))
        cl.closed_loop_kernel(self.batch)(
            self.x, self.t, n_periods, scn.substeps, scn.dt, mode, ctrl,
            self.edges, self.edge_f, self.ptr, self.nbr, self.edg, self.sgn, self.agent_f,
            self.rho_v0, self.gains, self.u_max, u_ext,
            self.team.params, self.gust, self.team.gust_sigma, self.gust_decay,
            self.team.gust_clip, noise, scn.gravity,
            self.d_col2, self.d_con2, self.theta_max,
            record_every, rec_x, rec_u,
            self.stats, self.min_mp, self.min_mq, self.min_mv, self.min_d2, self.max_d2,
            ~self.tracked, True,
        )  # fmt: skip
        self.tracked[:] = True
        self.periods += n_periods
        return rec_x, rec_u
