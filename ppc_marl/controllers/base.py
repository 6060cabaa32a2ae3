"""What a controller is, and the templates that turn its law into kernels.

A controller module (``ppc.py``, ``gradient.py``, ``zero.py``) provides

* ``Params``: a ``NamedTuple`` of its compiled parameters and ``pack(scenario,
  **options) -> Params`` (unknown options raise ``TypeError``);
* ``MEM_WIDTH``: floats of memory per agent (PPC keeps ``rho_v(0)``, 6 floats);
* three kernels on one agent's :class:`~ppc_marl.core.records.LocalView` (``ns``
  used slots, time ``t`` [s], agent index ``i``, its memory row ``mem`` (MEM_WIDTH,)):

  - ``init(ns, view, t, params, i, mem)``: memory at the episode's first state;
  - ``act(ns, view, t, params, i, mem, u, held)``: ``u`` (6,) [N, N m]; ``held`` (3,)
    += the normalized errors held at a bound (distance, orientation, own envelope);
  - ``margin(ns, view, t, params, i, mem) -> float``: the normalized margin of the
    controller's own envelope (PPC: velocity level; ``inf`` when it has none);

The registry (:mod:`ppc_marl.controllers`) lists the modules and registers each
``Params`` class with :mod:`ppc_marl.sim.laws`, through which every compiled caller
(the closed loop, :func:`act_rows` for the policies on observations, the solve_ivp
reference) reaches the law; ``simulate``'s choices and the CLI's derive from it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from ..core.jit import kernel
from ..sim.laws import law_act, law_init, law_margin
from ..task.observation import observation_time, view_from_observation

__all__ = ["Controller", "act_rows", "margin_rows", "to_action"]


@dataclass(frozen=True)
class Controller:
    """A registered controller: its name, one-line summary and module.

    Parameters
    ----------
    name : str
        The registry's key (``simulate``'s and the CLI's choice).
    summary : str
        One line on the law.
    module : module
        The controller module (``Params``, ``pack``, ``MEM_WIDTH`` and the kernels
        ``init``, ``act`` and ``margin``; see :mod:`ppc_marl.controllers.base`).
    own_envelope : bool
        The controller has an envelope of its own (tracked by the monitor as level "v").
    default_baseline : bool
        Judged by default: one of ``ppc-marl evaluate``'s and ``run_evaluation``'s
        policies when none are named (:func:`ppc_marl.controllers.default_policies`).
    """

    name: str
    summary: str
    module: ModuleType
    #: the controller has an envelope of its own (tracked by the monitor as level "v")
    own_envelope: bool = False
    #: judged by default: one of ``ppc-marl evaluate``'s and ``run_evaluation``'s policies
    #: when none are named (:func:`ppc_marl.controllers.default_policies`); a new
    #: controller joins that list only by saying so here
    default_baseline: bool = False

    def pack(self, scenario, **options):
        """The controller's compiled parameters for ``scenario`` (options validated).

        Parameters
        ----------
        scenario : Scenario
            A validated scenario.
        **options
            The controller's options (its module's ``pack``).

        Returns
        -------
        NamedTuple
            An instance of the module's ``Params``.

        Raises
        ------
        TypeError
            If an option is unknown (raised by the module's ``pack``).
        """
        return self.module.pack(scenario, **options)

    @property
    def mem_width(self) -> int:
        """Floats of memory per agent (the module's ``MEM_WIDTH``)."""
        return int(self.module.MEM_WIDTH)


@kernel
def to_action(u, scale, out) -> None:
    """Generalized force ``u`` (6,) [N, N m] to a normalized action ``out`` (6,).

    Divided by the actuator limits ``scale`` (6,) and clipped to [-1, 1]; unscaled where
    the limit is infinite.
    """
    for c in range(6):
        if math.isinf(scale[c]):
            out[c] = u[c]
        else:
            out[c] = min(1.0, max(-1.0, u[c] / scale[c]))


@kernel
def act_rows(obs, own_size, n_slots, params, agent_of_row, mem, scale, view, out, held) -> None:
    """The law of ``params``' controller on each row of ``obs`` (R, size) float64.

    From that row alone: ``out`` (R, 6) normalized actions (``agent_of_row`` (R,): the
    agent index a row belongs to). ``mem`` (R, MEM_WIDTH) is (re)initialized where the
    row's time is 0 (an episode's first observation) or its first entry is NaN; ``held``
    (3,) += the errors held at a bound.
    """
    u = np.empty(6)
    for r in range(obs.shape[0]):
        o = obs[r]
        a = agent_of_row[r]
        ns = view_from_observation(o, own_size, n_slots, view)
        t = observation_time(o)
        if mem.shape[1] > 0 and (t == 0.0 or mem[r, 0] != mem[r, 0]):
            law_init(ns, view, t, params, a, mem[r])
        law_act(ns, view, t, params, a, mem[r], u, held)
        to_action(u, scale, out[r])


@kernel
def margin_rows(obs, own_size, n_slots, params, agent_of_row, mem, view, out) -> None:
    """The normalized margin of the controller's own envelope on each row of ``obs``.

    ``law_margin`` on each row of ``obs`` (R, size) float64, from that row and its
    memory row of ``mem`` (as :func:`act_rows` left it): ``out`` (R,) (``inf`` for a law
    without an envelope).
    """
    for r in range(obs.shape[0]):
        o = obs[r]
        ns = view_from_observation(o, own_size, n_slots, view)
        out[r] = law_margin(ns, view, observation_time(o), params, agent_of_row[r], mem[r])
