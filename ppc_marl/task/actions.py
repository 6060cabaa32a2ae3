"""Normalized actions to generalized forces (compiled), and the action box of a scenario.

Each component of an agent's action is a fraction of the actuator limit (``force_max``
for the force, ``torque_max`` for the torque), clipped to ``[-1, 1]``; a component
whose limit is infinite is the force or torque itself [N, N m], unclipped.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.jit import kernel

__all__ = ["ActionBox", "BOX_ROWS", "action_box", "clip_and_scale"]


#: Rows of an action box (4, 6), per component: bounds of the normalized action, its
#: scale to [N, N m], and 1 where a finite actuator limit exists (the effort term
#: normalizes by it) else 0.
BOX_ROWS = ("low", "high", "scale", "limit")
B_LOW, B_HIGH, B_SCALE, B_LIMIT = range(len(BOX_ROWS))


class ActionBox(NamedTuple):
    """Python view of an action box's rows (each (6,))."""

    low: np.ndarray
    high: np.ndarray
    scale: np.ndarray
    limit: np.ndarray


def action_box(u_max: np.ndarray) -> np.ndarray:
    """The action box (4, 6) for actuator limits ``u_max`` (6,) [N, N m] (``inf``:
    unbounded); ``ActionBox(*box)`` names its rows."""
    finite = np.isfinite(u_max)
    return np.stack(
        [
            np.where(finite, -1.0, -np.inf),
            np.where(finite, 1.0, np.inf),
            np.where(finite, u_max, 1.0),
            finite.astype(float),
        ]
    )


@kernel(internal=True)
def clip_and_scale(raw, box, norm, u, saturated) -> None:
    """Clip ``raw`` (N, 6) to the box per component.

    Writes ``norm = clipped * limit`` (the effort term's normalized action), ``u =
    clipped * scale`` [N, N m] and ``saturated[i]`` (N,): whether agent ``i``'s action
    was clipped.
    """
    for i in range(raw.shape[0]):
        sat = False
        for c in range(6):
            a = raw[i, c]
            v = min(max(a, box[B_LOW, c]), box[B_HIGH, c])
            sat = sat or v != a
            norm[i, c] = v * box[B_LIMIT, c]
            u[i, c] = v * box[B_SCALE, c]
        saturated[i] = sat
