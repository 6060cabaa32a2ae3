"""Judging any policy against PPC's envelope guarantees.

:func:`evaluate` one policy into an :class:`EvaluationReport`; :func:`compare` reports
with PPC as the reference; :func:`run_evaluation` is ``ppc-marl evaluate``.
"""

from .judge import METRICS, guarantee_map, run_evaluation
from .policy_spec import JudgedPolicy, PolicyError, resolve_policy
from .report import COLUMNS, EvaluationReport, compare, evaluate

__all__ = [
    "COLUMNS",
    "EvaluationReport",
    "JudgedPolicy",
    "METRICS",
    "PolicyError",
    "compare",
    "evaluate",
    "guarantee_map",
    "resolve_policy",
    "run_evaluation",
]
