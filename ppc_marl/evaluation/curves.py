"""Learning curves: a training run judged periodically, into ``learning_curve.csv``.

Written by the trainers of :mod:`ppc_marl.rl`, drawn by ``ppc-marl evaluate``.

Every ``curve_every`` agent-steps (and at the start and the end) the current policy is
judged by :func:`ppc_marl.evaluate` on ``curve_episodes`` seeded episodes of the
training scenario with the env's default options. The seeds start at
:data:`CURVE_SEED`, away from the evaluation's 0-99 and the guarantee map's 10 000+, so
a curve never selects on the episodes the final table reports. One row per point:

==================  ===================================================================
column              meaning
==================  ===================================================================
``agent_steps``     agent-steps trained so far (SB3's ``num_timesteps``)
``wall_s``          wall time since the run started [s] (judging excluded)
``held``            fraction of the episodes in which every envelope held
``cost``            mean cost per episode (team mean, summed over steps)
``cost_free``       fraction of episodes without any cost
``return``          mean return (team-mean reward, summed over steps)
``final_dist_err``  mean final distance error [m]
``extra``           the algorithm's own scalar, if any (PPO-Lagrangian: its multiplier)
==================  ===================================================================
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path

from .report import evaluate

__all__ = ["CURVE_SEED", "CURVE_FIELDS", "CURVE_FILE", "CurveWriter", "read_curve"]

CURVE_SEED = 100_000
CURVE_FIELDS = (
    "agent_steps",
    "wall_s",
    "held",
    "cost",
    "cost_free",
    "return",
    "final_dist_err",
    "extra",
)
CURVE_FILE = "learning_curve.csv"


class CurveWriter:
    """Judge a batched ``act(rows)`` and append one row to ``run_dir/learning_curve.csv``.

    Parameters
    ----------
    run_dir : str or Path
        The run's folder (made if missing); the curve is ``run_dir/learning_curve.csv``.
    scenario : str
        The training scenario (judged with the env's default options).
    episodes : int
        Seeded episodes per point (seeds ``CURVE_SEED ...``).
    append : bool
        Continue an existing file (a resumed run); its wall time goes on from the last row.
    """

    def __init__(self, run_dir, scenario: str, episodes: int = 20, append: bool = False):
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        self.path = Path(run_dir) / CURVE_FILE
        self.scenario = scenario
        self.episodes = int(episodes)
        self.judging = 0.0  # wall time spent judging, not training
        self.t0 = time.perf_counter()
        previous = read_curve(self.path) if append and self.path.is_file() else []
        self.offset = previous[-1]["wall_s"] if previous else 0.0
        if not previous:
            with self.path.open("w", newline="") as fh:
                csv.writer(fh).writerow(CURVE_FIELDS)

    def write(self, agent_steps: int, act: Callable, extra: float = float("nan")) -> dict:
        """Judge ``act`` now; return the row written.

        Parameters
        ----------
        agent_steps : int
            Agent-steps trained so far.
        act : callable or str
            What :func:`ppc_marl.evaluate` judges (``batched=True``): a batched
            ``act(rows) -> actions``, or a policy spec such as a run folder.
        extra : float
            The algorithm's own scalar (NaN: none).

        Returns
        -------
        dict
            The row, by :data:`CURVE_FIELDS` (the module docstring's table).
        """
        wall = self.offset + time.perf_counter() - self.t0 - self.judging
        t = time.perf_counter()
        rep = evaluate(act, self.scenario, self.episodes, CURVE_SEED, batched=True, name="curve")
        self.judging += time.perf_counter() - t
        s = rep.summary
        row = {
            "agent_steps": int(agent_steps),
            "wall_s": round(wall, 2),
            "held": s["envelopes_held"],
            "cost": s["cost"],
            "cost_free": s["cost_free"],
            "return": s["return"],
            "final_dist_err": s["final_distance_error"],
            "extra": extra,
        }
        with self.path.open("a", newline="") as fh:
            csv.writer(fh).writerow([row[k] for k in CURVE_FIELDS])
        return row


def read_curve(path) -> list[dict]:
    """The rows of a ``learning_curve.csv`` as dicts of floats.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    list of dict of str to float
        One dict per row, keyed by the header's columns.
    """
    with Path(path).open() as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
