"""Whole trajectories: simulators, rollouts, the solve_ivp reference and metrics.

The batched team simulator with a controller (:mod:`.simulator`), ``simulate`` and its
rollouts (:mod:`.simulate`), the solve_ivp reference (:mod:`.reference`) and their
metrics (:mod:`.metrics`).
"""
