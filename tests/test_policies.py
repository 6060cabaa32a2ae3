"""Policies on observations: every registered controller's policy against its state-based
team law (``team_eval``) on the same state, PPC through the env against the simulator's
own loop, batching, memory, locality, model-freeness, random actions.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import ppc_marl
from ppc_marl.controllers import CONTROLLERS, controller
from ppc_marl.controllers import gradient as grad_mod
from ppc_marl.core.dynamics import unpack_state
from ppc_marl.core.records import INIT
from ppc_marl.policies import policy_for
from ppc_marl.scenario.packing import pack_setup
from ppc_marl.sim.closed_loop import team_eval
from ppc_marl.sim.work import new_work
from ppc_marl.task.termination import reason_name

LIMITS = np.array([100.0, 100.0, 100.0, 50.0, 50.0, 50.0])  # default's force/torque_max


# ---------------------------------------------------------------------- the state-based law
class TeamLaw:
    """A registered controller's team law on an env's true state (``team_eval``), with
    its memory set at the episode's first state, as the compiled closed loop does."""

    def __init__(self, env, name: str, **options):
        scn = env.scenario
        self.env = env
        self.n = scn.n_agents
        self.ctrl = controller(name)
        self.params = self.ctrl.pack(scn, **options)
        self.setup = pack_setup(scn)
        self.w = new_work(scn.n_agents, scn.n_edges, max(scn.graph.max_degree, 1))
        self.mem = np.full((self.n, self.ctrl.mem_width), np.nan)

    def state(self):
        eng = self.env.engine
        return np.ascontiguousarray(eng.state.x[0]), float(eng.t[0])

    def start(self) -> None:
        """Memory at the episode's first state (call right after ``env.reset``)."""
        x, t = self.state()
        assert t == 0.0
        team_eval(0, x, t, self.params, self.mem, self.setup, self.w, np.zeros((self.n, 6)))

    def raw(self) -> np.ndarray:
        """Unsaturated generalized forces (N, 6) [N, N m] at the env's current state."""
        x, t = self.state()
        out = np.full((self.n, 6), np.nan)
        team_eval(1, x, t, self.params, self.mem, self.setup, self.w, out)
        return out

    def actions(self) -> np.ndarray:
        """Normalized actions (N, 6), as ``controllers.base.to_action`` scales them."""
        scale = np.asarray(self.env.action_scale, dtype=float)
        u = self.raw()
        return np.where(np.isinf(scale), u, np.clip(u / scale, -1.0, 1.0))


def stack(env, acts: dict) -> np.ndarray:
    return np.stack([acts[a] for a in env.possible_agents])


# ---------------------------------------------------------------------- every controller
@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_observation_policy_equals_team_law(name):
    """``policy_for(name, env)`` on observations = the team law on the true state, on 3
    seeded episodes of the default scenario, at their first state and later."""
    env = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    policy = policy_for(name, env)
    law = TeamLaw(env, name)
    moved = 0.0
    for seed in (0, 1, 2):
        obs, _ = env.reset(seed=seed)
        law.start()
        noise = ppc_marl.RandomPolicy(env, seed=100 + seed)
        for k in range(6):
            acts = policy.act(obs)
            assert all(a.dtype == np.float64 and a.shape == (6,) for a in acts.values())
            np.testing.assert_allclose(stack(env, acts), law.actions(), rtol=0, atol=1e-12)
            moved = max(moved, float(np.abs(law.raw()).max()))
            # random actions carry the team to states away from the law's own trajectory
            obs, *_ = env.step(noise.act(obs) if k % 2 else acts)
            assert env.agents, (name, seed, k)
    if name != "zero":
        assert moved > 1.0  # a non-trivial comparison


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_predict_batched_rows_and_joint_vector(name):
    env = ppc_marl.parallel_env("star_n5")
    n = env.scenario.n_agents
    by_dict = policy_for(name, env)
    by_rows = policy_for(name, env)
    by_joint = policy_for(name, env)
    obs, _ = env.reset(seed=3)
    for _ in range(6):
        acts = by_dict.act(obs)
        stacked = np.stack([obs[a] for a in env.possible_agents])
        want = stack(env, acts)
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


def test_subset_of_agents_uses_their_own_rows():
    # act() on some agents only: each agent's action is its own (index by name)
    env = ppc_marl.parallel_env("default")
    obs, _ = env.reset(seed=4)
    full = ppc_marl.GradientPolicy(env).act(obs)
    part = ppc_marl.GradientPolicy(env).act({a: obs[a] for a in ("agent_3", "agent_1")})
    assert list(part) == ["agent_3", "agent_1"]
    for a in part:
        np.testing.assert_array_equal(part[a], full[a])
    assert ppc_marl.PPCPolicy(env).act({}) == {}


