"""Summary metrics of a rollout, in the safe-control community's terms.

All envelope figures use the normalized margins tracked at **every physics step** by the
compiled loop (``min_margin_*``: 1 at zero error, 0 on the bound, negative outside).
Settling and final errors use the recorded samples (one per control period).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rollout_metrics", "settling_time", "pairwise_collisions"]


def settling_time(t: np.ndarray, inside: np.ndarray) -> float:
    """First time after which ``inside`` (R,) stays True to the end; ``inf`` if never.

    Parameters
    ----------
    t : (R,) float array [s]
        Sample times.
    inside : (R,) bool array_like
        Whether each sample is inside the band.

    Returns
    -------
    float [s]
        ``t[k]`` of the first sample ``k`` from which every later sample is inside
        (``t[0]`` if all are), ``inf`` if the last one is not.

    Examples
    --------
    >>> import numpy as np
    >>> from ppc_marl.rollout.metrics import settling_time
    >>> settling_time(np.arange(4.0), [False, True, False, True])
    3.0
    """
    inside = np.asarray(inside, dtype=bool)
    if not inside[-1]:
        return float("inf")
    bad = np.flatnonzero(~inside)
    return float(t[0] if len(bad) == 0 else t[min(bad[-1] + 1, len(t) - 1)])


#: Up to this many bodies every pair is checked at once, sample-vectorized; above, a k-d
#: tree per sample (O(N log N) each).
DENSE_MAX_BODIES = 32


def pairwise_collisions(p: np.ndarray, radius: np.ndarray) -> int:
    """Number of recorded samples in which any two bodies overlap (any pair, not only edges).

    Samples with a non-finite position are skipped.

    Parameters
    ----------
    p : (R, N, 3) array [m]
        Positions at each of R samples.
    radius : (N,) array [m]
        Body radii; two bodies overlap at a distance <= ``r_i + r_j``.

    Returns
    -------
    int
        The number of samples with at least one overlapping pair.
    """
    p = np.asarray(p, dtype=float)
    radius = np.asarray(radius, dtype=float)
    finite = np.all(np.isfinite(p), axis=(1, 2))
    n = p.shape[1]
    if n <= DENSE_MAX_BODIES:
        i, j = np.triu_indices(n, 1)
        touch = radius[i] + radius[j]
        hit = np.zeros(len(p), dtype=bool)
        chunk = max(1, 2**20 // max(len(i), 1))
        for lo in range(0, len(p), chunk):
            d = np.linalg.norm(p[lo : lo + chunk, i] - p[lo : lo + chunk, j], axis=-1)
            hit[lo : lo + chunk] = np.any(d <= touch, axis=1)
        return int(np.count_nonzero(hit & finite))
    from scipy.spatial import cKDTree  # imported on use (memory of env-only processes)

    rmax = float(radius.max())
    count = 0
    for frame in p[finite]:
        pairs = cKDTree(frame).query_pairs(2 * rmax, output_type="ndarray")
        if len(pairs):
            d = np.linalg.norm(frame[pairs[:, 0]] - frame[pairs[:, 1]], axis=1)
            if np.any(d <= radius[pairs[:, 0]] + radius[pairs[:, 1]]):
                count += 1
    return count


def rollout_metrics(roll) -> dict:
    """Envelope, safety, accuracy and effort figures of one rollout (a plain dict).

    Parameters
    ----------
    roll : Rollout
        A rollout of :func:`~ppc_marl.rollout.simulate.simulate`.

    Returns
    -------
    dict
        ``envelopes_held`` and ``velocity_envelopes_held`` (bool); the smallest
        normalized margins (``min_margin_p/q/v``, and per edge or agent); step counts of
        violations, collisions, connectivity losses and singular attitudes;
        ``any_pair_collision_samples`` (:func:`pairwise_collisions`); ``diverged``;
        ``settling_time`` [s] into the steady-state band (:func:`settling_time`); final
        errors (``final_distance_error_max`` [m], ``final_e_p_max`` [m^2],
        ``final_e_q_max`` [rad]); effort (``integral_u2``, ``saturation_fraction``,
        ``held_at_bound``, ``max_abs_force`` [N], ``max_abs_torque`` [N m],
        ``total_variation_u``).
    """
    scn = roll.scenario
    st = roll.stats
    mp, mq, mv = roll.min_margin_p, roll.min_margin_q, roll.min_margin_v
    in_band_p = np.abs(roll.e_p) <= scn.rho_p_inf  # (R, M) squared-distance band [m^2]
    in_band_q = np.all(np.abs(roll.e_q) <= scn.rho_q_inf[:, None], axis=-1)
    finite = np.all(np.isfinite(roll.e_p), axis=1)
    band = np.all(in_band_p & in_band_q, axis=1) & finite
    final = -1
    u_abs = np.abs(roll.u[np.all(np.isfinite(roll.u), axis=(1, 2))])
    evals = max(st["controller_evaluations"], 1)
    out = {
        "envelopes_held": bool(
            st["violation_steps"] == 0
            and not st["diverged"]
            and not any(e["level"] in ("p", "q") for e in roll.exits)
        ),
        "velocity_envelopes_held": bool(
            st["velocity_violation_steps"] == 0 and not any(e["level"] == "v" for e in roll.exits)
        ),
        "min_margin_p": float(mp.min()),
        "min_margin_q": float(mq.min()),
        "min_margin_v": float(mv.min()),
        "min_margin_p_per_edge": mp.tolist(),
        "min_margin_q_per_edge": mq.tolist(),
        "min_margin_v_per_agent": mv.tolist(),
        "violation_steps": st["violation_steps"],
        "velocity_violation_steps": st["velocity_violation_steps"],
        "collision_steps": st["collision_steps"],
        "connectivity_loss_steps": st["connectivity_loss_steps"],
        "any_pair_collision_samples": pairwise_collisions(roll.p, scn.radius),
        "singular_steps": st["singular_steps"],
        "diverged": st["diverged"],
        "settling_time": settling_time(roll.t, band),
        "final_distance_error_max": float(np.nanmax(np.abs(roll.distance[final] - scn.d_des))),
        "final_e_p_max": float(np.nanmax(np.abs(roll.e_p[final]))),
        "final_e_q_max": float(np.nanmax(np.abs(roll.e_q[final]))),
        "integral_u2": st["integral_u2"],
        "saturation_fraction": st["saturated_evaluations"] / evals,
        "held_at_bound": st["held_p"] + st["held_q"] + st["held_v"],
        "max_abs_force": float(u_abs[..., :3].max()) if u_abs.size else float("nan"),
        "max_abs_torque": float(u_abs[..., 3:].max()) if u_abs.size else float("nan"),
        "total_variation_u": float(np.nansum(np.abs(np.diff(roll.u, axis=0)))),
    }
    return out
