"""Why a scenario's initial formation cannot be drawn: necessary conditions, by field.

The compiled sampler (:mod:`ppc_marl.core.sampling`) grows the formation along the tree
and reports only that it failed. When it does, :func:`formation_failure_message` says
why in the scenario's own terms: a condition below that no formation can meet (naming
the field to change), or, when none of them is broken, that the tree is too crowded for
the sampler at this ``distance_range`` / ``clearance``. These are necessary conditions
only: passing them does not prove a formation exists.

Reads a :class:`~ppc_marl.scenario.model.Scenario` by its attributes (no import of the
model: the model calls this module).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["formation_infeasibility", "formation_failure_message", "TAMMES_CHORD"]

#: Largest smallest distance between ``D`` points on a unit sphere (the Tammes problem),
#: for ``D = 2..6``: a hub's ``D`` neighbours lie within ``distance_range``'s upper end.
TAMMES_CHORD = {
    2: 2.0,
    3: math.sqrt(3.0),
    4: math.sqrt(8.0 / 3.0),
    5: math.sqrt(2.0),
    6: math.sqrt(2.0),
}


def formation_infeasibility(scn) -> str | None:
    """The first necessary condition of a sampled formation that ``scn`` breaks.

    Parameters
    ----------
    scn : Scenario
        A scenario that samples its formation (``positions`` absent).

    Returns
    -------
    str or None
        A sentence naming the field(s) and the numbers, or None when every condition
        holds:

        * every edge ``(l, m)``: ``r_l + r_m + clearance < distance_range[1]`` [m]
          (a child must be clear of its parent);
        * every agent of degree ``D`` in 2..6: its neighbours, pairwise at least
          ``r_a + r_b + clearance`` apart, fit on a sphere of radius
          ``distance_range[1]``: ``min pair distance <= TAMMES_CHORD[D] * hi``;
        * every edge: ``|q_des pitch| <= 2 attitude_range + attitude_spread`` [rad]
          (both pitches within ``attitude_range``, the edge error within the spread).
    """
    if getattr(scn, "positions", None) is not None:
        return None
    lo, hi = scn.distance_range
    radius = np.asarray(scn.radius, dtype=float)
    clearance = float(scn.clearance)
    edges = np.asarray(scn.edges)
    for k, (t, h) in enumerate(edges):
        need = radius[t] + radius[h] + clearance
        if need >= hi:
            return (
                f"edge {k} (agent_{t}, agent_{h}): radius r_{t} + r_{h} + clearance = "
                f"{need:.6g} m must be below distance_range[1] = {hi:.6g} m (a body must be "
                "clear of its neighbour): widen distance_range or lower clearance / radius"
            )
    nbrs: list[list[int]] = [[] for _ in range(scn.n_agents)]
    for t, h in edges:
        nbrs[t].append(int(h))
        nbrs[h].append(int(t))
    for i, ns in enumerate(nbrs):
        chord = TAMMES_CHORD.get(len(ns))
        if chord is None:
            continue
        r = radius[ns]
        pair = np.add.outer(r, r) + clearance
        smallest = float(pair[~np.eye(len(ns), dtype=bool)].min())
        if smallest > chord * hi:
            return (
                f"agent_{i} has {len(ns)} neighbours, each pair of them at least {smallest:.6g} m "
                f"apart (radius + clearance), but {len(ns)} points within distance_range[1] = "
                f"{hi:.6g} m of it are at most {chord * hi:.6g} m apart: widen distance_range, "
                "lower clearance / radius, or lower max_degree"
            )
    pitch = np.abs(np.asarray(scn.q_des, dtype=float)[:, 1])
    bound = 2.0 * float(scn.attitude_range) + float(scn.attitude_spread)
    bad = np.flatnonzero(pitch > bound)
    if len(bad):
        k = int(bad[0])
        return (
            f"edge {k}: |q_des pitch| = {pitch[k]:.6g} rad exceeds 2 attitude_range + "
            f"attitude_spread = {bound:.6g} rad (both pitches within attitude_range, the "
            "edge error within attitude_spread): lower the q_des pitch or raise "
            "attitude_range / attitude_spread"
        )
    return None


def formation_failure_message(scn, copy: int | None = None) -> str:
    """The error message when the sampler found no formation for ``scn``.

    Parameters
    ----------
    scn : Scenario
        The scenario whose draw failed.
    copy : int, optional
        The batch copy whose draw failed (named in the message).

    Returns
    -------
    str
        ``"scenario 'NAME': could not sample a valid initial formation [for copy B]: "``
        followed by :func:`formation_infeasibility`'s reason, or, when every necessary
        condition holds, by the advice to widen ``distance_range`` or lower ``clearance``.
    """
    where = "" if copy is None else f" for copy {copy}"
    head = f"scenario {scn.name!r}: could not sample a valid initial formation{where}"
    reason = formation_infeasibility(scn)
    if reason is not None:
        return f"{head}: infeasible: {reason}"
    return (
        f"{head} after both sampling stages ({scn.n_agents} agents): no necessary condition "
        f"is broken, but either the tree is too crowded for distance_range = "
        f"{list(scn.distance_range)} m and clearance = {scn.clearance} m (widen "
        "distance_range, lower clearance / radius) or the q_des pitches chain beyond "
        f"attitude_range = {scn.attitude_range} rad (raise attitude_range / attitude_spread "
        "or lower the q_des pitch)"
    )
