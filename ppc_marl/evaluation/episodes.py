"""The judge's episodes: a policy on seeded episodes of a batched env, scored per episode.

One episode per copy of a :class:`~ppc_marl.environments.batch.FormationBatchEnv`
(``autoreset=False``: a finished copy is frozen). Batched policies act on every copy at
once; dict policies (``JudgedPolicy.per_episode``) run the episodes one by one. The
envelope events come from the env's own monitor, kept at every physics step (first exit
times, smallest margins, first collision and lost-link times per edge); the rest is
summed per control period here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.envelopes import rho_p_floor
from ..core.records import (
    ME_MAX_D2,
    ME_MIN_D2,
    ME_MIN_MP,
    ME_MIN_MQ,
    ME_T_COLL,
    ME_T_CONN,
    ME_T_EXIT_P,
    ME_T_EXIT_Q,
    ME_WIN_MP,
    ME_WIN_MQ,
    Count,
)
from ..environments.batch import FormationBatchEnv
from ..task.termination import R_SINGULARITY
from .policy_spec import JudgedPolicy, PolicyError

__all__ = ["EpisodeResults", "run_episodes", "ON_ERROR"]

#: What a policy failing mid-episode does: ``raise`` a :class:`PolicyError`, or ``fail``
#: the episode (scored as a failure, with the message in its row) and go on.
ON_ERROR = ("raise", "fail")


@dataclass
class EpisodeResults:
    """Per-episode rows, the violations and (optionally) one episode's error trace.

    Parameters
    ----------
    rows : list of dict
        One row per episode: policy, kind, scenario, seed, ``envelopes_held``,
        ``min_margin``, ``settling_time`` [s], final errors, effort, ``return``,
        ``cost``, ``steps``, ``policy_error`` and ``shield_activity``.
    violations : list of dict
        Every envelope exit, collision and lost link (first time per edge): ``seed``,
        ``time`` [s], ``kind``, ``level``, ``edge``, the pair and the margin reached.
    trace : dict or None
        The first episode's per-step arrays (``TRACE_FIELDS``, and ``pairs``: the edges
        as agent pairs), when asked for.
    """

    rows: list = field(default_factory=list)
    violations: list = field(default_factory=list)
    trace: dict | None = None


class _Totals:
    """Per-copy sums over an episode's control periods."""

    def __init__(self, b: int, n: int, m: int):
        self.steps = np.zeros(b, np.int64)
        self.inside = np.zeros(b)  # (edge, step) pairs inside the envelopes
        self.u2 = np.zeros(b)
        self.saturated = np.zeros(b)
        self.ret = np.zeros(b)
        self.cost = np.zeros(b)
        self.last_out = np.zeros(b, np.int64)  # last step out of the steady-state band
        self.final_band = np.zeros(b, bool)
        self.final_d = np.zeros(b)
        self.final_q = np.zeros(b)
        self.error = [None] * b  # the policy's failure, per copy
        self.reason = np.zeros(b, np.int64)  # termination reason code of each copy
        self.shielded = np.zeros(b)  # agent-steps a shield's safe law acted on
        self.n, self.m = n, m

    def add(self, venv: FormationBatchEnv, rew: np.ndarray, alive: np.ndarray) -> None:
        scn = venv.scenario
        period = scn.control_period
        a = alive
        self.steps[a] += 1
        self.inside[a] += (venv.last_flags[a, :, 0] == 0).sum(axis=1)
        self.u2[a] += (venv.last_u[a] ** 2).sum(axis=(1, 2)) * period
        self.saturated[a] += venv.last_saturated[a].sum(axis=1)
        self.ret[a] += rew.reshape(-1, self.n)[a].mean(axis=1)
        self.cost[a] += venv.last_costs[a].mean(axis=1)
        e_p, e_q = venv.last_e_p[a], venv.last_e_q[a]
        band = (np.abs(e_p) <= scn.rho_p_inf).all(axis=1) & (
            np.abs(e_q) <= scn.rho_q_inf[None, :, None]
        ).all(axis=(1, 2))
        idx = np.flatnonzero(a)
        self.last_out[idx[~band]] = self.steps[idx[~band]]
        self.final_band[idx] = band
        self.final_d[idx] = np.abs(np.sqrt(np.maximum(e_p + scn.d_des**2, 0.0)) - scn.d_des).max(
            axis=1
        )
        self.final_q[idx] = np.abs(e_q).max(axis=(1, 2))


