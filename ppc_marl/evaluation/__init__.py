"""Judging policies against PPC's envelope guarantees: ``ppc-marl evaluate``."""

from .judge import METRICS, evaluate_policy, guarantee_map, load_policy, run_evaluation

__all__ = ["METRICS", "evaluate_policy", "guarantee_map", "load_policy", "run_evaluation"]
