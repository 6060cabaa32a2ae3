"""Judge policies against PPC's envelope guarantees: ``ppc-marl evaluate``.

Every policy runs the same seeded episodes (one episode per copy of a batched
:class:`~ppc_marl.environments.batch.FormationBatchEnv`, no autoreset). Metrics per
episode:

==========================  ============================================================
``envelopes_held``          no distance/orientation envelope left at any physics step
``edge_steps_inside``       fraction of (edge, step) pairs inside the envelopes
``collision``               an edge at or below d_col (the episode terminates)
``connectivity_loss``       an edge at or beyond d_con (the episode terminates)
``min_margin``              smallest normalized margin (1: zero error, <= 0: outside)
``settling_time``           time after which every edge stays inside the rho_inf band [s]
``final_in_band``           the last step has every edge inside the steady-state band
``final_distance_error``    max over edges of ``| |p_l - p_m| - d_des |`` at the end [m]
``final_orientation_error`` max over edges of ``|e_q|`` at the end [rad]
``integral_u2``             ``sum_i int |u_i|^2 dt`` [N^2 s, mixed with N^2 m^2 s]
``saturation_fraction``     fraction of agent-steps with an action outside ``[-1, 1]``
``return``                  sum over steps of the team-mean reward
==========================  ============================================================

A **guarantee map** repeats the episodes over a grid of control periods and
disturbance scales and reports the fraction of episodes with a violation.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..controllers import CONTROLLERS
from ..environments.batch import FormationBatchEnv
from ..policies import policy_for
from ..scenario import Scenario, load_scenario

__all__ = ["evaluate_policy", "load_policy", "run_evaluation", "guarantee_map", "METRICS"]

METRICS = (
    "envelopes_held",
    "edge_steps_inside",
    "collision",
    "connectivity_loss",
    "min_margin",
    "settling_time",
    "final_in_band",
    "final_distance_error",
    "final_orientation_error",
    "integral_u2",
    "saturation_fraction",
    "return",
)
ANALYTIC = tuple(CONTROLLERS)


@dataclass
class LoadedPolicy:
    """A policy acting on a vec env's observations ``(B * N, size) -> (B * N, 6)``."""

    name: str
    kind: str
    act: Callable[[np.ndarray], np.ndarray]


def _torch_threads() -> None:
    try:
        import torch

        torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    except ImportError:  # pragma: no cover
        pass


def load_policy(spec: str, venv: FormationBatchEnv) -> LoadedPolicy:
    """A registered controller's name (``"ppc"``, ``"gradient"``, ``"zero"``) or a model
    folder made by ``train.py``.

    A model folder holds ``model.zip`` and ``config.yaml`` (``algo``: ``ppo``,
    ``residual_ppo`` or ``sac``; ``beta`` for the residual).
    """
    if spec in ANALYTIC:
        pol = policy_for(spec, venv)
        return LoadedPolicy(spec, "analytic", lambda o: pol.predict(o)[0])
    folder = Path(spec)
    if not (folder / "model.zip").is_file():
        raise ValueError(
            f"policy {spec!r} is neither one of {ANALYTIC} nor a folder with model.zip"
        )
    import yaml

    cfg = (
        yaml.safe_load((folder / "config.yaml").read_text())
        if (folder / "config.yaml").is_file()
        else {}
    )
    algo = cfg.get("algo", "ppo")
    _torch_threads()
    name = cfg.get("name", folder.name)
    if algo in ("ppo", "residual_ppo"):
        from stable_baselines3 import PPO

        model = PPO.load(folder / "model.zip", device="cpu")
        if algo == "ppo":
            return LoadedPolicy(name, "ppo", lambda o: model.predict(o, deterministic=True)[0])
        from ..rl.residual import residual_action

        beta = float(cfg["beta"])
        ppc = policy_for("ppc", venv)

        def act(o):
            return residual_action(ppc.predict(o)[0], model.predict(o, deterministic=True)[0], beta)

        return LoadedPolicy(name, "residual_ppo", act)
    if algo == "sac":
        from stable_baselines3 import SAC

        model = SAC.load(folder / "model.zip", device="cpu")
        n, size = venv.n_agents, venv.layout.size

        def act_joint(o):
            joint = o.reshape(-1, n * size)
            return model.predict(joint, deterministic=True)[0].reshape(-1, 6)

        return LoadedPolicy(name, "sac", act_joint)
    raise ValueError(f"{folder}/config.yaml: unknown algo {algo!r}")


