"""Scenario checks: validation at load time plus PPC closed-loop runs on sampled episodes.

``check_scenario`` is what ``ppc-marl check my.toml`` runs; the test suite runs it on
every file in ``envs/``.
"""

from __future__ import annotations

import numpy as np

from . import closed_loop as cl
from .scenario import Scenario, load_scenario
from .simulator import TeamSimulator

__all__ = ["check_scenario"]


def check_scenario(
    target: str | Scenario, episodes: int = 5, seed: int = 0, duration: float | None = None
) -> str:
    """Validate a scenario and run PPC on ``episodes`` seeded episodes of it.

    The controller runs as the scenario intends it: at every physics step for a
    continuous-time scenario (``control_period == dt`` or the paper's), else sampled at
    the control period. Raises ``ValueError`` naming the episode and the envelope when
    PPC leaves an envelope or the state diverges; returns a one-line summary otherwise.
    """
    scn = load_scenario(target) if not isinstance(target, Scenario) else target
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    method = "continuous" if scn.dt <= 1e-4 else "zoh"
    n_periods = scn.n_steps if duration is None else max(1, round(duration / scn.control_period))
    batch = episodes if scn.positions is None else 1
    sim = TeamSimulator(scn, batch)
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    sim.advance(n_periods, sim.draw_noise(rng, n_periods), "ppc", method)
    st = sim.stats
    for b in range(batch):
        if st[b, cl.STAT_DIVERGED]:
            raise ValueError(f"{scn.name}: episode {b}: the state diverged under PPC")
        for label, arr, what in (
            ("distance", sim.min_mp[b], "edge"),
            ("orientation", sim.min_mq[b], "edge"),
            ("velocity", sim.min_mv[b], "agent"),
        ):
            worst = int(np.argmin(arr))
            if arr[worst] <= 0:
                raise ValueError(
                    f"{scn.name}: episode {b}: PPC ({method}) left the {label} envelope of "
                    f"{what} {worst} (normalized margin {arr[worst]:.4g})"
                )
    return (
        f"N={scn.n_agents}, M={scn.n_edges}, {batch} episode(s), PPC ({method}) held every "
        f"envelope; smallest margins p {sim.min_mp.min():.3f}, q {sim.min_mq.min():.3f}, "
        f"v {sim.min_mv.min():.3f}"
    )
