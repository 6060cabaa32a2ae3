"""Policies on observations: PPC through the env against the simulator's own loop,
the gradient baseline against its state-based law, batching, locality, model-freeness.
"""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl
from ppc_marl.controllers.gradient import gradient_team, pack_gains
from ppc_marl.controllers.ppc import make_scratch
from ppc_marl.dynamics import unpack_state

LIMITS = np.array([100.0, 100.0, 100.0, 50.0, 50.0, 50.0])  # default's force/torque_max


def run_ppc_against_simulate(scn, seed, obs_dtype):
    """Largest deviation (p, q, v, omega) of PPC-through-the-env from simulate(zoh)."""
    roll = ppc_marl.simulate(scn, controller="ppc", seed=seed, method="zoh")
    env = ppc_marl.parallel_env(scn, obs_dtype=obs_dtype)
    policy = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=seed)
    worst = 0.0
    k = 0
    while True:
        p, q, v, w = unpack_state(env.sim.x[0])
        for got, want in ((p, roll.p[k]), (q, roll.q[k]), (v, roll.v[k]), (w, roll.omega[k])):
            worst = max(worst, float(np.abs(got - want).max()))
        if not env.agents:
            break
        acts = policy.act(obs)
        assert all(a.dtype == obs_dtype for a in acts.values())
        obs, _, term, trunc, _ = env.step(acts)
        assert not any(term.values())
        k += 1
    assert k == len(roll.t) - 1 == scn.n_steps  # every control period was compared
    return worst


def test_ppc_through_env_reproduces_simulate_zoh_float64():
    scn = ppc_marl.load_scenario("default")
    for seed in (0, 1):
        assert run_ppc_against_simulate(scn, seed, np.float64) < 1e-9


def test_ppc_through_env_float32_is_close_but_not_exact():
    scn = ppc_marl.load_scenario("default")
    worst = run_ppc_against_simulate(scn, 0, np.float32)
    # float32 observations round the inputs of PPC; over the 500 periods of seed 0 the
    # state drifts by about 2.5e-8 (m, rad, m/s) from the float64 loop
    assert 0 < worst < 1e-5


def run_ppc_episode(name, seed):
    env = ppc_marl.parallel_env(name)
    policy = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=seed)
    steps = 0
    while env.agents:
        obs, _, term, trunc, infos = env.step(policy.act(obs))
        steps += 1
        assert not any(term.values()), (name, seed, steps, infos["agent_0"]["termination_reason"])
        for a, info in infos.items():
            assert not info["envelope_violated"], (name, seed, steps, a)
            assert info["cost"] == 0.0, (name, seed, steps, a)
            assert np.all(info["margin_p"] > 0) and np.all(info["margin_q"] > 0)
            assert np.all(np.abs(info["xi_q"]) < 1)
    assert steps == env.max_cycles


@pytest.mark.parametrize(
    "name, seed",
    [("default", s) for s in range(5)] + [("chain_n8", s) for s in (0, 1)]
    + [("star_n5", s) for s in (0, 1)],
)  # fmt: skip
def test_ppc_policy_keeps_every_envelope(name, seed):
    run_ppc_episode(name, seed)


def test_predict_batched_rows_and_joint_vector():
    env = ppc_marl.parallel_env("star_n5")
    n = env.scenario.n_agents
    by_dict = ppc_marl.PPCPolicy(env)
    by_rows = ppc_marl.PPCPolicy(env)
    by_joint = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=3)
    for _ in range(6):
        acts = by_dict.act(obs)
        stacked = np.stack([obs[a] for a in env.possible_agents])
        want = np.stack([acts[a] for a in env.possible_agents])
        # R = 3 N rows, row r is agent r % N (three copies of the team)
        rows, state = by_rows.predict(np.concatenate([stacked] * 3))
        assert state is None
        assert rows.shape == (3 * n, 6) and rows.dtype == np.float32
        for c in range(3):
            np.testing.assert_array_equal(rows[c * n : (c + 1) * n], want)
        joint, _ = by_joint.predict(stacked.reshape(-1))
        assert joint.shape == (n * 6,)
        np.testing.assert_array_equal(joint, want.reshape(-1))
        obs, *_ = env.step(acts)


def test_policy_resets_rho_v0_at_time_zero():
    env = ppc_marl.parallel_env("default")
    used = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(used.act(obs))
    obs, _ = env.reset(seed=1)  # a new episode, time == 0 again
    fresh = ppc_marl.PPCPolicy(env)
    for _ in range(10):
        a_used, a_fresh = used.act(obs), fresh.act(obs)
        for a in obs:
            np.testing.assert_array_equal(a_used[a], a_fresh[a])
        obs, *_ = env.step(a_fresh)


def test_rho_v0_matters():
    # a policy that never saw the episode's first observation uses another rho_v(0): the
    # check above can fail
    env = ppc_marl.parallel_env("default")
    seen = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(seen.act(obs))
    late = ppc_marl.PPCPolicy(env)
    a1, a2 = seen.act(obs), late.act(obs)
    assert any(not np.array_equal(a1[a], a2[a]) for a in obs)