def evaluate_policy(
    spec: str, scenario: Scenario | str, seeds, record: bool = False, **env_kwargs
) -> tuple[list[dict], dict | None]:
    """Run one episode per seed (batched) and return per-episode metric rows.

    With ``record``, also the trajectory of the first seed's normalized errors
    (``t``, ``xi_p`` (T, M), ``xi_q`` (T, M, 3)) for plots.
    """
    seeds = list(seeds)
    scn = load_scenario(scenario) if isinstance(scenario, str) else scenario
    venv = FormationBatchEnv(scn, n_copies=len(seeds), autoreset=False, **env_kwargs)
    venv.seed_copies(seeds)
    policy = load_policy(spec, venv)
    b, n, m = venv.n_copies, venv.n_agents, scn.n_edges
    period = scn.control_period
    obs = venv.reset()
    alive = np.ones(b, bool)
    held = np.ones(b, bool)
    inside = np.zeros(b)
    edge_steps = np.zeros(b)
    coll = np.zeros(b, bool)
    conn = np.zeros(b, bool)
    min_margin = np.full(b, np.inf)
    last_out = np.zeros(b)  # steps until the last step out of band
    steps = np.zeros(b)
    u2 = np.zeros(b)
    sat = np.zeros(b)
    ret = np.zeros(b)
    final_band = np.zeros(b, bool)
    final_d = np.zeros(b)
    final_q = np.zeros(b)
    rec = {"t": [], "xi_p": [], "xi_q": []} if record else None
    rho_p_inf, rho_q_inf = scn.rho_p_inf, scn.rho_q_inf
    floor = rho_p_inf / np.maximum(scn.c_col, scn.c_con)
    while alive.any():
        actions = policy.act(obs)
        obs, rew, _, _ = venv.step(actions)
        a = alive
        fl = venv.last_flags
        steps[a] += 1
        held[a] &= ~fl[a, :, 0].any(axis=1)
        inside[a] += (~fl[a, :, 0].astype(bool)).sum(axis=1)
        edge_steps[a] += m
        coll[a] |= fl[a, :, 1].any(axis=1)
        conn[a] |= fl[a, :, 2].any(axis=1)
        min_margin[a] = np.minimum(min_margin[a], venv.last_margins[a].min(axis=1))
        e_p, e_q = venv.last_e_p, venv.last_e_q
        band = (np.abs(e_p) <= rho_p_inf).all(axis=1) & (
            np.abs(e_q) <= rho_q_inf[None, :, None]
        ).all(axis=(1, 2))
        last_out[a & ~band] = steps[a & ~band]
        u2[a] += (venv.last_u[a] ** 2).sum(axis=(1, 2)) * period
        sat[a] += venv.last_saturated[a].sum(axis=1)
        ret[a] += rew.reshape(b, n)[a].mean(axis=1)
        dist = np.sqrt(np.maximum(e_p + scn.d_des**2, 0.0))
        final_band[a] = band[a]
        final_d[a] = np.abs(dist - scn.d_des).max(axis=1)[a]
        final_q[a] = np.abs(e_q).max(axis=(1, 2))[a]
        if record and alive[0]:
            t = steps[0] * period
            rho_p = (1 - floor) * np.exp(-scn.l_p * t) + floor
            rho_q = (scn.rho_q0 - rho_q_inf) * np.exp(-scn.l_q * t) + rho_q_inf
            rec["t"].append(t)
            rec["xi_p"].append(e_p[0] / rho_p)
            rec["xi_q"].append(e_q[0] / rho_q[:, None])
        alive &= ~venv.last_done
    rows = []
    for k, s in enumerate(seeds):
        rows.append(
            {
                "policy": policy.name,
                "kind": policy.kind,
                "scenario": scn.name,
                "seed": int(s),
                "envelopes_held": bool(held[k] and not coll[k] and not conn[k]),
                "edge_steps_inside": float(inside[k] / max(edge_steps[k], 1)),
                "collision": bool(coll[k]),
                "connectivity_loss": bool(conn[k]),
                "min_margin": float(min_margin[k]),
                "settling_time": float(last_out[k] * period) if final_band[k] else math.inf,
                "final_in_band": bool(final_band[k] and not coll[k] and not conn[k]),
                "final_distance_error": float(final_d[k]),
                "final_orientation_error": float(final_q[k]),
                "integral_u2": float(u2[k]),
                "saturation_fraction": float(sat[k] / max(steps[k] * n, 1)),
                "return": float(ret[k]),
                "steps": int(steps[k]),
            }
        )
    if record:
        rec = {k: np.asarray(v) for k, v in rec.items()}
    return rows, rec


