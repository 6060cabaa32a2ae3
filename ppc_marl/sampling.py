"""Compiled per-episode draws: the initial formation and the team parameters.

numba's ``np.random.Generator`` methods reproduce NumPy's streams exactly and advance
the caller's generator, so these kernels are drop-in: the same seed gives the same
episode whether drawn here or by NumPy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kinematics import quat_from_euler

__all__ = ["sample_formation", "sample_team", "reset_copy"]


@njit(cache=True)
def _wrap_closed(a: float) -> float:
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@njit(cache=True)
def sample_formation(rng, ptr, nbr, edge, sign, radius, clearance, lo, hi, q_des, att_range,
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
        q[0] = rng.uniform(-att_range, att_range, 3)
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
                    u = out + rng.standard_normal(3)
                    u = u / math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
                    cand = p[i] + rng.uniform(lo, hi) * u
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
                e = rng.uniform(-spread, spread, 3)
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
                e[1] = rng.uniform(lo_e, hi_e)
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
        v = rng.uniform(-speed, speed, (n, 3))
        w = rng.uniform(-ang_speed, ang_speed, (n, 3))
        for c in range(3):
            p[:, c] -= p[:, c].mean()
        return True, p, q, v, w
    return False, p, q, np.zeros((n, 3)), np.zeros((n, 3))


@njit(cache=True)
def sample_team(rng, batch, n, mass, inertia, amp, freq, a1, a2, bias, sigma):
    """Team parameters for ``batch`` copies (layout of ``dynamics.NP``) and gust sigmas.

    Each range argument is a (lo, hi) array; draws in a fixed order, batch-major.
    """
    par = np.empty((batch, n, 14))
    par[:, :, 0] = rng.uniform(mass[0], mass[1], (batch, n))
    par[:, :, 1:4] = rng.uniform(inertia[0], inertia[1], (batch, n, 3))
    par[:, :, 4] = rng.uniform(amp[0], amp[1], (batch, n))
    par[:, :, 5] = rng.uniform(freq[0], freq[1], (batch, n))
    par[:, :, 6] = rng.uniform(a1[0], a1[1], (batch, n))
    par[:, :, 7] = rng.uniform(a2[0], a2[1], (batch, n))
    mag = rng.uniform(bias[0], bias[1], (batch, n, 6))
    sgn = rng.integers(0, 2, (batch, n, 6))
    for b in range(batch):
        for i in range(n):
            for c in range(6):
                par[b, i, 8 + c] = mag[b, i, c] if sgn[b, i, c] == 1 else -mag[b, i, c]
    sig = rng.uniform(sigma[0], sigma[1], (batch, n))
    return par, sig


@njit(cache=True)
def reset_copy(rng, ptr, nbr, edge, sign, radius, clearance, lo, hi, q_des, att_range, spread,
               theta_max, speed, ang_speed, ranges, gust_on, gust_clip, x_out, par_out,
               sigma_out, gust_out):  # fmt: skip
    """One copy's episode draws in the order of ``TeamSimulator.reset`` (formation, team
    parameters, gust), written into that copy's rows. ``ranges`` (8, 2): mass, inertia,
    amplitude, frequency, a1, a2, bias, gust sigma. Returns ``(ok, p, q, v, w)``."""
    ok, p, q, v, w = sample_formation(rng, ptr, nbr, edge, sign, radius, clearance, lo, hi,
                                      q_des, att_range, spread, theta_max, speed,
                                      ang_speed)  # fmt: skip
    if not ok:
        return ok, p, q, v, w
    n = radius.shape[0]
    for i in range(n):
        x_out[i, 0:3] = p[i]
        x_out[i, 3:7] = quat_from_euler(q[i, 0], q[i, 1], q[i, 2])
        x_out[i, 7:10] = v[i]
        x_out[i, 10:13] = w[i]
    par, sig = sample_team(rng, 1, n, ranges[0], ranges[1], ranges[2], ranges[3], ranges[4],
                           ranges[5], ranges[6], ranges[7])  # fmt: skip
    par_out[:] = par[0]
    sigma_out[:] = sig[0]
    if gust_on:
        z = rng.standard_normal((1, n, 6))
        for i in range(n):
            for c in range(6):
                gust_out[i, c] = min(gust_clip, max(-gust_clip, sig[0, i] * z[0, i, c]))
    else:
        gust_out[:] = 0.0
    return ok, p, q, v, w