# ---------------------------------------------------------------------- PPC and simulate
def run_ppc_against_simulate(scn, seed, obs_dtype):
    """Largest deviation (p, q, v, omega) of PPC-through-the-env from simulate(zoh)."""
    roll = ppc_marl.simulate(scn, controller="ppc", seed=seed, method="zoh")
    env = ppc_marl.parallel_env(scn, obs_dtype=obs_dtype)
    policy = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=seed)
    worst = 0.0
    k = 0
    while True:
        p, q, v, w = unpack_state(env.engine.state.x[0])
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
        assert not any(term.values()), (
            name,
            seed,
            steps,
            reason_name(infos["agent_0"]["termination_code"]),
        )
        for a, info in infos.items():
            assert not info["envelope_violated"], (name, seed, steps, a)
            assert info["cost"] == 0.0, (name, seed, steps, a)
            assert np.all(info["margin_p"] > 0) and np.all(info["margin_q"] > 0)
            assert np.all(np.abs(info["xi_q"]) < 1)
    assert steps == env.max_cycles
    assert policy.held_at_bound == 0


@pytest.mark.parametrize(
    "name, seed",
    [("default", s) for s in range(5)]
    + [("chain_n8", s) for s in (0, 1)]
    + [("star_n5", s) for s in (0, 1)],
)
def test_ppc_policy_keeps_every_envelope(name, seed):
    run_ppc_episode(name, seed)


# ---------------------------------------------------------------------- PPC's memory
def test_ppc_memory_is_per_row():
    # one policy on the rows of three episodes (each with its own first observation)
    # acts as three policies, one per episode, and as the team law of each
    envs = [ppc_marl.parallel_env("default", obs_dtype=np.float64) for _ in range(3)]
    shared = ppc_marl.PPCPolicy(envs[0])
    own = [ppc_marl.PPCPolicy(e) for e in envs]
    laws = [TeamLaw(e, "ppc") for e in envs]
    obs = []
    for seed, (e, law) in enumerate(zip(envs, laws, strict=True)):
        obs.append(e.reset(seed=seed)[0])
        law.start()
    assert not np.allclose(laws[0].mem, laws[1].mem)
    n = envs[0].scenario.n_agents
    for _ in range(10):
        rows = np.concatenate([stack(e, o) for e, o in zip(envs, obs, strict=True)])
        got, _ = shared.predict(rows)
        for c, (e, o) in enumerate(zip(envs, obs, strict=True)):
            want = stack(e, own[c].act(o))
            np.testing.assert_array_equal(got[c * n : (c + 1) * n], want)
            np.testing.assert_allclose(want, laws[c].actions(), rtol=0, atol=1e-12)
        obs = [e.step(p.act(o))[0] for e, p, o in zip(envs, own, obs, strict=True)]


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


RESET_CHECK = """
import numpy as np, ppc_marl
env = ppc_marl.parallel_env("default")
seen = ppc_marl.PPCPolicy(env)
obs, _ = env.reset(seed=0)
for _ in range(3):
    obs, *_ = env.step(seen.act(obs))
late = ppc_marl.PPCPolicy(env)
a2 = late.act(obs)
seen.reset()
assert seen.held_at_bound == 0
a3 = seen.act(obs)
print(max(float(np.abs(a3[a] - a2[a]).max()) for a in obs))
"""


