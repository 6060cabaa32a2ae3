"""Zero force and torque: the team falls under gravity.

The smallest controller module, and the one to copy for a new controller (see
CONTRIBUTING.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ..core.jit import kernel

__all__ = ["Params", "MEM_WIDTH", "pack", "init", "act", "margin"]

#: Floats of memory per agent.
MEM_WIDTH = 0


class Params(NamedTuple):
    """No parameters (numba needs a record with a field).

    Parameters
    ----------
    unused : float
        Always 0.
    """

    unused: float


def pack(scenario, **options) -> Params:
    """Zero takes no options.

    Parameters
    ----------
    scenario : Scenario
        Not used.
    **options
        Must be empty.

    Returns
    -------
    Params
        ``Params(0.0)``.

    Raises
    ------
    TypeError
        If any option is given.
    """
    if options:
        raise TypeError(f"zero takes no options, got {sorted(options)}")
    return Params(0.0)


@kernel(internal=True)
def init(ns, view, t, params, i, mem) -> None:
    """No memory."""


@kernel(internal=True)
def act(ns, view, t, params, i, mem, u, held) -> None:
    """``u = 0``."""
    for c in range(6):
        u[c] = 0.0


@kernel(internal=True)
def margin(ns, view, t, params, i, mem) -> float:
    """No envelope of its own."""
    return math.inf