def _check_actions(out, judged: JudgedPolicy, seeds, step: int, n: int, shape) -> np.ndarray:
    """The policy's output as (B * N, 6) float64, or a PolicyError naming what is wrong."""
    a = np.asarray(out)
    if a.shape != shape:
        where = " on the first observations" if step == 0 else ""
        raise PolicyError(
            f"policy {judged.name!r} returned actions of shape {a.shape}{where}; expected "
            f"{shape} (one 6-vector per agent of each copy, {n} agents)"
        )
    if a.dtype.kind not in "fiu":
        raise PolicyError(f"policy {judged.name!r} returned actions of dtype {a.dtype}")
    return a.astype(np.float64, copy=False)


def _bad_rows(a: np.ndarray) -> np.ndarray:
    return np.flatnonzero(~np.isfinite(a).all(axis=1))


def _dict_call(judged: JudgedPolicy, obs: np.ndarray, n: int) -> np.ndarray:
    """A dict policy on one copy's rows (N, size): the agents' actions stacked (N, 6)."""
    acts = judged.act({f"agent_{i}": obs[i] for i in range(n)})
    if not isinstance(acts, dict):
        raise PolicyError(
            f"policy {judged.name!r} (dict form) returned {type(acts).__name__}, not a dict "
            "of actions (pass batched=True for a policy on the batched rows)"
        )
    missing = [f"agent_{i}" for i in range(n) if f"agent_{i}" not in acts]
    if missing:
        raise PolicyError(f"policy {judged.name!r} returned no action for {missing[0]}")
    rows = []
    for i in range(n):
        v = np.asarray(acts[f"agent_{i}"], dtype=float)
        if v.shape != (6,):
            raise PolicyError(
                f"policy {judged.name!r} returned an action of shape {v.shape} for agent_{i}; "
                "expected (6,)"
            )
        rows.append(v)
    return np.stack(rows)


def _act(judged: JudgedPolicy, obs, seeds, step: int, n: int) -> np.ndarray:
    """Call the policy on ``obs`` (B * N, size); errors name the policy, seed(s) and step."""
    shape = (obs.shape[0], 6)
    who = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}..{seeds[-1]}"
    try:
        out = _dict_call(judged, obs, n) if judged.per_episode else judged.act(obs)
        return _check_actions(out, judged, seeds, step, n, shape)
    except PolicyError as exc:
        raise PolicyError(f"{exc} ({who}, step {step})") from None
    except Exception as exc:
        if step == 0:
            raise PolicyError(
                f"policy {judged.name!r} failed on the first observations (shape "
                f"{obs.shape}, {who}): {type(exc).__name__}: {exc}"
            ) from exc
        raise PolicyError(
            f"policy {judged.name!r} raised at step {step} ({who}): {type(exc).__name__}: {exc}"
        ) from exc