def test_policy_reset_forgets_the_memory():
    # ``reset()`` forgets rho_v(0): the next observation (here t > 0) sets it again, as
    # for a policy that never saw the episode. Run in a child process: a memory array
    # that is too small is read and written out of bounds by the compiled rows loop.
    done = subprocess.run(
        [sys.executable, "-c", RESET_CHECK], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    worst = float(done.stdout.split()[-1])
    assert worst == 0.0, f"after reset() the actions differ from a fresh policy's by {worst}"


# ---------------------------------------------------------------------- gradient baseline
def test_gradient_policy_equals_gradient_law_on_the_state():
    env = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    policy = ppc_marl.GradientPolicy(env)
    law = TeamLaw(env, "gradient")
    obs, _ = env.reset(seed=2)
    law.start()
    for _ in range(30):
        want = np.clip(law.raw() / LIMITS, -1, 1)
        acts = policy.act(obs)
        np.testing.assert_allclose(stack(env, acts), want, rtol=0, atol=1e-12)
        obs, *_ = env.step(acts)


def test_gradient_policy_through_env_matches_simulate_zoh():
    scn = ppc_marl.load_scenario("default")
    roll = ppc_marl.simulate(scn, controller="gradient", seed=4, method="zoh", duration=2.0)
    env = ppc_marl.parallel_env(scn, obs_dtype=np.float64)
    policy = ppc_marl.GradientPolicy(env)
    obs, _ = env.reset(seed=4)
    for k in range(1, len(roll.t)):
        obs, *_ = env.step(policy.act(obs))
        p, q, v, _ = unpack_state(env.engine.state.x[0])
        np.testing.assert_allclose(p, roll.p[k], atol=1e-9)
        np.testing.assert_allclose(v, roll.v[k], atol=1e-9)


def test_gradient_gains_are_design_constants():
    # (the gradient baseline's nominal mass is the middle of the scenario's range, a
    # design constant; the team's sampled masses never enter)
    env = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    with pytest.raises(TypeError, match="k_x"):
        ppc_marl.GradientPolicy(env, k_x=1.0)
    with pytest.raises(ValueError, match="k_v"):
        ppc_marl.GradientPolicy(env, k_v=-1.0)
    with pytest.raises(TypeError):
        policy_for("ppc", env, k_p=1.0)  # PPC takes no gains
    gains = {"k_p": 3.0, "k_w": 0.5}
    tuned = ppc_marl.GradientPolicy(env, **gains)
    assert tuned.params == grad_mod.pack(env.scenario, **gains)
    assert policy_for("gradient", env, **gains).params == tuned.params
    law = TeamLaw(env, "gradient", **gains)
    default = ppc_marl.GradientPolicy(env)
    obs, _ = env.reset(seed=6)
    law.start()
    differs = False
    for _ in range(5):
        acts = tuned.act(obs)
        np.testing.assert_allclose(stack(env, acts), law.actions(), rtol=0, atol=1e-12)
        differs |= not np.array_equal(stack(env, acts), stack(env, default.act(obs)))
        obs, *_ = env.step(acts)
    assert differs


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


# ---------------------------------------------------------------------- zero and random
def test_zero_policy():
    env = ppc_marl.parallel_env("default")
    obs, _ = env.reset(seed=0)
    acts = ppc_marl.ZeroPolicy(env).act(obs)
    assert set(acts) == set(obs)
    for a in acts.values():
        assert a.shape == (6,) and np.all(a == 0)
    rows, _ = ppc_marl.ZeroPolicy(env).predict(np.zeros((8, env.layout.size), np.float32))
    assert rows.shape == (8, 6) and np.all(rows == 0)


def test_random_policy_is_seeded():
    env = ppc_marl.parallel_env("default")
    obs, _ = env.reset(seed=0)
    a, b = ppc_marl.RandomPolicy(env, seed=3), ppc_marl.RandomPolicy(env, seed=3)
    c = policy_for("random", env, seed=3)
    other = ppc_marl.RandomPolicy(env, seed=4)
    differs = False
    for _ in range(3):
        xa, xb, xc, xo = a.act(obs), b.act(obs), c.act(obs), other.act(obs)
        assert set(xa) == set(obs)
        for k in obs:
            assert xa[k].shape == (6,) and xa[k].dtype == np.float32
            assert np.all(np.abs(xa[k]) <= 1.0)
            np.testing.assert_array_equal(xa[k], xb[k])
            np.testing.assert_array_equal(xa[k], xc[k])
        # a generator, not a function of the observation: successive calls differ
        differs |= any(not np.array_equal(xa[k], xo[k]) for k in obs)
        assert not np.array_equal(stack(env, xa), stack(env, a.act(obs)))
        b.act(obs)
        c.act(obs)
        other.act(obs)
        obs, *_ = env.step(xa)
    assert differs
    rows, state = ppc_marl.RandomPolicy(env, seed=1).predict(np.zeros((8, env.layout.size)))
    assert state is None and rows.shape == (8, 6) and rows.dtype == np.float64
    again, _ = ppc_marl.RandomPolicy(env, seed=1).predict(np.ones((8, env.layout.size)))
    np.testing.assert_array_equal(rows, again)
    assert np.all(np.abs(rows) <= 1.0) and np.unique(rows).size == rows.size


# ---------------------------------------------------------------------- model-freeness
def test_ppc_policy_never_reads_masses():
    light = ppc_marl.parallel_env("default")
    heavy = ppc_marl.parallel_env("default", mass=[7.0, 9.0], inertia=[3.0, 4.0])
    assert heavy.scenario.mass[0] > light.scenario.mass[1]
    pl, ph = ppc_marl.PPCPolicy(light), ppc_marl.PPCPolicy(heavy)
    for a_, b_ in zip(pl.params, ph.params, strict=True):
        np.testing.assert_array_equal(a_, b_)
    obs, _ = light.reset(seed=5)
    for _ in range(8):
        al, ah = pl.act(obs), ph.act(obs)
        for a in obs:
            np.testing.assert_array_equal(al[a], ah[a])
            assert np.any(al[a] != 0)
        obs, *_ = light.step(al)


def test_ppc_action_is_local():
    # chain 0-1-2-3: agent_3 is no neighbour of agent_0 or agent_1
    env1 = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    env2 = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    o1, _ = env1.reset(seed=7)
    init = env1.engine.state.init[0]
    v = init[:, INIT.slice("v")].copy()
    w = init[:, INIT.slice("omega")].copy()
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
    with pytest.raises(ValueError, match="gradient"):
        policy_for("pid", ppc_marl.parallel_env("default"))
