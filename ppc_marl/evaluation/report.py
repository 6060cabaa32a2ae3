"""The judge's public face: one policy's :func:`evaluate`, reports and :func:`compare`.

:func:`evaluate` one policy, an :class:`EvaluationReport`, :func:`compare` several side by
side with PPC as the reference.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..environments.batch import FormationBatchEnv
from ..scenario import Scenario, load_scenario
from .episodes import run_episodes
from .policy_spec import resolve_policy

__all__ = ["EvaluationReport", "evaluate", "compare", "COLUMNS", "summarize", "markdown_table"]

#: Summary columns: (key, header, how episodes aggregate, meaning).
COLUMNS = (
    (
        "envelopes_held",
        "held",
        "fraction",
        "no envelope left, no collision, no lost link, no divergence or singularity, "
        "no policy failure",
    ),
    ("edge_steps_inside", "edge-steps in", "mean", "fraction of (edge, step) pairs inside"),
    ("collision", "collision", "fraction", "an edge at or below d_col"),
    ("connectivity_loss", "conn. loss", "fraction", "an edge at or beyond d_con"),
    ("diverged", "diverged", "fraction", "the state became non-finite or degenerate"),
    (
        "singular",
        "singular",
        "fraction",
        "ended at the Euler singularity (the run cannot be judged beyond it)",
    ),
    (
        "min_margin",
        "min margin",
        "min",
        "smallest normalized margin (1 at zero error, 0 on the bound)",
    ),
    (
        "settling_time",
        "settle [s]",
        "median",
        "time after which every edge stays in the rho_inf band",
    ),
    (
        "final_in_band",
        "final in band",
        "fraction",
        "the last step has every edge in the rho_inf band",
    ),
    (
        "final_distance_error",
        "final dist err [m]",
        "mean",
        "max over edges of | |p_l - p_m| - d_des | at the end",
    ),
    (
        "final_orientation_error",
        "final orient err [rad]",
        "mean",
        "max over edges of |e_q| at the end",
    ),
    ("integral_u2", "int |u|^2", "mean", "sum_i int |u_i|^2 dt [N^2 s, with N^2 m^2 s]"),
    (
        "saturation_fraction",
        "saturated",
        "mean",
        "fraction of agent-steps with an action outside [-1, 1]",
    ),
    ("return", "return", "mean", "sum over steps of the team-mean reward"),
    (
        "cost",
        "cost",
        "mean",
        "sum over steps of the team-mean safety cost (flags on an agent's edges)",
    ),
    ("cost_free", "cost-free", "fraction", "episodes with zero cost and no failure"),
    (
        "shield_activity",
        "shield acted",
        "mean",
        "fraction of agent-steps on which a shield's safe law acted (nan: no shield)",
    ),
)


def _mean(vals: np.ndarray) -> float:
    """The mean; nan (without numpy's warning) when every value is nan."""
    return float(np.nanmean(vals)) if not np.isnan(vals).all() else math.nan


_AGGREGATE = {
    "fraction": np.mean,
    "mean": _mean,
    "min": np.min,
    "median": np.median,
}


def summarize(rows: list[dict]) -> dict:
    """One policy's summary row from its episode rows (see :data:`COLUMNS`).

    Parameters
    ----------
    rows : list of dict
        One row per episode (:attr:`EvaluationReport.episodes`): every column's key,
        ``kind`` and ``policy_error``.

    Returns
    -------
    dict
        ``episodes`` (the count), ``kind`` (the first row's; ``""`` without rows), each
        column of :data:`COLUMNS` aggregated over the episodes as its third entry says
        (nan without rows), and ``policy_errors`` (the episodes the policy failed in).
    """
    out = {"episodes": len(rows), "kind": rows[0]["kind"] if rows else ""}
    for key, _, how, _ in COLUMNS:
        vals = np.array([r[key] for r in rows], dtype=float)
        out[key] = float(_AGGREGATE[how](vals)) if len(vals) else math.nan
    out["policy_errors"] = sum(r["policy_error"] is not None for r in rows)
    return out


def markdown_table(summaries: dict) -> str:
    """``{policy name: summary}`` as one markdown table (one row per policy).

    Parameters
    ----------
    summaries : dict
        ``{policy name: summary row}`` (:func:`summarize`'s), in the table's order.

    Returns
    -------
    str
        The table: a header of :data:`COLUMNS`' headers, then one row per policy (its
        name, its episodes and every column to 4 significant digits); no final newline.
    """
    head = "| policy | episodes | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, s in summaries.items():
        cells = [f"{s[c[0]]:.4g}" for c in COLUMNS]
        lines.append(f"| {name} | {s['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


@dataclass
class EvaluationReport:
    """What :func:`evaluate` found for one policy on one scenario's seeded episodes.

    Parameters
    ----------
    policy, kind, scenario : str
        The policy's name, its kind (:class:`~ppc_marl.evaluation.policy_spec.JudgedPolicy`'s:
        ``analytic``, ``batched``, ``dict``, ``sb3``, a trained run's ``algo``, or
        ``shielded <kind>``) and the scenario's name.
    seeds : list of int
        One episode per seed, in this order.
    summary : dict
        The summary row (:data:`COLUMNS`, plus ``episodes`` and ``policy_errors``).
    episodes : list of dict
        One row per episode: every column, ``seed``, ``steps`` and ``policy_error`` (the
        message, when the policy failed and ``on_error="fail"``).
    violations : list of dict
        Per episode, the first exit from each envelope and every edge's first collision
        and lost link: ``seed``, ``time`` [s], ``kind`` (``envelope``, ``collision``,
        ``connectivity_loss``), ``level`` (``p`` distance, ``q`` orientation; None
        otherwise), ``edge``, ``agents`` (tail, head), ``margin`` (the smallest normalized
        margin that edge reached at that level), ``distance`` [m] (collisions and lost
        links: the closest / farthest it got).
    options : dict
        The env options the episodes ran with (:func:`compare` reuses them).
    trace : dict or None
        With ``evaluate(..., trace=True)``: the first episode's errors and envelopes per
        control period (:data:`~ppc_marl.evaluation.episodes.TRACE_FIELDS`).
    replay : callable or None
        ``replay(seed)``: that seed's episode again, traced, as a one-episode report (how
        :meth:`save` draws the worst episode). Set by :func:`evaluate`; not pickled (a
        report from a worker process has none).
    """

    policy: str
    kind: str
    scenario: str
    seeds: list
    summary: dict
    episodes: list
    violations: list
    options: dict = field(default_factory=dict)
    trace: dict | None = field(default=None, repr=False)
    replay: Callable[[int], EvaluationReport] | None = field(
        default=None, repr=False, compare=False
    )

    def __getstate__(self) -> dict:
        # the replay closes over the live policy (a torch model, a lambda): not picklable
        return {k: v for k, v in self.__dict__.items() if k != "replay"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.replay = None

    def worst(self, k: int = 5) -> list[int]:
        """Seeds of the ``k`` episodes with the smallest margin (failures first).

        Parameters
        ----------
        k : int
            How many seeds.

        Returns
        -------
        list of int
            At most ``k`` seeds: the episodes that did not hold every envelope first,
            then by ``min_margin``, smallest first.
        """
        order = sorted(self.episodes, key=lambda r: (r["envelopes_held"], r["min_margin"]))
        return [r["seed"] for r in order[:k]]

    def violations_of(self, seed: int) -> list[dict]:
        """The violations of the episode with ``seed``, in time order.

        Parameters
        ----------
        seed : int
            One of :attr:`seeds`.

        Returns
        -------
        list of dict
            Its rows of :attr:`violations` (empty when it had none).
        """
        return [v for v in self.violations if v["seed"] == seed]

    def markdown(self) -> str:
        """The summary table, the worst seeds and the first violations, as markdown.

        Returns
        -------
        str
            A heading, the summary table (:func:`markdown_table`), the worst seeds
            (:meth:`worst`) and, when there are any, a table of the first 20 violations
            (with a count of the rest); it ends in a newline.
        """
        lines = [
            f"## {self.policy} on {self.scenario}: {len(self.seeds)} episodes "
            f"(seeds {self.seeds[0]}..{self.seeds[-1]})",
            "",
            markdown_table({self.policy: self.summary}),
            "",
            f"Worst episodes (smallest margin): seeds {self.worst()}",
        ]
        if self.violations:
            lines += [
                "",
                "| seed | time [s] | kind | level | edge | agents | margin | distance [m] |",
            ]
            lines.append("|---|---|---|---|---|---|---|---|")
            for v in self.violations[:20]:
                d = "" if v["distance"] is None else f"{v['distance']:.4g}"
                lines.append(
                    f"| {v['seed']} | {v['time']:.4f} | {v['kind']} | {v['level'] or ''} | "
                    f"{v['edge']} | {v['agents'][0]}-{v['agents'][1]} | {v['margin']:.4g} | {d} |"
                )
            if len(self.violations) > 20:
                lines.append(f"\n({len(self.violations) - 20} more in violations.csv)")
        return "\n".join(lines) + "\n"

    def worst_episode(self) -> EvaluationReport | None:
        """A report whose trace is the worst episode's (:meth:`worst`).

        Returns
        -------
        EvaluationReport or None
            This one when its trace is of that episode, else that episode run again with
            :attr:`replay`, else (no replay) this one if it has a trace at all (its first
            episode's), else None.
        """
        seed = self.worst(1)[0]
        if self.trace is not None and seed == self.seeds[0]:
            return self
        if self.replay is not None:
            return self.replay(seed)
        return self if self.trace is not None else None

    def save(self, out, figures: bool = True) -> list[Path]:
        """Write the report's tables and (``figures``) its figures under ``out``.

        The figures are those ``ppc-marl evaluate`` draws for one policy; returns the
        paths written.

        Parameters
        ----------
        out : str or Path
            The folder (created if missing).
        figures : bool
            Also write ``satisfaction_SCENARIO.png`` (the fraction of episodes in which
            every envelope held and that ended in the band) and ``episode_errors.png``
            (the worst episode's errors against their envelopes, its exits marked; see
            :meth:`worst_episode`). ``False``: the tables only.

        Returns
        -------
        list of Path
            ``episodes.csv``, ``violations.csv``, ``report.json``, ``report.md``, then the
            figures.

        Raises
        ------
        TypeError
            If ``figures`` is not a bool.
        """
        if not isinstance(figures, bool):
            raise TypeError(f"figures must be True or False, got {figures!r}")
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        made = [
            out / "episodes.csv",
            out / "violations.csv",
            out / "report.json",
            out / "report.md",
        ]
        _write_csv(made[0], self.episodes)
        _write_csv(made[1], self.violations, fields=list(_EVENT_FIELDS))
        made[2].write_text(json.dumps(self.to_dict(), indent=2, default=_json_default) + "\n")
        made[3].write_text(self.markdown())
        if figures:
            from ..viz.plotting import episode_errors_figure, satisfaction_figure

            made.append(
                satisfaction_figure(
                    {self.policy: self.summary},
                    self.scenario,
                    out / f"satisfaction_{self.scenario}.png",
                )
            )
            worst = self.worst_episode()
            if worst is not None:
                made.append(episode_errors_figure(worst, out / "episode_errors.png"))
        return made

    def to_dict(self) -> dict:
        """Everything but the trace, JSON-ready.

        Returns
        -------
        dict
            ``policy``, ``kind``, ``scenario``, ``seeds``, ``summary``, ``worst_seeds``
            (:meth:`worst`), ``episodes`` and ``violations`` (numpy scalars and arrays
            among the values: ``json.dumps`` them with a ``default`` that converts them,
            as :meth:`save` does).
        """
        return {
            "policy": self.policy,
            "kind": self.kind,
            "scenario": self.scenario,
            "seeds": self.seeds,
            "summary": self.summary,
            "worst_seeds": self.worst(),
            "episodes": self.episodes,
            "violations": self.violations,
        }

    def to_pandas(self) -> dict:
        """``{"summary", "episodes", "violations"}`` as pandas DataFrames (needs pandas).

        Returns
        -------
        dict of pandas.DataFrame
            ``summary`` (one row: ``policy`` and the summary), ``episodes`` (one row per
            episode) and ``violations`` (one row per violation, its columns
            ``seed, time, kind, level, edge, agents, margin, distance`` even when empty).

        Raises
        ------
        ImportError
            If pandas is not installed.
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError(
                "EvaluationReport.to_pandas needs pandas (pip install pandas)"
            ) from None
        return {
            "summary": pd.DataFrame([{"policy": self.policy, **self.summary}]),
            "episodes": pd.DataFrame(self.episodes),
            "violations": pd.DataFrame(self.violations, columns=list(_EVENT_FIELDS)),
        }


_EVENT_FIELDS = ("seed", "time", "kind", "level", "edge", "agents", "margin", "distance")


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x).__name__)


def _write_csv(path: Path, rows: list[dict], fields: list | None = None) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields or (list(rows[0]) if rows else ["seed"]))
        w.writeheader()
        for r in rows:
            w.writerow(
                {k: ("-".join(map(str, v)) if isinstance(v, tuple) else v) for k, v in r.items()}
            )


def evaluate(
    policy,
    scenario: str | Scenario = "default",
    episodes: int = 100,
    seed: int = 0,
    *,
    batched: bool | None = None,
    name: str | None = None,
    on_error: str = "raise",
    trace: bool = False,
    **env_options,
) -> EvaluationReport:
    """Judge ``policy`` against PPC's envelope guarantees on seeded episodes.

    Every policy sees the same episodes for the same ``(scenario, episodes, seed)``: one
    per seed ``seed, seed + 1, ...``, each as ``parallel_env(scenario).reset(seed=s)``
    would start it.

    Parameters
    ----------
    policy : str, path, callable or object
        A controller name (``"ppc"``, ``"gradient"``, ``"zero"``, ``"random"``); a callable
        on the observation dict returning an action dict; a callable on the batched rows
        ``(copies * N, obs_size) -> (copies * N, 6)`` with ``batched=True``; an object with
        SB3-style ``predict`` (an SB3 model among them) or with ``act(obs_dict)``; a path to
        an SB3 ``.zip`` or a run folder; ``"module:function"`` (see
        :mod:`ppc_marl.evaluation.policy_spec`).
    scenario : str or Scenario
    episodes : int
        Number of seeded episodes (>= 1).
    seed : int
        The first episode's seed.
    batched : bool, optional
        Declares a plain callable's form (default: dict form).
    name : str, optional
        The policy's name in the report.
    on_error : {"raise", "fail"}
        A policy raising, or returning NaN/inf, mid-episode: raise a ``PolicyError``
        naming the policy, the seed, the step and the agent (default), or score that
        episode as a failure and go on. A policy that cannot act on the scenario at all
        (sizes) is refused before the first step either way.
    trace : bool
        Keep the first episode's normalized errors (for figures).
    **env_options
        Options of :class:`~ppc_marl.environments.batch.FormationBatchEnv` (for example
        ``max_cycles``, ``terminate_on``); unknown ones raise.

    Returns
    -------
    EvaluationReport

    Raises
    ------
    PolicyError
        See ``on_error``.
    ValueError
        Bad ``episodes``, ``seed``, scenario or env option.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    scn = load_scenario(scenario) if not isinstance(scenario, Scenario) else scenario
    seeds = list(range(int(seed), int(seed) + int(episodes)))
    probe = FormationBatchEnv(scn, n_copies=1, autoreset=False, **env_options)
    judged = resolve_policy(policy, probe, batched=batched, name=name)
    return _judge(judged, scn, seeds, on_error, trace, env_options, probe)


def _judge(judged, scn: Scenario, seeds: list, on_error: str, trace: bool, env_options, probe):
    """:func:`evaluate` of a resolved policy (``probe``: a one-copy env of ``scn``)."""
    venv = (
        probe
        if judged.per_episode or len(seeds) == 1
        else FormationBatchEnv(scn, n_copies=len(seeds), autoreset=False, **env_options)
    )
    res = run_episodes(judged, venv, seeds, on_error=on_error, trace=trace)

    def replay(seed: int) -> EvaluationReport:
        return _judge(judged, scn, [int(seed)], on_error, True, env_options, probe)

    return EvaluationReport(
        policy=judged.name,
        kind=judged.kind,
        scenario=scn.name,
        seeds=seeds,
        summary=summarize(res.rows),
        episodes=res.rows,
        violations=res.violations,
        options={"scenario": scn, **env_options},
        trace=res.trace,
        replay=replay,
    )


def compare(reports, reference: str = "ppc") -> str:
    """The reports' summaries side by side, the ``reference`` controller's row first.

    When no report is the reference's, it is evaluated on the first report's scenario,
    seeds and env options. Every report must have the same scenario and seeds (else the
    rows would not be comparable: ``ValueError``). Returns a markdown table.

    Parameters
    ----------
    reports : iterable of EvaluationReport
        The reports, of one scenario and the same seeds.
    reference : str
        The reference controller's name; the report of the registered controller (kind
        ``"analytic"``) of that name is the reference row.

    Returns
    -------
    str
        :func:`markdown_table` of the summaries, the reference's row first (labelled
        ``"<name> (reference)"``), then the others in order.

    Raises
    ------
    ValueError
        If ``reports`` is empty, or two reports differ in scenario or seeds.
    """
    reports = list(reports)
    if not reports:
        raise ValueError("compare needs at least one report")
    first = reports[0]
    for r in reports[1:]:
        if r.scenario != first.scenario or r.seeds != first.seeds:
            raise ValueError(
                f"compare: {r.policy!r} ran {r.scenario} seeds {r.seeds[0]}..{r.seeds[-1]}, "
                f"{first.policy!r} {first.scenario} seeds {first.seeds[0]}..{first.seeds[-1]}"
            )
    ref = [r for r in reports if r.kind == "analytic" and r.policy == reference]
    if not ref:
        opts = dict(first.options)
        scn = opts.pop("scenario", first.scenario)
        ref = [evaluate(reference, scn, len(first.seeds), first.seeds[0], **opts)]
        reports = ref + reports
    ordered = ref[:1] + [r for r in reports if r is not ref[0]]
    rows = {}
    for r in ordered:
        label = f"{r.policy} (reference)" if r is ref[0] else r.policy
        rows[label] = r.summary
    return markdown_table(rows)
