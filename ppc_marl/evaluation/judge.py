"""``ppc-marl evaluate``: every policy against PPC's guarantees, tables, plots, a map.

Each policy is judged by :func:`~ppc_marl.evaluation.report.evaluate` on the same seeded
episodes (columns: :data:`~ppc_marl.evaluation.report.COLUMNS`). A **guarantee map**
repeats the episodes over a grid of control periods and disturbance scales and reports
the fraction of episodes with a violation.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..controllers import default_policies
from ..environments.batch import FormationBatchEnv
from ..scenario import Scenario, load_scenario
from .partial import PartialResults, scenario_fingerprint
from .policy_spec import PolicyMismatch, resolve_policy
from .report import COLUMNS, EvaluationReport, evaluate, markdown_table

__all__ = ["run_evaluation", "guarantee_map", "find_models", "default_models", "METRICS"]

#: The per-episode metrics (the summary columns).
METRICS = tuple(c[0] for c in COLUMNS)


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
    report = evaluate(spec, scn, len(seeds), seeds[0])
    viol = 1.0 - np.mean([r["envelopes_held"] for r in report.episodes])
    return report.policy, period, scale, float(viol)


def _map_cell_at(item):
    """``(i, _map_cell(cell))`` of ``item = (i, cell)`` (cells finishing in any order)."""
    i, cell = item
    return i, _map_cell(cell)


def guarantee_map(
    policies,
    scenario: str,
    periods,
    scales,
    seeds,
    workers: int = 2,
    progress=None,
    backend: str = "local",
    *,
    partial: PartialResults | None = None,
) -> list[dict]:
    """Violation rate per policy over a grid of control periods and disturbance scales.

    The violation rate is the fraction of episodes leaving an envelope. The cells spread
    over ``workers`` processes (``backend="local"``) or over Ray tasks (``"ray"``, Ray
    initialized by the caller). With ``partial``, each cell is written there as it
    finishes, and a matching cell already there is reused (see
    :mod:`ppc_marl.evaluation.partial`).

    Parameters
    ----------
    policies : list of str or path
        The policies, by name or path (worker processes rebuild them; see
        :func:`~ppc_marl.evaluation.report.evaluate`).
    scenario : str
        The shipped scenario's name.
    periods : iterable of float
        The control periods [s] (rows of the map).
    scales : iterable of float
        The factors on every disturbance magnitude (columns of the map).
    seeds : iterable of int
        The episodes' seeds, consecutive; the same in every cell.
    workers : int
        Local worker processes (``backend="local"``; 1: in this process).
    progress : tqdm-like, optional
        Its ``update(n)`` is called as cells finish (and with the cells reused).
    backend : {"local", "ray"}
        Where the cells run.
    partial : PartialResults, optional
        Where finished cells are kept and reused from.

    Returns
    -------
    list of dict
        One row per (policy, period, scale), in that order: ``policy`` (the report's
        name), ``control_period`` [s], ``disturbance_scale`` and ``violation_rate`` (in
        [0, 1]).

    Raises
    ------
    ValueError
        If ``seeds`` are not consecutive.
    """
    seeds = list(seeds)
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError("guarantee_map: seeds must be consecutive")
    cells = [(p, scenario, t, s, seeds) for p in policies for t in periods for s in scales]
    out = [None] * len(cells)
    keys = [None] * len(cells)
    if partial is not None:
        scn_fp = scenario_fingerprint(scenario)
        for i, (p, _, t, s, _) in enumerate(cells):
            keys[i] = partial.key(
                "map", p, scenario=scn_fp, period=t, scale=s, seeds=[seeds[0], len(seeds)]
            )
            hit, value = partial.get(keys[i])
            if hit:
                out[i] = value
        if progress:
            progress.update(sum(v is not None for v in out))
    todo = [i for i, v in enumerate(out) if v is None]

    def finished(i, res):
        out[i] = res
        if partial is not None:
            partial.put(keys[i], res)
        if progress:
            progress.update(1)

    if backend == "ray":
        _ray_map(_map_cell, [(cells[i],) for i in todo], on_done=lambda j, r: finished(todo[j], r))
    elif workers > 1 and len(todo) > 1:
        with worker_pool(min(workers, len(todo))) as pool:
            for i, res in pool.imap_unordered(_map_cell_at, [(i, cells[i]) for i in todo]):
                finished(i, res)
    else:
        for i in todo:
            finished(i, _map_cell(cells[i]))
    return [
        {
            "policy": p,
            "control_period": t,
            "disturbance_scale": s,
            "violation_rate": v,
        }
        for p, t, s, v in out
    ]


#: How often Ray runs a task again whose worker died (killed, out of memory, its node
#: lost): a dead worker costs only its task. A task raising is not retried.
RAY_TASK_RETRIES = 3


def _ray_map(fn, arg_tuples: list, progress=None, on_done=None) -> list:
    """``[fn(*args) for args in arg_tuples]`` as Ray tasks, in order.

    One CPU each, retried when their worker dies; ``on_done(i, result)`` as each task
    finishes.
    """
    import ray

    task = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(_in_ray_worker(fn))
    refs = [task.remote(*args) for args in arg_tuples]
    where = {ref: i for i, ref in enumerate(refs)}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        if on_done is not None:
            for ref in done:
                on_done(where[ref], ray.get(ref))
        if progress:
            progress.update(len(done))
    return ray.get(refs)


def _in_ray_worker(fn):
    def run(*args):
        _one_thread_each()
        return fn(*args)

    run.__name__ = fn.__name__
    return run


def _evaluate_spec(spec, scn_name: str, episodes: int, seed: int, on_error: str, trace: bool):
    """One policy on one scenario in a Ray task, exactly as :func:`run_evaluation` does."""
    return evaluate(spec, scn_name, episodes, seed, trace=trace, on_error=on_error)


def worker_pool(workers: int):
    """The judge's local worker processes (spawned; one compute thread each)."""
    import multiprocessing as mp

    return mp.get_context("spawn").Pool(workers, initializer=_one_thread_each)


