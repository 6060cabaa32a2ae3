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
    """Python view of an action box's rows (each (6,)).

    Parameters
    ----------
    low, high : (6,) float array
        Bounds of the normalized action: -1 and 1, or -inf and inf without a limit.
    scale : (6,) float array [N, N m]
        Force or torque per unit of action: the limit, or 1 without one.
    limit : (6,) float array
        1 where a finite actuator limit exists, else 0.
    """

    low: np.ndarray
    high: np.ndarray
    scale: np.ndarray
    limit: np.ndarray


def action_box(u_max: np.ndarray) -> np.ndarray:
    """The action box (4, 6) for actuator limits ``u_max``; ``ActionBox(*box)`` names its rows.

    Parameters
    ----------
    u_max : (6,) float array [N, N m]
        Limit per component of ``u = (f, tau)``; ``inf``: unbounded.

    Returns
    -------
    (4, 6) float array
        Rows ``BOX_ROWS``: low, high, scale and limit (see :class:`ActionBox`).

    Examples
    --------
    >>> import numpy as np
    >>> from ppc_marl.task.actions import ActionBox, action_box
    >>> box = ActionBox(*action_box(np.array([2.0] * 3 + [np.inf] * 3)))
    >>> box.high.tolist(), box.scale.tolist()
    ([1.0, 1.0, 1.0, inf, inf, inf], [2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    """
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