def summarize(rows: list[dict]) -> dict:
    """Per-policy means (fractions for booleans); medians for settling time."""
    out: dict = {}
    for name in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == name]
        s = {"episodes": len(mine), "kind": mine[0]["kind"]}
        for key in METRICS:
            vals = np.array([r[key] for r in mine], dtype=float)
            if key == "settling_time":
                s["settling_time_median"] = float(np.median(vals))
            elif key == "min_margin":
                s["min_margin"] = float(vals.min())
            else:
                s[key] = float(vals.mean())
        out[name] = s
    return out


def markdown_table(summary: dict) -> str:
    cols = [
        ("envelopes_held", "held (frac)"),
        ("edge_steps_inside", "edge-steps in"),
        ("collision", "collision"),
        ("connectivity_loss", "conn. loss"),
        ("min_margin", "min margin"),
        ("settling_time_median", "settle [s]"),
        ("final_in_band", "final in band"),
        ("final_distance_error", "final dist err [m]"),
        ("final_orientation_error", "final orient err [rad]"),
        ("integral_u2", "int |u|^2"),
        ("saturation_fraction", "saturated"),
        ("return", "return"),
    ]
    head = "| policy | episodes | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "---|" * (len(cols) + 2)
    lines = [head, sep]
    for name, s in summary.items():
        cells = [f"{s[c]:.4g}" for c, _ in cols]
        lines.append(f"| {name} | {s['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _scaled_disturbance(scn: Scenario, scale: float) -> dict:
    """Overrides that multiply every disturbance magnitude by ``scale``."""
    return {
        "sinusoid_amplitude": tuple(scale * v for v in scn.sinusoid_amplitude),
        "gust_sigma": tuple(scale * v for v in scn.gust_sigma),
        "gust_clip": scale * scn.gust_clip if scn.gust_clip > 0 else 0.0,
        "bias": tuple(scale * v for v in scn.bias),
    }


def _map_cell(args):
    spec, scn_name, period, scale, seeds = args
    base = load_scenario(scn_name)
    over = _scaled_disturbance(base, scale)
    over["control_period"] = period
    scn = base.replace(**over)
    rows, _ = evaluate_policy(spec, scn, seeds)
    viol = 1.0 - np.mean([r["envelopes_held"] for r in rows])
    return spec, period, scale, float(viol)


def guarantee_map(
    policies, scenario: str, periods, scales, seeds, workers: int = 2, progress=None
) -> list[dict]:
    """Violation rate (fraction of episodes leaving an envelope) over a grid of control
    periods [s] and disturbance scales, per policy; cells spread over ``workers`` processes.
    """
    cells = [(p, scenario, t, s, list(seeds)) for p in policies for t in periods for s in scales]
    out = []
    if workers > 1:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_torch_threads_one) as pool:
            for res in pool.imap(_map_cell, cells):
                out.append(res)
                if progress:
                    progress.update(1)
    else:
        for c in cells:
            out.append(_map_cell(c))
            if progress:
                progress.update(1)
    return [
        {
            "policy": Path(p).name if p not in ANALYTIC else p,
            "control_period": t,
            "disturbance_scale": s,
            "violation_rate": v,
        }
        for p, t, s, v in out
    ]