def _drive(judged, venv: FormationBatchEnv, seeds, on_error: str, trace: dict | None) -> _Totals:
    """Run one episode in every copy of ``venv`` (seeded with ``seeds``) to its end."""
    b, n, m = venv.n_copies, venv.n_agents, venv.scenario.n_edges
    venv.seed_copies(seeds)
    obs = venv.reset()
    tot = _Totals(b, n, m)
    alive = np.ones(b, bool)
    step = 0
    while alive.any():
        try:
            a = _act(judged, obs, seeds, step, n)
        except PolicyError as exc:
            if on_error == "raise" or step == 0:
                raise
            for c in np.flatnonzero(alive):
                tot.error[c] = str(exc)
            alive[:] = False
            break
        bad = _bad_rows(a)
        if len(bad):
            e = int(bad[0])
            msg = (
                f"policy {judged.name!r} returned a non-finite action at step {step} "
                f"(seed {seeds[e // n]}, agent_{e % n}): {a[e].tolist()}"
            )
            if on_error == "raise":
                raise PolicyError(msg)
            failed = [c for c in sorted(set((bad // n).tolist())) if alive[c]]
            for c in failed:
                tot.error[c] = msg
                alive[c] = False
            venv.freeze(failed)  # scored up to its failure: never stepped again
            a = np.where(np.isfinite(a), a, 0.0)
            if not alive.any():
                break
        if judged.active is not None:
            tot.shielded[alive] += judged.active().reshape(b, n)[alive].sum(axis=1)
        obs, rew, _, _ = venv.step(a)
        tot.add(venv, rew, alive)
        if trace is not None and alive[0]:
            _trace_step(trace, venv, tot.steps[0])
        ended = alive & venv.last_done
        tot.reason[ended] = venv.last_reason_codes[ended]
        alive &= ~venv.last_done
        step += 1
    return tot


#: Per-step arrays of a trace: (T,) or (T, M) or (T, M, 3).
TRACE_FIELDS = (
    "t", "e_p", "e_q", "rho_q", "upper_p", "lower_p", "xi_p", "xi_q", "margin_p", "margin_q"
)  # fmt: skip


def _trace_step(trace: dict, venv: FormationBatchEnv, steps: int) -> None:
    """Copy 0's errors and envelopes after its ``steps``-th control period (for figures).

    ``e_p`` [m^2] inside ``(lower_p, upper_p) = (-C_col, C_con) rho_p``, ``e_q`` [rad]
    inside ``+-rho_q``, their normalized forms ``xi`` and margins.
    """
    scn = venv.scenario
    t = steps * scn.control_period
    floor = rho_p_floor(scn.rho_p_inf, scn.c_col, scn.c_con)
    rho_p = (1 - floor) * np.exp(-scn.l_p * t) + floor
    rho_q = (scn.rho_q0 - scn.rho_q_inf) * np.exp(-scn.l_q * t) + scn.rho_q_inf
    e_p, e_q = venv.last_e_p[0].copy(), venv.last_e_q[0].copy()
    win = venv.engine.monitor.edge[0]
    values = {
        "t": t,
        "e_p": e_p,
        "e_q": e_q,
        "rho_q": rho_q,
        "upper_p": scn.c_con * rho_p,
        "lower_p": -scn.c_col * rho_p,
        "xi_p": e_p / rho_p,
        "xi_q": e_q / rho_q[:, None],
        "margin_p": win[:, ME_WIN_MP].copy(),
        "margin_q": win[:, ME_WIN_MQ].copy(),
    }
    for k in TRACE_FIELDS:
        trace[k].append(values[k])


def _events(venv: FormationBatchEnv, c: int, seed: int) -> list[dict]:
    """Copy ``c``'s envelope exits, collisions and lost links (first time per edge)."""
    scn = venv.scenario
    me = venv.engine.monitor.edge[c]
    out = []
    for k, (tail, head) in enumerate(scn.edges.tolist()):
        pair = (int(tail), int(head))
        for kind, level, col, margin_col in (
            ("envelope", "p", ME_T_EXIT_P, ME_MIN_MP),
            ("envelope", "q", ME_T_EXIT_Q, ME_MIN_MQ),
        ):
            if np.isfinite(me[k, col]):
                out.append(_event(seed, me[k, col], kind, level, k, pair, me[k, margin_col]))
        for kind, col, d2_col in (
            ("collision", ME_T_COLL, ME_MIN_D2),
            ("connectivity_loss", ME_T_CONN, ME_MAX_D2),
        ):
            if np.isfinite(me[k, col]):
                ev = _event(seed, me[k, col], kind, None, k, pair, min(me[k, ME_MIN_MP], 0.0))
                ev["distance"] = float(math.sqrt(max(me[k, d2_col], 0.0)))
                out.append(ev)
    return sorted(out, key=lambda e: (e["time"], e["edge"]))


def _event(seed, time, kind, level, edge, pair, margin) -> dict:
    return {
        "seed": int(seed),
        "time": round(float(time), 10),  # a sum of physics steps: drop the rounding noise
        "kind": kind,
        "level": level,
        "edge": int(edge),
        "agents": pair,
        "margin": float(margin),
        "distance": None,
    }


def _rows(judged, venv, seeds, tot: _Totals) -> list[dict]:
    scn = venv.scenario
    mon = venv.engine.monitor
    period = scn.control_period
    rows = []
    for c, s in enumerate(seeds):
        me = mon.edge[c]
        exited = bool(np.isfinite(me[:, [ME_T_EXIT_P, ME_T_EXIT_Q]]).any())
        coll = bool(np.isfinite(me[:, ME_T_COLL]).any())
        conn = bool(np.isfinite(me[:, ME_T_CONN]).any())
        diverged = bool(mon.counts[c, Count.DIVERGED] > 0)
        singular = bool(tot.reason[c] == R_SINGULARITY)
        failed = tot.error[c] is not None
        bad = exited or coll or conn or diverged or singular or failed
        steps = int(tot.steps[c])
        final_ok = bool(tot.final_band[c]) and not bad
        rows.append(
            {
                "policy": judged.name,
                "kind": judged.kind,
                "scenario": scn.name,
                "seed": int(s),
                "envelopes_held": not bad,
                "edge_steps_inside": float(tot.inside[c] / max(steps * scn.n_edges, 1)),
                "collision": coll,
                "connectivity_loss": conn,
                "diverged": diverged,
                "singular": singular,
                "min_margin": float(min(me[:, ME_MIN_MP].min(), me[:, ME_MIN_MQ].min()))
                if not diverged
                else -math.inf,
                "settling_time": float(tot.last_out[c] * period)
                if tot.final_band[c] and not diverged
                else math.inf,
                "final_in_band": final_ok,
                "final_distance_error": float(tot.final_d[c]),
                "final_orientation_error": float(tot.final_q[c]),
                "integral_u2": float(tot.u2[c]),
                "saturation_fraction": float(tot.saturated[c] / max(steps * scn.n_agents, 1)),
                "return": float(tot.ret[c]),
                "cost": float(tot.cost[c]),
                "cost_free": bool(tot.cost[c] == 0.0) and not bad,
                "steps": steps,
                "policy_error": tot.error[c],
                "shield_activity": float(tot.shielded[c] / max(steps * scn.n_agents, 1))
                if judged.active is not None
                else math.nan,
            }
        )
    return rows


def run_episodes(
    judged: JudgedPolicy,
    venv: FormationBatchEnv,
    seeds,
    *,
    on_error: str = "raise",
    trace: bool = False,
) -> EpisodeResults:
    """Run ``judged`` on one episode per seed; score each and list its violations.

    Parameters
    ----------
    judged : JudgedPolicy
        The policy in the judge's form (:func:`~ppc_marl.evaluation.policy_spec.resolve_policy`).
    venv : FormationBatchEnv
        With ``autoreset=False`` and one copy per seed (batched policies) or one copy
        (per-episode policies).
    seeds : sequence of int
        One episode per seed.
    on_error : {"raise", "fail"}
        See :data:`ON_ERROR`; a policy that cannot act on the first observations always
        raises.
    trace : bool
        Keep the first episode's errors and envelopes per control period
        (:data:`TRACE_FIELDS`, see :func:`_trace_step`) for figures.

    Returns
    -------
    EpisodeResults
        The rows in the order of ``seeds``, the violations, and the trace if asked for.

    Raises
    ------
    ValueError
        If ``on_error`` is not in ``ON_ERROR``.
    PolicyError
        If the policy fails on the first observations, or (``on_error="raise"``) at any
        later step: it raises, returns actions of the wrong shape or dtype, or a
        non-finite action (naming the policy, seed, step and agent).
    """
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    seeds = [int(s) for s in seeds]
    res = EpisodeResults()
    rec = {k: [] for k in TRACE_FIELDS} if trace else None
    groups = [[s] for s in seeds] if judged.per_episode else [seeds]
    for k, group in enumerate(groups):
        if judged.reset is not None:
            judged.reset()
        tot = _drive(judged, venv, group, on_error, rec if k == 0 else None)
        res.rows += _rows(judged, venv, group, tot)
        for c, s in enumerate(group):
            res.violations += _events(venv, c, s)
    if rec is not None:
        res.trace = {k: np.asarray(v) for k, v in rec.items()}
        res.trace["pairs"] = [tuple(map(int, e)) for e in venv.scenario.edges]
    return res