def _one_thread_each() -> None:
    """A worker process of the judge computes on one thread (numba's and torch's).

    The workers already take one core each, and a batch of 16 copies or more would
    otherwise start numba's parallel team of threads in every worker.
    """
    import numba

    numba.set_num_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def default_models(root: str | Path = "baselines/models") -> list[str]:
    """Every model folder shipped under ``root`` (sorted).

    Parameters
    ----------
    root : str or path
        The folder whose subfolders holding a ``model.zip`` or an ``actor.npz`` are
        model folders.

    Returns
    -------
    list of str
        The model folders' paths, sorted (empty when ``root`` is not a folder).
    """
    root = Path(root)
    if not root.is_dir():
        return []
    shipped = ("model.zip", "actor.npz")
    return sorted(str(p) for p in root.iterdir() if any((p / f).is_file() for f in shipped))


def find_models(root: str | Path = "baselines/models") -> tuple[list[str], Path | None]:
    """The shipped models, under ``root`` or under the source tree this package runs from.

    Under ``root`` as given (relative to the working folder), else under the source tree
    this package runs from (an editable install or a clone).

    Parameters
    ----------
    root : str or path
        The models' folder (:func:`default_models`).

    Returns
    -------
    (list of str, Path or None)
        ``(model folders, where)``; ``where`` is None when none were found.
    """
    candidates = [Path(root)]
    if not Path(root).is_absolute():
        candidates.append(Path(__file__).resolve().parents[2] / root)
    for c in candidates:
        models = default_models(c)
        if models:
            return models, c
    return [], None


#: Files one evaluation writes into its output folder (a re-run replaces them all; until
#: it ends, the finished pieces it keeps for ``resume`` are in its ``partial`` folder).
OUTPUT_FILES = (
    "episodes.csv",
    "violations.csv",
    "summary.json",
    "summary.md",
    "guarantee_map.csv",
    "errors_vs_envelopes.png",
    "guarantee_map.png",
    "learning_curves.png",
)


@dataclass(frozen=True)
class _Settings:
    """One evaluation's settings (:func:`run_evaluation`'s arguments)."""

    out: Path
    scenarios: tuple
    policies: list | None
    episodes: int
    seed: int
    periods: tuple
    scales: tuple
    map_episodes: int
    workers: int
    plots: bool
    on_error: str
    backend: str
    resume: bool = False