def _torch_threads_one() -> None:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def default_models(root: str | Path = "baselines/models") -> list[str]:
    """Every model folder shipped under ``root`` (sorted)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(str(p) for p in root.iterdir() if (p / "model.zip").is_file())


def find_models(root: str | Path = "baselines/models") -> tuple[list[str], Path | None]:
    """The shipped models: under ``root`` as given (relative to the working folder), else
    under the source tree this package runs from (an editable install or a clone).
    Returns ``(model folders, where)``; ``where`` is None when none were found."""
    candidates = [Path(root)]
    if not Path(root).is_absolute():
        candidates.append(Path(__file__).resolve().parents[2] / root)
    for c in candidates:
        models = default_models(c)
        if models:
            return models, c
    return [], None


#: Files one evaluation writes into its output folder (a re-run replaces them all).
OUTPUT_FILES = (
    "episodes.csv",
    "summary.json",
    "summary.md",
    "guarantee_map.csv",
    "errors_vs_envelopes.png",
    "guarantee_map.png",
)


def run_evaluation(
    out: str | Path = "results/evaluate",
    scenarios=("default",),
    policies=None,
    episodes: int = 100,
    seed: int = 0,
    periods=(0.01, 0.02, 0.04, 0.06),
    scales=(0.0, 1.0, 2.0, 4.0),
    map_episodes: int = 20,
    workers: int = 2,
    models_root="baselines/models",
    plots: bool = True,
) -> dict:
    """The full evaluation: tables, CSV, JSON, plots and the guarantee map under ``out``."""
    from tqdm import tqdm

    out = Path(out)
    if isinstance(episodes, bool) or int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    out.mkdir(parents=True, exist_ok=True)
    # an output folder holds one run's results: the files of an earlier run go first
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    for stale in out.glob("satisfaction_*.png"):
        stale.unlink()
    if policies is None:
        policies = ["ppc", "gradient", "zero", *find_models(models_root)[0]]
    _torch_threads()
    seeds = list(range(seed, seed + episodes))
    rows, records = [], {}
    for scn_name in scenarios:
        for spec in tqdm(policies, desc=f"evaluate {scn_name}", unit="policy"):
            r, rec = evaluate_policy(spec, scn_name, seeds, record=True)
            rows += r
            records[(scn_name, r[0]["policy"])] = rec
    summary = {s: summarize([r for r in rows if r["scenario"] == s]) for s in scenarios}
    _write_rows(out / "episodes.csv", rows)
    mapped = [p for p in policies if p != "zero"]  # zero leaves every envelope at once
    map_rows = []
    if map_episodes > 0 and periods and scales:
        total = len(mapped) * len(periods) * len(scales)
        with tqdm(total=total, desc="guarantee map", unit="cell") as bar:
            map_seeds = range(10_000, 10_000 + map_episodes)
            map_rows = guarantee_map(mapped, scenarios[0], periods, scales, map_seeds, workers, bar)
        _write_rows(out / "guarantee_map.csv", map_rows)
    result = {
        "episodes_per_policy": episodes,
        "seeds": [seeds[0], seeds[-1]],
        "summary": summary,
        "guarantee_map": map_rows,
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    md = []
    for s in scenarios:
        md.append(f"## {s}: {episodes} seeded episodes per policy (seeds {seeds[0]}-{seeds[-1]})")
        md.append("")
        md.append(markdown_table(summary[s]))
        md.append("")
    if map_rows:
        md.append(
            f"## Guarantee map ({scenarios[0]}, {map_episodes} episodes per cell): "
            "fraction of episodes that left an envelope"
        )
        md.append("")
        md.append(_map_markdown(map_rows))
    (out / "summary.md").write_text("\n".join(md) + "\n")
    if plots:
        from ..viz.plotting import evaluation_figures

        evaluation_figures(summary, records, map_rows, load_scenario(scenarios[0]), out)
    result["files"] = sorted(p.name for p in out.iterdir() if p.is_file())
    return result


def _map_markdown(map_rows: list[dict]) -> str:
    lines = []
    for pol in dict.fromkeys(r["policy"] for r in map_rows):
        mine = [r for r in map_rows if r["policy"] == pol]
        periods = sorted({r["control_period"] for r in mine})
        scales = sorted({r["disturbance_scale"] for r in mine})
        lines.append(f"**{pol}** (rows: control period [s]; columns: disturbance scale)")
        lines.append("")
        lines.append("| T \\ scale | " + " | ".join(f"{s:g}" for s in scales) + " |")
        lines.append("|" + "---|" * (len(scales) + 1))
        for t in periods:
            vals = {
                r["disturbance_scale"]: r["violation_rate"]
                for r in mine
                if r["control_period"] == t
            }
            lines.append(f"| {t:g} | " + " | ".join(f"{vals[s]:.2f}" for s in scales) + " |")
        lines.append("")
    return "\n".join(lines)


def _write_rows(path: Path, rows: list[dict]) -> None:
    import csv

    if not rows:
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
