"""``method="continuous"`` against the true solution (issue 16, item 4).

The truth is scipy's DOP853 at rtol = atol = 1e-10 on the same closed loop
(``method="solve_ivp"``); the compiled adaptive Dormand-Prince 5(4) runs at its default
tolerances. Required agreement, over every recorded sample of the run:

* position: at most 1e-6 m, measured per sample and agent as the Euclidean distance
  ``|p_a - p_b|`` between the two rollouts' positions;
* force: at most 1e-4 relative, per agent, separately for the force ``f`` (u[..., :3], N)
  and the torque ``tau`` (u[..., 3:], N m): the largest error over the run relative to
  the largest value over the run, ``max_t |f_a - f_b| / max(max_t |f_b|, 1 N)``
  (Euclidean norms, ``b`` the truth; the same for ``tau`` with 1 N m), the usual
  relative error of a signal in the sup norm.

  Not per instant: relative to the force an agent applies at each instant, the truth
  itself is not that accurate. In the settled phase the hub of ``paper_n4`` applies 2-7 N
  through gains that grow like 1/rho^2, and there DOP853 at 1e-10 differs from DOP853 at
  1e-12 by up to 3.1e-4 per instant (seeds 1369846645 and 1771992834, measured), while
  the compiled method at its defaults stays within 1.1e-5 of the 1e-12 solution on the
  four hardest seeds;
* the two rollouts share the same time grid, and ``envelopes_held`` agrees.

Cases: the whole 10 s of ``paper_n4`` for 20 seeds, 2 s of ``default`` for 4 seeds, and
2 s of 4 random trees of 20 agents (tree seed, rollout seed). Every seed below was drawn
at random, once, with ``numpy.random.default_rng(20240616).integers(10_000, 2**31 - 1,
size=32)`` (in that order: 20 for paper_n4, 4 for default, then 4 pairs for the trees)
and is used nowhere else in the suite. One paper_n4 pair costs about 10 s (the truth
about 9 s of it), so those 20 cases are marked ``slow``.
"""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl

POSITION_TOL = 1e-6  # m
FORCE_RTOL = 1e-4  # relative to the run's largest force (torque), floor 1 N (1 N m)
FORCE_FLOOR = 1.0
TRUTH = dict(method="solve_ivp", ivp_method="DOP853", rtol=1e-10, atol=1e-10)

# drawn at random (see the module docstring); used nowhere else in tests/
PAPER_SEEDS = (
    1334441345,
    2089886499,
    685211226,
    805197680,
    737616037,
    1845481355,
    66344192,
    1369846645,
    1224626421,
    778781322,
    1774523402,
    282319518,
    866426932,
    1287209050,
    1822134870,
    1514304998,
    293501195,
    442772000,
    1991338315,
    1771992834,
)
DEFAULT_SEEDS = (1571825614, 72418757, 1618982903, 609148246)
TREE_CASES = (  # (tree seed, rollout seed)
    (371072828, 1535452170),
    (1498129212, 695903761),
    (337557964, 99388148),
    (1258244485, 196420104),
)


def rollout_pair(scenario, seed: int, duration: float):
    """The compiled continuous rollout and the DOP853 truth of one case."""
    fast = ppc_marl.simulate(
        scenario, controller="ppc", seed=seed, duration=duration, method="continuous"
    )
    truth = ppc_marl.simulate(scenario, controller="ppc", seed=seed, duration=duration, **TRUTH)
    return fast, truth


def position_error(a, b) -> np.ndarray:
    """``|p_a - p_b|`` [m] per sample and agent, (R, N)."""
    return np.linalg.norm(a.p - b.p, axis=-1)


def force_error(a, b) -> np.ndarray:
    """Force and torque error per sample and agent relative to the agent's largest force
    (torque) over the run, (R, N) (module docstring)."""
    out = np.zeros(a.u.shape[:2])
    for part in (slice(0, 3), slice(3, 6)):
        ua, ub = a.u[..., part], b.u[..., part]
        scale = np.maximum(np.linalg.norm(ub, axis=-1).max(axis=0), FORCE_FLOOR)  # (N,)
        np.maximum(out, np.linalg.norm(ua - ub, axis=-1) / scale, out=out)
    return out


def _where(err: np.ndarray, t: np.ndarray, tol: float) -> str:
    k, i = np.unravel_index(int(np.argmax(err)), err.shape)
    over = np.flatnonzero(err.max(axis=1) > tol)
    first = f", first above {tol:g} at t = {t[over[0]]:.4f} s" if len(over) else ""
    return f"max {err.max():.3e} at t = {t[k]:.4f} s, agent {i}{first}"


def assert_agrees(fast, truth) -> None:
    """The agreement of issue 16 item 4 between a rollout and its truth."""
    assert fast.t.shape == truth.t.shape, (
        f"time grids differ: {fast.t.shape[0]} vs {truth.t.shape[0]} samples "
        f"(ends {fast.t[-1]} vs {truth.t[-1]} s)"
    )
    np.testing.assert_allclose(fast.t, truth.t, rtol=0, atol=1e-12)
    assert fast.metrics["envelopes_held"] == truth.metrics["envelopes_held"]
    assert np.all(np.isfinite(fast.p)) and np.all(np.isfinite(fast.u))
    dp = position_error(fast, truth)
    du = force_error(fast, truth)
    assert float(dp.max()) <= POSITION_TOL, "position: " + _where(dp, truth.t, POSITION_TOL)
    assert float(du.max()) <= FORCE_RTOL, "force: " + _where(du, truth.t, FORCE_RTOL)


def test_seeds_are_distinct():
    seeds = [*PAPER_SEEDS, *DEFAULT_SEEDS, *(s for case in TREE_CASES for s in case)]
    assert len(seeds) == len(set(seeds)) == 32
    assert len(PAPER_SEEDS) == 20


@pytest.mark.slow
@pytest.mark.parametrize("seed", PAPER_SEEDS)
def test_paper_n4_whole_run_agrees_with_dop853(seed):
    fast, truth = rollout_pair("paper_n4", seed, 10.0)
    assert truth.t[-1] == pytest.approx(10.0)
    assert_agrees(fast, truth)


@pytest.mark.parametrize("seed", DEFAULT_SEEDS)
def test_default_agrees_with_dop853(seed):
    fast, truth = rollout_pair("default", seed, 2.0)
    assert truth.t[-1] == pytest.approx(2.0)
    assert_agrees(fast, truth)


@pytest.mark.parametrize(("tree_seed", "seed"), TREE_CASES)
def test_random_tree_n20_agrees_with_dop853(tree_seed, seed):
    scn = ppc_marl.random_tree_scenario(n_agents=20, seed=tree_seed)
    assert scn.n_agents == 20 and scn.n_edges == 19
    fast, truth = rollout_pair(scn, seed, 2.0)
    assert truth.t[-1] == pytest.approx(2.0)
    assert_agrees(fast, truth)