def run_evaluation(
    out: str | Path = "results/evaluate",
    scenarios=("default",),
    policies=None,
    episodes: int = 100,
    seed: int = 0,
    periods=(0.01, 0.02, 0.04, 0.06),
    scales=(0.0, 1.0, 2.0, 4.0),
    map_episodes: int = 10,
    workers: int = 2,
    plots: bool = True,
    on_error: str = "raise",
    backend: str = "local",
    resume: bool = False,
) -> dict:
    """The full evaluation: tables, CSV, JSON, plots and the guarantee map under ``out``.

    ``policies=None`` judges the registry's default baselines
    (:func:`ppc_marl.controllers.default_policies`: PPC, the gradient law, zero force) and
    the shipped models (``baselines/models``). ``backend``: ``"local"`` (map cells over ``workers``
    processes) or ``"ray"`` / ``"ray:ADDRESS"`` (``ADDRESS`` ``auto`` or
    ``ray://HOST:PORT``; default a local Ray): each (scenario, policy) and each map cell is
    a Ray task (run again if its worker dies). The files written are the same for either
    backend and the same seeds.

    Until the run ends, each finished (scenario, policy) and map cell is kept under
    ``out/partial`` (:mod:`ppc_marl.evaluation.partial`); ``resume=True`` reuses those of
    an earlier run (killed, say) whose inputs match and computes the rest, so that the files
    written are those of an uninterrupted run. ``resume=False`` starts over.

    Parameters
    ----------
    out : str or path
        The output folder (created; the files of an earlier run in it are replaced).
    scenarios : iterable of str
        The shipped scenarios' names; the guarantee map and the figures are on the first.
    policies : list, optional
        Any policies :func:`~ppc_marl.evaluation.report.evaluate` takes (default: the
        default baselines and the shipped models, see above); a policy that cannot act
        on a scenario's team is skipped there, with the reason.
    episodes : int
        Seeded episodes per (scenario, policy), >= 1.
    seed : int
        The first episode's seed.
    periods : iterable of float
        The guarantee map's control periods [s].
    scales : iterable of float
        The guarantee map's disturbance scales.
    map_episodes : int
        Episodes per map cell (seeds from 10000); 0 switches the map off.
    workers : int
        Local worker processes for the map cells.
    plots : bool
        Draw the figures (and keep the first scenario's traces they draw).
    on_error : {"raise", "fail"}
        A policy raising mid-episode: raise, or score the episode as a failure
        (:func:`~ppc_marl.evaluation.report.evaluate`).
    backend : str
        ``"local"``, ``"ray"`` or ``"ray:ADDRESS"`` (see above).
    resume : bool
        Reuse the matching finished pieces of an earlier run under ``out/partial``.

    Returns
    -------
    dict
        ``episodes_per_policy``, ``seeds`` (first and last), ``summary`` (``{scenario:
        {policy: summary}}``), ``worst_seeds`` (``{"scenario/policy": seeds}``),
        ``skipped``, ``guarantee_map`` (:func:`guarantee_map`'s rows), ``resumed`` (the
        pieces reused) and ``files`` (the names written under ``out``); all but the last
        two are also ``summary.json``.

    Raises
    ------
    ValueError
        If ``backend`` is not one of the forms above, or ``episodes < 1``.
    """
    kind, _, address = str(backend).partition(":")
    if kind not in ("local", "ray") or (kind == "local" and address):
        raise ValueError(f"backend must be 'local', 'ray' or 'ray:ADDRESS', got {backend!r}")
    settings = _Settings(
        Path(out), tuple(scenarios), policies, episodes, seed, tuple(periods), tuple(scales),
        map_episodes, workers, plots, on_error, kind, bool(resume),
    )  # fmt: skip
    if kind == "local":
        return _evaluate_all(settings)
    import ray

    ray.init(address=address or None, ignore_reinit_error=True, include_dashboard=False)
    try:
        return _evaluate_all(settings)
    finally:
        ray.shutdown()


