"""Normalized actions to generalized forces, one team at a time (compiled).

Shared by the single env and the batched env's compiled step, so that both clip, flag
and scale identically.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["clip_and_scale"]


@njit(cache=True)
def clip_and_scale(raw, low, high, scale, limit, norm, u, saturated) -> None:
    """Clip ``raw`` (N, 6) to ``[low, high]`` (6,) per component.

    Writes ``norm = clipped * limit`` (the effort term's normalized action; ``limit`` is
    1 where the component has a finite actuator limit, else 0), ``u = clipped * scale``
    [N, N m] and ``saturated[i]`` (N,): whether agent ``i``'s action was clipped.
    """
    for i in range(raw.shape[0]):
        sat = False
        for c in range(6):
            a = raw[i, c]
            v = min(max(a, low[c]), high[c])
            sat = sat or v != a
            norm[i, c] = v * limit[c]
            u[i, c] = v * scale[c]
        saturated[i] = sat


def action_box(env) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(low, high, scale, limit)`` float64 (6,) arrays of an env's action space."""
    return (env._low.astype(float), env._high.astype(float), env.action_scale.astype(float),
            env.action_scale_is_limit.astype(float))  # fmt: skip