def test_gradient_policy_equals_gradient_law_on_the_state():
    env = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    scn = env.scenario
    policy = ppc_marl.GradientPolicy(env)
    g = scn.graph
    edges = np.ascontiguousarray(g.edges, dtype=np.int64)
    ptr, nbr, edg, sgn = g.csr
    edge_f = ppc_marl.controllers.ppc.pack_edges(scn)
    gains = pack_gains(scn)
    scratch = make_scratch(scn.n_agents, scn.n_edges, g.max_degree)
    obs, _ = env.reset(seed=2)
    for _ in range(30):
        u = np.zeros((scn.n_agents, 6))
        gradient_team(env.sim.x[0], edges, edge_f, ptr, nbr, edg, sgn, gains, scratch, u)
        want = np.clip(u / LIMITS, -1, 1)
        acts = policy.act(obs)
        got = np.stack([acts[a] for a in env.possible_agents])
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
        obs, *_ = env.step(acts)


def test_gradient_policy_through_env_matches_simulate_zoh():
    scn = ppc_marl.load_scenario("default")
    roll = ppc_marl.simulate(scn, controller="gradient", seed=4, method="zoh", duration=2.0)
    env = ppc_marl.parallel_env(scn, obs_dtype=np.float64)
    policy = ppc_marl.GradientPolicy(env)
    obs, _ = env.reset(seed=4)
    for k in range(1, len(roll.t)):
        obs, *_ = env.step(policy.act(obs))
        p, q, v, _ = unpack_state(env.sim.x[0])
        np.testing.assert_allclose(p, roll.p[k], atol=1e-9)
        np.testing.assert_allclose(v, roll.v[k], atol=1e-9)


def test_zero_policy():
    env = ppc_marl.parallel_env("default")
    obs, _ = env.reset(seed=0)
    acts = ppc_marl.ZeroPolicy(env).act(obs)
    assert set(acts) == set(obs)
    for a in acts.values():
        assert a.shape == (6,) and np.all(a == 0)
    rows, _ = ppc_marl.ZeroPolicy(env).predict(np.zeros((8, env.layout.size), np.float32))
    assert rows.shape == (8, 6) and np.all(rows == 0)


def test_ppc_policy_never_reads_masses():
    light = ppc_marl.parallel_env("default")
    heavy = ppc_marl.parallel_env("default", mass=[7.0, 9.0], inertia=[3.0, 4.0])
    assert heavy.scenario.mass[0] > light.scenario.mass[1]
    pl, ph = ppc_marl.PPCPolicy(light), ppc_marl.PPCPolicy(heavy)
    obs, _ = light.reset(seed=5)
    for _ in range(8):
        al, ah = pl.act(obs), ph.act(obs)
        for a in obs:
            np.testing.assert_array_equal(al[a], ah[a])
            assert np.any(al[a] != 0)
        obs, *_ = light.step(al)


def test_gradient_policy_uses_only_the_nominal_mass():
    # the baseline's one model constant is its gravity feed-forward m_hat g with m_hat the
    # middle of the scenario's mass range (controllers/gradient.py); the team's sampled
    # masses and inertias never enter: only f_z moves, by (m_hat' - m_hat) g / force_max
    light = ppc_marl.parallel_env("default", obs_dtype=np.float64)  # mass range [1, 2]
    heavy = ppc_marl.parallel_env("default", mass=[2.0, 3.0], inertia=[3.0, 4.0])
    pl, ph = ppc_marl.GradientPolicy(light), ppc_marl.GradientPolicy(heavy)
    obs, _ = light.reset(seed=5)
    for _ in range(8):
        al, ah = pl.act(obs), ph.act(obs)
        for a in obs:
            if abs(ah[a][2]) < 1:  # not saturated
                assert ah[a][2] - al[a][2] == pytest.approx((2.5 - 1.5) * 9.81 / 100, rel=1e-9)
            np.testing.assert_array_equal(np.delete(al[a], 2), np.delete(ah[a], 2))
        obs, *_ = light.step(al)


def test_gradient_gains_are_design_constants():
    # (the gradient baseline's nominal mass is the middle of the scenario's range, a
    # design constant; the team's sampled masses never enter)
    env = ppc_marl.parallel_env("default")
    with pytest.raises(TypeError, match="k_x"):
        ppc_marl.GradientPolicy(env, k_x=1.0)


def test_ppc_action_is_local():
    # chain 0-1-2-3: agent_3 is no neighbour of agent_0 or agent_1
    env1 = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    env2 = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    o1, _ = env1.reset(seed=7)
    st = env1.sim.initial_states[0]
    v = st.v.copy()
    w = st.omega.copy()
    v[3] += [0.3, -0.2, 0.1]
    w[3] += [0.2, 0.2, -0.3]
    o2, _ = env2.reset(seed=7, options={"initial_state": {"v": v, "omega": w}})
    p1, p2 = ppc_marl.PPCPolicy(env1), ppc_marl.PPCPolicy(env2)
    a1, a2 = p1.act(o1), p2.act(o2)
    for a in ("agent_0", "agent_1", "agent_2"):
        np.testing.assert_array_equal(o1[a], o2[a])
    for a in ("agent_0", "agent_1"):
        np.testing.assert_array_equal(a1[a], a2[a])
    assert not np.array_equal(a1["agent_3"], a2["agent_3"])  # the perturbation is felt
    # one period later agent_2 has reacted to agent_3, agent_1 not yet to agent_2:
    # information travels one edge per period
    o1, *_ = env1.step(a1)
    o2, *_ = env2.step(a2)
    a1, a2 = p1.act(o1), p2.act(o2)
    for a in ("agent_0", "agent_1"):
        np.testing.assert_array_equal(o1[a], o2[a])
        np.testing.assert_array_equal(a1[a], a2[a])
    assert not np.array_equal(o1["agent_2"], o2["agent_2"])


def test_policy_needs_a_ppc_marl_env():
    with pytest.raises(TypeError, match="ppc_marl"):
        ppc_marl.PPCPolicy(object())