def _evaluate_all(st: _Settings) -> dict:
    """:func:`run_evaluation` once its settings are checked (and Ray started, if used)."""
    if isinstance(st.episodes, bool) or int(st.episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {st.episodes!r}")
    out = _fresh_output_folder(st.out)
    partial = PartialResults(out, st.resume)
    policies = st.policies
    if policies is None:
        policies = [*default_policies(), *find_models()[0]]
    judged, skipped = _resolve_everywhere(policies, st.scenarios)
    reports = _judge_policies(st, judged, partial)
    _write_rows(out / "episodes.csv", [r for rep in reports for r in rep.episodes])
    violations = [
        {"policy": rep.policy, "scenario": rep.scenario, **v}
        for rep in reports
        for v in rep.violations
    ]
    _write_rows(out / "violations.csv", violations)
    map_rows = _map_policies(st, judged[st.scenarios[0]], partial)
    if map_rows:
        _write_rows(out / "guarantee_map.csv", map_rows)
    summary = {s: {r.policy: r.summary for r in reports if r.scenario == s} for s in st.scenarios}
    seeds = list(range(st.seed, st.seed + st.episodes))
    result = {
        "episodes_per_policy": st.episodes,
        "seeds": [seeds[0], seeds[-1]],
        "summary": summary,
        "worst_seeds": {f"{r.scenario}/{r.policy}": r.worst() for r in reports},
        "skipped": skipped,
        "guarantee_map": map_rows,
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    (out / "summary.md").write_text(_summary_markdown(st, summary, reports, skipped, map_rows))
    if st.plots:
        _write_figures(st, summary, reports, map_rows, judged[st.scenarios[0]])
    partial.finish()
    if st.resume:
        print(
            f"note: resumed {partial.reused} of {partial.wanted} finished pieces from "
            f"{partial.root}",
            file=sys.stderr,
        )
        if partial.other_source:
            print(
                f"note: {partial.other_source} of them were computed by another source of "
                "ppc_marl (edited since): run without --resume if that edit changes results",
                file=sys.stderr,
            )
    result["resumed"] = partial.reused
    result["files"] = sorted(p.name for p in out.iterdir() if p.is_file())
    return result


def _fresh_output_folder(out: Path) -> Path:
    """``out``, created, without the files of an earlier run (one run's results each)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    for stale in out.glob("satisfaction_*.png"):
        stale.unlink()
    return out


def _resolve_everywhere(policies: list, scenarios: tuple) -> tuple[dict, list]:
    """Every policy resolved (and refused) on every scenario before anything runs.

    Returns ``({scenario: [(spec, JudgedPolicy)]}, skipped)``: a policy that cannot act on
    a scenario's team (its observation or action size) is skipped there, with the reason
    in ``skipped`` and on stderr.
    """
    judged, skipped = {}, []
    for scn_name in scenarios:
        probe = FormationBatchEnv(load_scenario(scn_name), n_copies=1, autoreset=False)
        judged[scn_name] = []
        for spec in policies:
            try:
                judged[scn_name].append((spec, resolve_policy(spec, probe)))
            except PolicyMismatch as exc:
                label = str(spec) if isinstance(spec, (str, os.PathLike)) else type(spec).__name__
                skipped.append({"scenario": scn_name, "policy": label, "reason": str(exc)})
                print(f"note: skipping {label} on {scn_name}: {exc}", file=sys.stderr)
    return judged, skipped


def _judge_policies(st: _Settings, judged: dict, partial: PartialResults) -> list[EvaluationReport]:
    """One :class:`EvaluationReport` per (scenario, policy), scenarios in order.

    Here one after another, or as Ray tasks; each kept in ``partial`` as it finishes, and
    reused from there when it matches. Only the first scenario's reports carry a trace
    (its first episode, per step), and only when the figures that draw it are made: a
    large team's trace is large.
    """
    from tqdm import tqdm

    jobs = [(s, spec, pol) for s in st.scenarios for spec, pol in judged[s]]
    traced = [st.plots and s == st.scenarios[0] for s, _, _ in jobs]
    scn_fp = {s: scenario_fingerprint(s) for s in st.scenarios}
    keys = [
        partial.key(
            "report",
            spec,
            scenario=scn_fp[s],
            episodes=int(st.episodes),
            seed=int(st.seed),
            on_error=st.on_error,
            trace=tr,
        )  # fmt: skip
        for (s, spec, _), tr in zip(jobs, traced, strict=True)
    ]
    reports: list = [None] * len(jobs)
    for i, key in enumerate(keys):
        hit, value = partial.get(key)
        if hit:
            reports[i] = value
    todo = [i for i, r in enumerate(reports) if r is None]

    def finished(i, rep):
        reports[i] = rep
        partial.put(keys[i], rep)

    desc = "evaluate (ray)" if st.backend == "ray" else "evaluate"
    with tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=desc, unit="policy") as bar:
        if st.backend == "ray" and todo:
            # compile (and cache) the kernels once here, so that the Ray workers of this
            # machine load them instead of each compiling them at once
            evaluate("ppc", st.scenarios[0], 1, st.seed)
            args = [
                (jobs[i][1], jobs[i][0], st.episodes, st.seed, st.on_error, traced[i]) for i in todo
            ]
            _ray_map(_evaluate_spec, args, bar, on_done=lambda j, r: finished(todo[j], r))
        else:
            for i in todo:
                s, _, pol = jobs[i]
                rep = evaluate(pol, s, st.episodes, st.seed, trace=traced[i], on_error=st.on_error)
                finished(i, rep)
                bar.update(1)
    return reports


def _map_policies(st: _Settings, judged: list, partial: PartialResults) -> list[dict]:
    """The guarantee map's rows on the first scenario (none when it is switched off).

    Zero force leaves every envelope at once and is not mapped; in-memory policies cannot
    reach worker processes, so only policies given by name or path are.
    """
    from tqdm import tqdm

    mapped = [p for p, _ in judged if isinstance(p, (str, os.PathLike)) and p != "zero"]
    if st.map_episodes <= 0 or not st.periods or not st.scales:
        return []
    total = len(mapped) * len(st.periods) * len(st.scales)
    with tqdm(total=total, desc="guarantee map", unit="cell") as bar:
        map_seeds = range(10_000, 10_000 + st.map_episodes)
        return guarantee_map(
            mapped, st.scenarios[0], st.periods, st.scales, map_seeds, st.workers, bar,
            st.backend, partial=partial,
        )  # fmt: skip


def _summary_markdown(st: _Settings, summary: dict, reports, skipped, map_rows) -> str:
    """``summary.md``: a table per scenario, the skipped policies, the worst seeds, the map."""
    first, last = st.seed, st.seed + st.episodes - 1
    md = []
    for s in st.scenarios:
        md.append(f"## {s}: {st.episodes} seeded episodes per policy (seeds {first}-{last})")
        md.append("")
        md.append(markdown_table(summary[s]))
        md.append("")
        for sk in (k for k in skipped if k["scenario"] == s):
            md.append(f"* skipped {sk['policy']}: {sk['reason']}")
            md.append("")
    md.append("Worst episodes (smallest margin first), to draw one:")
    md.append("`ppc-marl render SCENARIO --policy SPEC --seed S`")
    md.append("")
    for rep in reports:
        md.append(f"* {rep.scenario} / {rep.policy}: seeds {rep.worst()}")
    md.append("")
    if map_rows:
        md.append(
            f"## Guarantee map ({st.scenarios[0]}, {st.map_episodes} episodes per cell): "
            "fraction of episodes that left an envelope"
        )
        md.append("")
        md.append(_map_markdown(map_rows))
    return "\n".join(md) + "\n"


def _write_figures(st: _Settings, summary: dict, reports, map_rows, judged_first: list) -> None:
    """The errors against the envelopes, the satisfaction bars, the map, the curves."""
    from ..viz.plotting import evaluation_figures, learning_curves_figure

    records = {(rep.scenario, rep.policy): rep.trace for rep in reports if rep.trace is not None}
    evaluation_figures(summary, records, map_rows, load_scenario(st.scenarios[0]), st.out)
    curves = _learning_curves(judged_first)
    if curves:
        learning_curves_figure(curves, Path(st.out) / "learning_curves.png")


def _learning_curves(judged: list) -> dict:
    """``{policy name: learning_curve.csv rows}`` of the judged model folders that have one."""
    from .curves import CURVE_FILE, read_curve

    out = {}
    for spec, pol in judged:
        if isinstance(spec, (str, os.PathLike)) and (Path(spec) / CURVE_FILE).is_file():
            out[pol.name] = read_curve(Path(spec) / CURVE_FILE)
    return out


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
