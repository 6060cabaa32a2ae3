"""Compiled per-episode draws: the initial formation and the team parameters.

Every kernel draws from one stream array of :mod:`ppc_marl.core.rng` (NumPy's PCG64, bit
for bit), so the same seed gives the same episode wherever it is drawn; a ``Generator``
caller converts with ``rng.state_from`` / ``rng.store_state``. Written with scalar loops
(no array expressions): they compile in a fraction of the time.

The formation is drawn in two stages. The first (``MAX_ATTEMPTS`` whole-formation
attempts, each giving up at the first agent that finds no free place) is the original
sampler, kept bit for bit: every seed it served draws the same formation as before. Its
chance of success falls geometrically with the team size (a 1024-agent tree with max
degree 4 lost about one seed in 40 after 200 attempts). Only when all of them failed does
the second stage run, from where the stream then is: the tree is grown again agent by
agent, and an agent that finds no free place next to its parent moves that parent
(``MAX_MOVES`` times, its children drawn again each time) before the whole growth
restarts (``MAX_GROWTHS`` times). Its failure means the constraints are, in practice,
infeasible (``scenario.formation_feasibility`` names the field).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .kinematics import wrap_angle
from .records import (
    I_Q,
    I_V,
    I_W,
    P_A1,
    P_A2,
    P_AMP,
    P_BIAS,
    P_FREQ,
    P_GUST_SIGMA,
    P_INERTIA,
    P_MASS,
    R_A1,
    R_A2,
    R_AMP,
    R_BIAS,
    R_FREQ,
    R_GUST_SIGMA,
    R_INERTIA,
    R_MASS,
)
from .rng import bounded_uint32, standard_normal, uniform

__all__ = [
    "sample_formation",
    "grow_formation",
    "sample_plant",
    "MAX_ATTEMPTS",
    "MAX_TRIES",
    "MAX_MOVES",
    "MAX_GROWTHS",
]

Q, V, W = I_Q, I_V, I_W  # columns of an initial-state row (N, 12): p, q, v, omega

#: Whole-formation attempts before giving up.
MAX_ATTEMPTS = 200
#: Candidate positions tried per agent within one attempt.
MAX_TRIES = 100
#: Second stage: how often a parent is moved to make room for its children.
MAX_MOVES = 30
#: Second stage: growths of the whole tree before giving up.
MAX_GROWTHS = 20
#: Second stage: weight of the outward push in a child's direction (the first stage: 0).
OUTWARD = 1.0


@kernel(internal=True)
def _place(st, i, j, k, tail, f, parent, placed, spec, outward) -> bool:
    """Place agent ``j`` next to placed agent ``i`` along edge ``k``.

    ``tail``: ``i`` is the edge's tail. A position at a drawn distance around the direction
    of ``i``'s parent edge (plus ``outward`` times the unit vector from agent 0 to ``i``:
    the second stage's push away from the crowd), clear of every placed body, and an
    attitude from a drawn edge error.
    """
    ox = oy = oz = 0.0
    if parent[i] >= 0:
        g = parent[i]
        ox, oy, oz = f[i, 0] - f[g, 0], f[i, 1] - f[g, 1], f[i, 2] - f[g, 2]
    nrm = max(math.sqrt(ox * ox + oy * oy + oz * oz), 1e-12)
    ox, oy, oz = ox / nrm, oy / nrm, oz / nrm
    if outward > 0.0:  # (the first stage passes 0: its draws stay bit for bit)
        rx, ry, rz = f[i, 0] - f[0, 0], f[i, 1] - f[0, 1], f[i, 2] - f[0, 2]
        rn = max(math.sqrt(rx * rx + ry * ry + rz * rz), 1e-12)
        ox, oy, oz = ox + outward * rx / rn, oy + outward * ry / rn, oz + outward * rz / rn
    found = False
    cx = cy = cz = 0.0
    for _try in range(MAX_TRIES):
        ux = ox + standard_normal(st)
        uy = oy + standard_normal(st)
        uz = oz + standard_normal(st)
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = ux / un, uy / un, uz / un
        r = uniform(st, spec.dist_lo, spec.dist_hi)
        cx, cy, cz = f[i, 0] + r * ux, f[i, 1] + r * uy, f[i, 2] + r * uz
        gap = np.inf
        for a in range(f.shape[0]):
            if placed[a]:
                d = math.sqrt((f[a, 0] - cx) ** 2 + (f[a, 1] - cy) ** 2 + (f[a, 2] - cz) ** 2)
                gap = min(gap, d - (spec.radius[a] + spec.radius[j] + spec.clearance))
        if gap > 0:
            found = True
            break
    if not found:
        return False
    f[j, 0], f[j, 1], f[j, 2] = cx, cy, cz
    # e_q = q_tail - q_head - q_des: draw the error, solve for the new agent; the pitch
    # error keeps |theta_j| <= att_range (no drift along deep trees)
    spread, att = spec.att_spread, spec.att_range
    e0 = uniform(st, -spread, spread)
    _unused = uniform(st, -spread, spread)  # the pitch draw below replaces this one
    e2 = uniform(st, -spread, spread)
    th, qd = f[i, Q + 1], spec.q_des[k, 1]
    if tail:
        lo_e, hi_e = th - qd - att, th - qd + att
    else:
        lo_e, hi_e = -att - th - qd, att - th - qd
    lo_e, hi_e = max(lo_e, -spread), min(hi_e, spread)
    if lo_e > hi_e:
        return False
    e1 = uniform(st, lo_e, hi_e)
    if tail:
        f[j, Q] = wrap_angle(f[i, Q] - spec.q_des[k, 0] - e0)
        f[j, Q + 1] = wrap_angle(f[i, Q + 1] - qd - e1)
        f[j, Q + 2] = wrap_angle(f[i, Q + 2] - spec.q_des[k, 2] - e2)
    else:
        f[j, Q] = wrap_angle(f[i, Q] + spec.q_des[k, 0] + e0)
        f[j, Q + 1] = wrap_angle(f[i, Q + 1] + qd + e1)
        f[j, Q + 2] = wrap_angle(f[i, Q + 2] + spec.q_des[k, 2] + e2)
    return True


@kernel
def sample_formation(st, spec, topo, f) -> bool:
    """Grow a valid initial formation along the tree from agent 0 into ``f`` (N, 12).

    See ``Scenario.sample_initial_state``; ``f`` holds ``p, q (ZYX), v, omega`` per agent.
    False when both stages failed (module docstring): the scenario's constraints are then,
    in practice, infeasible.
    """
    n = f.shape[0]
    placed = np.zeros(n, dtype=np.bool_)
    parent = np.empty(n, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    for _attempt in range(MAX_ATTEMPTS):
        for a in range(n):
            for c in range(12):
                f[a, c] = 0.0
            placed[a] = False
            parent[a] = -1
        for c in range(3):
            f[0, Q + c] = uniform(st, -spec.att_range, spec.att_range)
        placed[0] = True
        order[0] = 0
        n_order = 1
        ok = True
        pos = 0
        while pos < n_order and ok:
            i = order[pos]
            pos += 1
            for idx in range(topo.ptr[i], topo.ptr[i + 1]):
                j = topo.inc[idx, 0]
                if placed[j]:
                    continue
                if not _place(
                    st, i, j, topo.inc[idx, 1], topo.inc[idx, 2] > 0, f, parent, placed, spec, 0.0
                ):
                    ok = False
                    break
                parent[j] = i
                placed[j] = True
                order[n_order] = j
                n_order += 1
        if not ok:
            continue
        bad = False
        for a in range(n):
            if abs(f[a, Q + 1]) >= spec.theta_max:
                bad = True
        if bad:
            continue
        _finish(st, spec, f)
        return True
    return grow_formation(st, spec, topo, f)


@kernel(internal=True)
def _finish(st, spec, f) -> None:
    """Draw the velocities, then the angular velocities, and centre the positions."""
    n = f.shape[0]
    for a in range(n):
        for c in range(3):
            f[a, V + c] = uniform(st, -spec.speed, spec.speed)
    for a in range(n):
        for c in range(3):
            f[a, W + c] = uniform(st, -spec.ang_speed, spec.ang_speed)
    for c in range(3):
        mean = 0.0
        for a in range(n):
            mean += f[a, c]
        mean /= n
        for a in range(n):
            f[a, c] -= mean


@kernel(internal=True)
def _edge_to(topo, g, i) -> int:
    """Row of ``topo.inc`` holding the edge from ``g`` to its neighbour ``i``."""
    for idx in range(topo.ptr[g], topo.ptr[g + 1]):
        if topo.inc[idx, 0] == i:
            return idx
    return -1


@kernel(internal=True)
def _move(st, topo, i, f, parent, placed, spec, keep) -> bool:
    """Draw placed agent ``i`` again next to its parent (the root: its attitude only).

    ``i`` keeps its place when no free one is found (``keep`` (6,): scratch).
    """
    g = parent[i]
    if g < 0:
        for c in range(3):
            f[i, Q + c] = uniform(st, -spec.att_range, spec.att_range)
        return True
    for c in range(6):
        keep[c] = f[i, c]
    idx = _edge_to(topo, g, i)
    placed[i] = False
    tail = topo.inc[idx, 2] > 0
    ok = _place(st, g, i, topo.inc[idx, 1], tail, f, parent, placed, spec, OUTWARD)
    placed[i] = True
    if not ok:
        for c in range(6):
            f[i, c] = keep[c]
    return ok


@kernel
def grow_formation(st, spec, topo, f) -> bool:
    """The second stage alone (module docstring), into ``f`` (N, 12) as :func:`sample_formation`.

    Breadth-first from agent 0; when a child of agent ``i`` finds no free place, ``i``'s
    children drawn so far are removed and ``i`` is moved (they are unplaced leaves then:
    breadth-first order places an agent's children only when it is taken from the queue).
    False after ``MAX_GROWTHS`` growths.
    """
    n = f.shape[0]
    placed = np.zeros(n, dtype=np.bool_)
    parent = np.empty(n, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    keep = np.empty(6)
    for _growth in range(MAX_GROWTHS):
        for a in range(n):
            for c in range(12):
                f[a, c] = 0.0
            placed[a] = False
            parent[a] = -1
        for c in range(3):
            f[0, Q + c] = uniform(st, -spec.att_range, spec.att_range)
        placed[0] = True
        order[0] = 0
        n_order = 1
        pos = 0
        ok = True
        while pos < n_order and ok:
            i = order[pos]
            pos += 1
            first = n_order
            moves = 0
            done = False
            while not done:
                done = True
                for idx in range(topo.ptr[i], topo.ptr[i + 1]):
                    j = topo.inc[idx, 0]
                    if placed[j]:
                        continue
                    if not _place(
                        st,
                        i,
                        j,
                        topo.inc[idx, 1],
                        topo.inc[idx, 2] > 0,
                        f,
                        parent,
                        placed,
                        spec,
                        OUTWARD,
                    ):
                        done = False
                        break
                    parent[j] = i
                    placed[j] = True
                    order[n_order] = j
                    n_order += 1
                if done:
                    break
                for a in range(first, n_order):
                    placed[order[a]] = False
                    parent[order[a]] = -1
                n_order = first
                moves += 1
                if moves > MAX_MOVES:
                    ok = False
                    break
                _move(st, topo, i, f, parent, placed, spec, keep)
        if not ok:
            continue
        bad = False
        for a in range(n):
            if abs(f[a, Q + 1]) >= spec.theta_max:
                bad = True
        if bad:
            continue
        _finish(st, spec, f)
        return True
    return False


@kernel(internal=True)
def sample_plant(st, spec, plant) -> None:
    """A team's parameters into ``plant`` (N, PLANT.width), uniform in the scenario's ranges.

    Field after field over the agents: mass, inertia (3 per agent), amplitude, frequency,
    a1, a2, bias magnitudes (6), bias signs, gust sigma.
    """
    n = plant.shape[0]
    r = spec.ranges
    for i in range(n):
        plant[i, P_MASS] = uniform(st, r[R_MASS, 0], r[R_MASS, 1])
    for i in range(n):
        for c in range(3):
            plant[i, P_INERTIA + c] = uniform(st, r[R_INERTIA, 0], r[R_INERTIA, 1])
    for col, row in ((P_AMP, R_AMP), (P_FREQ, R_FREQ), (P_A1, R_A1), (P_A2, R_A2)):
        for i in range(n):
            plant[i, col] = uniform(st, r[row, 0], r[row, 1])
    for i in range(n):
        for c in range(6):
            plant[i, P_BIAS + c] = uniform(st, r[R_BIAS, 0], r[R_BIAS, 1])
    for i in range(n):
        for c in range(6):
            if bounded_uint32(st, 1) == 0:
                plant[i, P_BIAS + c] = -plant[i, P_BIAS + c]
    for i in range(n):
        plant[i, P_GUST_SIGMA] = uniform(st, r[R_GUST_SIGMA, 0], r[R_GUST_SIGMA, 1])
