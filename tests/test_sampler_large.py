"""The formation sampler on large trees (issue 24): both stages, every max degree, the
draw valid by an independent check, and infeasible scenarios named by field."""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl
from ppc_marl.core import rng as R
from ppc_marl.core.sampling import grow_formation, sample_formation
from ppc_marl.scenario.feasibility import formation_failure_message, formation_infeasibility
from ppc_marl.scenario.model import InitialState
from ppc_marl.scenario.packing import pack_sampling, pack_topology


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _assert_valid(scn, f):
    """Every condition of a sampled formation, checked from the arrays alone."""
    n = scn.n_agents
    p, q, v, w = f[:, 0:3], f[:, 3:6], f[:, 6:9], f[:, 9:12]
    assert np.isfinite(f).all()
    t, h = scn.edges[:, 0], scn.edges[:, 1]
    lo, hi = scn.distance_range
    dist = np.linalg.norm(p[t] - p[h], axis=1)
    assert (dist >= lo).all() and (dist <= hi).all(), (dist.min(), dist.max())
    need = scn.radius[:, None] + scn.radius[None, :] + scn.clearance
    for a in range(0, n, 256):  # pairwise clearance, in blocks
        d = np.linalg.norm(p[a : a + 256, None, :] - p[None, :, :], axis=2)
        d[np.arange(len(d)), np.arange(a, a + len(d))] = np.inf
        assert (d >= need[a : a + 256]).all(), "two bodies closer than r_i + r_j + clearance"
    eq = _wrap(q[t] - q[h] - scn.q_des)
    assert np.abs(eq).max() <= scn.attitude_spread + 1e-12
    assert np.abs(q[:, 1]).max() <= scn.attitude_range + 1e-12
    assert np.abs(v).max() <= scn.speed_range and np.abs(w).max() <= scn.angular_speed_range
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-9)
    scn.check_initial_state(InitialState(p, q, v, w))


def _draw(kernel, scn, seed):
    spec, topo = pack_sampling(scn), pack_topology(scn)
    f = np.full((scn.n_agents, 12), np.nan)
    st = R.state_from(np.random.default_rng(seed))
    return kernel(st, spec, topo, f), f


@pytest.mark.parametrize("max_degree", [2, 3, 4])
def test_large_trees_of_every_max_degree_sample_valid_formations(max_degree):
    scn = ppc_marl.random_tree_scenario(1024, seed=24100 + max_degree, max_degree=max_degree)
    assert np.bincount(scn.edges.ravel()).max() == max_degree
    for seed in range(24110, 24114):
        ok, f = _draw(sample_formation, scn, seed)
        assert ok
        _assert_valid(scn, f)


@pytest.mark.parametrize("max_degree", [2, 3, 4])
def test_the_second_stage_alone_draws_valid_large_formations(max_degree):
    """``grow_formation`` (what runs after the whole-formation attempts failed)."""
    scn = ppc_marl.random_tree_scenario(1024, seed=24120 + max_degree, max_degree=max_degree)
    for seed in range(24130, 24133):
        ok, f = _draw(grow_formation, scn, seed)
        assert ok
        _assert_valid(scn, f)


def test_max_degree_one_is_the_two_agent_tree():
    """Degree 1 exists only for N = 2 (random trees ask max_degree >= 2)."""
    scn = ppc_marl.load_scenario("default", n_agents=2)
    assert np.bincount(scn.edges.ravel()).max() == 1
    for kernel in (sample_formation, grow_formation):
        ok, f = _draw(kernel, scn, 24140)
        assert ok
        _assert_valid(scn, f)


def test_both_stages_are_deterministic_per_seed():
    scn = ppc_marl.random_tree_scenario(300, seed=24150, max_degree=4)
    for kernel in (sample_formation, grow_formation):
        (ok1, f1), (ok2, f2) = _draw(kernel, scn, 24151), _draw(kernel, scn, 24151)
        assert ok1 and ok2
        np.testing.assert_array_equal(f1, f2)
        assert not np.array_equal(f1, _draw(kernel, scn, 24152)[1])


def test_the_seed_of_issue_24_now_draws_a_formation():
    """``random_tree_scenario(1024, seed=91003, max_degree=4)``, episode seed 91515 (copy 15
    of ``evaluate(..., seed=91500)``): every whole-formation attempt fails there."""
    scn = ppc_marl.random_tree_scenario(1024, seed=91003, max_degree=4)
    init = scn.sample_initial_state(np.random.default_rng(91515))
    _assert_valid(scn, np.concatenate([init.p, init.q, init.v, init.omega], axis=1))


def test_the_shipped_random_n1024():
    scn = ppc_marl.load_scenario("random_n1024")
    assert scn.n_agents == 1024 and len(scn.edges) == 1023
    assert np.bincount(scn.edges.ravel()).max() == 4
    venv = ppc_marl.environments.batch.FormationBatchEnv(scn, n_copies=2)
    venv.seed_copies([24160, 24161])
    obs = venv.reset()
    assert obs.shape[0] == 2 * 1024 and np.isfinite(obs).all()


@pytest.mark.parametrize(
    "override, field",
    [
        (dict(clearance=1.5), "clearance"),
        (dict(clearance=0.8, distance_range=[1.5, 1.7]), "clearance = 1.8 m"),
        (dict(q_des=[0.0, 1.4, 0.5]), "q_des pitch"),
    ],
)
def test_an_infeasible_scenario_names_its_field(override, field):
    with pytest.raises(ValueError, match=f"infeasible: .*{field}"):
        ppc_marl.load_scenario("default", **override)


def test_the_failure_message_names_the_copy_and_the_advice():
    scn = ppc_marl.load_scenario("default")
    assert formation_infeasibility(scn) is None
    msg = formation_failure_message(scn, 7)
    assert "for copy 7" in msg and "distance_range" in msg and "clearance" in msg
    # a crowded hub: four neighbours cannot be 4 m apart within 2.4 m of it
    star = ppc_marl.load_scenario("star_n5")
    crowded = type("S", (), {})()
    for k in ("n_agents", "edges", "q_des", "attitude_range", "attitude_spread", "name"):
        setattr(crowded, k, getattr(star, k))
    crowded.distance_range, crowded.clearance = (1.5, 2.4), 0.2
    crowded.radius = np.array([0.05, 1.9, 1.9, 1.9, 1.9])
    crowded.positions = None
    # edge: 0.05 + 1.9 + 0.2 < 2.4 m; pairs: 1.9 + 1.9 + 0.2 = 4 m > sqrt(8/3) * 2.4 m
    assert "agent_0 has 4 neighbours" in formation_infeasibility(crowded)
    crowded.radius = np.array([0.05, 1.8, 1.8, 1.8, 1.8])  # 3.8 m < 3.92 m: possible
    assert formation_infeasibility(crowded) is None


def test_bench_judges_a_large_tree_per_agent_step():
    # the bench's figure (N = 1024 against N = 10, in ppc-marl bench), here only that it
    # runs and counts agent-steps: a positive per-agent-step time
    from ppc_marl.bench import judge_per_agent_step

    assert 0.0 < judge_per_agent_step(12, 2, duration=0.1) < 1.0
