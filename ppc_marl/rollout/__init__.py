"""Whole trajectories: the batched team simulator with a controller (:mod:`.simulator`),
``simulate`` and its rollouts (:mod:`.simulate`), the solve_ivp reference (:mod:`.reference`)
and their metrics (:mod:`.metrics`)."""
