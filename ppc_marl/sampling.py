"""Compiled per-episode draws: the initial formation and the team parameters.

Every kernel draws from one stream array of :mod:`ppc_marl.rng` (NumPy's PCG64, bit for
bit), so the same seed gives the same episode whether drawn here or by NumPy; a
``Generator`` caller converts with ``rng.state_from`` / ``rng.store_state``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kinematics import quat_from_euler
from .rng import bounded_uint32, standard_normal, uniform

__all__ = ["sample_formation", "sample_team", "reset_copy"]


@njit(cache=True)
def _wrap_closed(a: float) -> float:
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@njit(cache=True)
def _uniform3(st, lo, hi, out):
    for c in range(3):
        out[c] = uniform(st, lo, hi)


@njit(cache=True)
def sample_formation(st, ptr, nbr, edge, sign, radius, clearance, lo, hi, q_des, att_range,
                     spread, theta_max, speed, ang_speed):  # fmt: skip
    """Grow a valid initial formation along the tree from agent 0 (see
    ``Scenario.sample_initial_state``). Returns ``(ok, p, q, v, w)``, (N, 3) arrays."""
    n = radius.shape[0]
    p = np.zeros((n, 3))
    q = np.zeros((n, 3))
    placed = np.zeros(n, dtype=np.bool_)
    parent = np.full(n, -1)
    order = np.zeros(n, dtype=np.int64)
    for _attempt in range(200):
        p[:] = 0.0
        q[:] = 0.0
        _uniform3(st, -att_range, att_range, q[0])
        placed[:] = False
        placed[0] = True
        parent[:] = -1
        order[0] = 0
        n_order = 1
        ok = True
        pos = 0
        while pos < n_order and ok:
            i = order[pos]
            pos += 1
            for idx in range(ptr[i], ptr[i + 1]):
                j = nbr[idx]
                if placed[j]:
                    continue
                k = edge[idx]
                out = np.zeros(3)
                if parent[i] >= 0:
                    out = p[i] - p[parent[i]]
                nrm = math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
                out = out / max(nrm, 1e-12)
                found = False
                cand = np.zeros(3)
                for _try in range(100):
                    u = np.empty(3)
                    for c in range(3):
                        u[c] = out[c] + standard_normal(st)
                    u = u / math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
                    cand = p[i] + uniform(st, lo, hi) * u
                    gap = np.inf
                    for a in range(n):
                        if placed[a]:
                            d = math.sqrt((p[a, 0] - cand[0]) ** 2 + (p[a, 1] - cand[1]) ** 2
                                          + (p[a, 2] - cand[2]) ** 2)  # fmt: skip
                            gap = min(gap, d - (radius[a] + radius[j] + clearance))
                    if gap > 0:
                        found = True
                        break
                if not found:
                    ok = False
                    break
                p[j] = cand
                parent[j] = i
                # e_q = q_tail - q_head - q_des: draw the error, solve for the new agent;
                # the pitch error keeps |theta_j| <= att_range (no drift along deep trees)
                e = np.empty(3)
                _uniform3(st, -spread, spread, e)
                tail = sign[idx] > 0
                th, qd = q[i, 1], q_des[k, 1]
                if tail:
                    lo_e, hi_e = th - qd - att_range, th - qd + att_range
                else:
                    lo_e, hi_e = -att_range - th - qd, att_range - th - qd
                lo_e, hi_e = max(lo_e, -spread), min(hi_e, spread)
                if lo_e > hi_e:
                    ok = False
                    break
                e[1] = uniform(st, lo_e, hi_e)
                for c in range(3):
                    if tail:
                        q[j, c] = _wrap_closed(q[i, c] - q_des[k, c] - e[c])
                    else:
                        q[j, c] = _wrap_closed(q[i, c] + q_des[k, c] + e[c])
                placed[j] = True
                order[n_order] = j
                n_order += 1
        if not ok:
            continue
        bad = False
        for a in range(n):
            if abs(q[a, 1]) >= theta_max:
                bad = True
        if bad:
            continue
        v = np.empty((n, 3))
        w = np.empty((n, 3))
        for a in range(n):
            _uniform3(st, -speed, speed, v[a])
        for a in range(n):
            _uniform3(st, -ang_speed, ang_speed, w[a])
        for c in range(3):
            p[:, c] -= p[:, c].mean()
        return True, p, q, v, w
    return False, p, q, np.zeros((n, 3)), np.zeros((n, 3))


@njit(cache=True)
def sample_team(st, par, sig, mass, inertia, amp, freq, a1, a2, bias, sigma):
    """Team parameters (B, N, NP) (layout of ``dynamics.NP``) and gust sigmas (B, N),
    written into ``par`` and ``sig``.

    Each range argument is a (lo, hi) array; the draw order is NumPy's for whole
    (B, N)-shaped fields one after another: mass, inertia (B, N, 3), amplitude, frequency,
    a1, a2, bias magnitudes (B, N, 6), bias signs, sigma.
    """
    nb, n = par.shape[0], par.shape[1]
    # (first column, width, range) of each field, drawn whole field after field
    for col, width, rng_ in ((0, 1, mass), (1, 3, inertia), (4, 1, amp), (5, 1, freq),
                             (6, 1, a1), (7, 1, a2), (8, 6, bias)):  # fmt: skip
        for b in range(nb):
            for i in range(n):
                for c in range(width):
                    par[b, i, col + c] = uniform(st, rng_[0], rng_[1])
    for b in range(nb):
        for i in range(n):
            for c in range(6):
                if bounded_uint32(st, 1) == 0:
                    par[b, i, 8 + c] = -par[b, i, 8 + c]
    for b in range(nb):
        for i in range(n):
            sig[b, i] = uniform(st, sigma[0], sigma[1])


@njit(cache=True)
def reset_copy(st, explicit, init, ptr, nbr, edge, sign, radius, clearance, lo, hi, q_des,
               att_range, spread, theta_max, speed, ang_speed, ranges, gust_on, gust_clip, x_out,
               par_out, sigma_out, gust_out, init_out):  # fmt: skip
    """One copy's episode draws in the order of ``TeamSimulator.reset`` (formation unless
    ``explicit``, then team parameters, then the gust), written into that copy's rows.

    ``init`` (N, 12): the explicit initial ``p, q (ZYX), v, omega`` (used when
    ``explicit``); ``init_out`` (N, 12) receives the episode's. ``ranges`` (8, 2): mass,
    inertia, amplitude, frequency, a1, a2, bias, gust sigma. Returns whether a formation
    was found.
    """
    n = radius.shape[0]
    if explicit:
        init_out[:] = init
    else:
        ok, p, q, v, w = sample_formation(st, ptr, nbr, edge, sign, radius, clearance, lo, hi,
                                          q_des, att_range, spread, theta_max, speed,
                                          ang_speed)  # fmt: skip
        if not ok:
            return False
        init_out[:, 0:3] = p
        init_out[:, 3:6] = q
        init_out[:, 6:9] = v
        init_out[:, 9:12] = w
    for i in range(n):
        x_out[i, 0:3] = init_out[i, 0:3]
        x_out[i, 3:7] = quat_from_euler(init_out[i, 3], init_out[i, 4], init_out[i, 5])
        x_out[i, 7:10] = init_out[i, 6:9]
        x_out[i, 10:13] = init_out[i, 9:12]
    sample_team(st, par_out.reshape((1,) + par_out.shape), sigma_out.reshape((1, n)),
                ranges[0], ranges[1], ranges[2], ranges[3], ranges[4], ranges[5], ranges[6],
                ranges[7])  # fmt: skip
    for i in range(n):
        for c in range(6):
            if gust_on:
                g = sigma_out[i] * standard_normal(st)
                gust_out[i, c] = min(gust_clip, max(-gust_clip, g))
            else:
                gust_out[i, c] = 0.0
    return True
