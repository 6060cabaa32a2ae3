"""The ParallelEnv (formation_v2), its AEC form and the Gymnasium joint view.

Expected values come from the state (``env.engine.state.x`` through ``unpack_state``),
the scenario's own numbers, the simulator or the dynamics run by hand, or the
ecosystem's checkers; never from an earlier run of the env itself.
"""

from __future__ import annotations

import math
import pickle
import warnings

import gymnasium
import numpy as np
import pytest

import ppc_marl
from ppc_marl.core.dynamics import rhs_at_time, unpack_state
from ppc_marl.core.kinematics import rotation_matrix
from ppc_marl.core.records import X_QUAT
from ppc_marl.environments.joint import FormationJointEnv
from ppc_marl.environments.parallel import FormationParallelEnv
from ppc_marl.rollout.simulator import TeamSimulator
from ppc_marl.task.observation import SLOT_FIELDS, SLOT_SIZE
from ppc_marl.task.reward import RewardWeights, terms_from_info
from ppc_marl.task.termination import reason_name

# `default` (envs/default.toml): a chain 0-1-2-3, d_des = 2, radius 0.5 (d_col = 1),
# sensing range sqrt(7) (d_con = sqrt(7)), C_col = C_con = 3 m^2, limits 100 N / 50 N m.
D_COL = 1.0
D_CON = math.sqrt(7.0)
LIMITS = np.array([100.0, 100.0, 100.0, 50.0, 50.0, 50.0])
ZERO6 = np.zeros(6, dtype=np.float32)
TERMS = {"distance", "orientation", "effort", "envelope", "constraint", "band"}


def zeros(env):
    return {a: ZERO6.copy() for a in env.agents}


def seeded_actions(env, seed, scale=0.3):
    rng = np.random.default_rng(seed)
    return {a: (scale * rng.uniform(-1, 1, 6)).astype(np.float32) for a in env.agents}


def sim_time(sim) -> float:
    """The time of copy 0 of an engine or a simulator (both hold one entry per copy)."""
    return float(np.ravel(sim.t)[0])


def state_of(env) -> np.ndarray:
    """The env's physical state (N, NX) (its single copy)."""
    return env.engine.state.x[0]


def stream_of(env) -> np.ndarray:
    """A copy of the env's random stream (the generator state, a uint64 array)."""
    return env.engine.state.stream[0].copy()


def wrap(a):
    """Wrap to (-pi, pi]."""
    w = (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def chain_state(v=None):
    """Agents on the x axis 2 m apart (every edge at d_des), level, at rest or at ``v``."""
    p = np.array([[2.0 * i, 0.0, 0.0] for i in range(4)])
    z = np.zeros((4, 3))
    vel = z.copy() if v is None else np.asarray(v, dtype=float)
    return {"p": p, "q": z.copy(), "v": vel, "omega": z.copy()}


# ---------------------------------------------------------------------------- API basics
def test_metadata_agents_and_spaces():
    env = ppc_marl.parallel_env("default")
    md = env.metadata
    assert md["name"] == "formation_v2"
    assert set(md["render_modes"]) == {"human", "rgb_array"}
    assert md["render_fps"] > 0
    assert md["is_parallelizable"] is True
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2", "agent_3"]
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a).shape == (env.layout.size,)
        assert env.observation_space(a).dtype == np.float32
        sp = env.action_space(a)
        assert sp.shape == (6,) and sp.dtype == np.float32
        np.testing.assert_array_equal(sp.low, -np.ones(6))
        np.testing.assert_array_equal(sp.high, np.ones(6))
    # 16 own entries (v, omega, euler, rot6, time) + 4 slots of 17 (the default n_slots;
    # default's chain has degree 2, the other two slots are padding)
    assert env.layout.size == 16 + 4 * 17
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents and set(obs) == set(infos) == set(env.agents)
    for a, o in obs.items():
        assert o.dtype == np.float32 and o.shape == (env.layout.size,)
        assert env.observation_space(a).contains(o)

    env64 = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    obs64, _ = env64.reset(seed=0)
    assert env64.observation_space("agent_0").dtype == np.float64
    assert all(o.dtype == np.float64 for o in obs64.values())
    # the same numbers, rounded
    for a in obs:
        np.testing.assert_array_equal(obs[a], obs64[a].astype(np.float32))
    with pytest.raises(ValueError, match="obs_dtype"):
        ppc_marl.parallel_env("default", obs_dtype=np.int32)


def test_state_layout_matches_simulator_state():
    env = ppc_marl.parallel_env("star_n5")
    n = env.scenario.n_agents
    env.reset(seed=4)
    for k in range(3):
        if k:
            env.step(seeded_actions(env, k))
        s = env.state()
        assert s.shape == (12 * n + 1,) and s.dtype == np.float32
        assert env.state_space.contains(s)
        p, q, v, w = unpack_state(state_of(env))
        per = s[:-1].reshape(n, 12)
        np.testing.assert_allclose(per[:, 0:3], p, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(per[:, 3:6], q, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(per[:, 6:9], v, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(per[:, 9:12], w, rtol=1e-6, atol=1e-6)
        assert s[-1] == pytest.approx(0.02 * k, abs=1e-7)


# ---------------------------------------------------------------------------- observations
def expected_observation(env, i):
    """Agent i's observation fields computed by hand from the state and the scenario."""
    scn = env.scenario
    p, q, v, w = unpack_state(state_of(env))
    t = sim_time(env.engine)
    r = rotation_matrix(*q[i])
    out = {
        "v": v[i],
        "omega": w[i],
        "euler": q[i],
        "rot6": np.concatenate([r[:, 0], r[:, 1]]),
        "time": np.array([t]),
    }
    if env.layout.observe_position:
        out["position"] = p[i]
    edges = np.asarray(scn.edges)
    mine = [k for k in range(len(edges)) if i in edges[k]]  # increasing edge order
    ns = env.layout.n_slots
    slot = {name: np.zeros((ns, w_)) for name, w_ in SLOT_FIELDS}
    for s, k in enumerate(mine):
        tail, head = edges[k]
        j = head if tail == i else tail
        sign = 1.0 if tail == i else -1.0
        c_col, c_con = float(scn.c_col[k]), float(scn.c_con[k])
        floor = scn.rho_p_inf[k] / max(c_col, c_con)
        rho_p = (1.0 - floor) * math.exp(-scn.l_p[k] * t) + floor
        rho_q = (scn.rho_q0[k] - scn.rho_q_inf[k]) * math.exp(-scn.l_q[k] * t) + scn.rho_q_inf[k]
        e_p = np.sum((p[tail] - p[head]) ** 2) - scn.d_des[k] ** 2
        e_q = sign * wrap(q[tail] - q[head] - scn.q_des[k])
        slot["mask"][s] = 1.0
        slot["rel_p"][s] = p[i] - p[j]
        slot["e_q"][s] = e_q
        slot["d_des"][s] = scn.d_des[k]
        slot["e_p"][s] = e_p
        slot["xi_p"][s] = e_p / rho_p
        slot["xi_q"][s] = e_q / rho_q
        slot["rho_p"][s] = rho_p
        slot["rho_q"][s] = rho_q
        slot["c_col"][s] = c_col
        slot["c_con"][s] = c_con
    out.update(slot)
    return out, len(mine)


@pytest.mark.parametrize("name", ["default", "star_n5"])
@pytest.mark.parametrize("observe_position", [False, True])
def test_observation_fields_by_hand(name, observe_position):
    env = ppc_marl.parallel_env(name, obs_dtype=np.float64, observe_position=observe_position)
    obs, _ = env.reset(seed=7)
    for step in range(3):
        if step:
            # run a few periods so that t > 0 and the envelopes have shrunk
            for _ in range(10):
                obs, *_ = env.step(seeded_actions(env, step, scale=0.05))
        for a in env.agents:
            i = int(a.split("_")[1])
            want, deg = expected_observation(env, i)
            got = env.layout.split(obs[a])
            assert set(got) == set(want)
            for field, val in want.items():
                np.testing.assert_allclose(
                    got[field],
                    np.reshape(val, got[field].shape),
                    rtol=1e-10,
                    atol=1e-10,
                    err_msg=f"{a} {field}",
                )
            # padding slots are all zero
            own = env.layout.own_size
            assert np.all(obs[a][own + deg * SLOT_SIZE :] == 0.0)
    # at t = 0 the normalized distance envelope is 1 (so xi_p = e_p) and rho_q = rho_q0
    obs, _ = env.reset(seed=1)
    o = env.layout.split(obs["agent_1"])
    used = o["mask"][:, 0] > 0
    assert used.sum() == len(env.scenario.graph.neighbours(1))
    np.testing.assert_array_equal(o["rho_p"][used, 0], 1.0)
    np.testing.assert_array_equal(o["xi_p"][used], o["e_p"][used])
    np.testing.assert_allclose(o["rho_q"][used, 0], env.scenario.rho_q0[0])


def test_default_edge_constants_by_hand():
    env = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    obs, _ = env.reset(seed=0)
    o = env.layout.split(obs["agent_1"])  # agent_1 has two neighbours, then two padding slots
    np.testing.assert_allclose(o["d_des"][:, 0], [2.0, 2.0, 0.0, 0.0])
    # C_col = d^2 - (2 r)^2 = 4 - 1, C_con = s^2 - d^2 = 7 - 4
    np.testing.assert_allclose(o["c_col"][:, 0], [3.0, 3.0, 0.0, 0.0])
    np.testing.assert_allclose(o["c_con"][:, 0], [3.0, 3.0, 0.0, 0.0])


def test_absolute_position_only_behind_the_flag():
    env = ppc_marl.parallel_env("default", obs_dtype=np.float64)
    assert "position" not in env.layout.own
    with_pos = ppc_marl.parallel_env("default", observe_position=True)
    assert with_pos.layout.size == env.layout.size + 3
    # translating the whole team changes nothing an agent observes
    st = chain_state()
    moved = {**st, "p": st["p"] + np.array([5.0, -3.0, 11.0])}
    o1, _ = env.reset(seed=0, options={"initial_state": st})
    o2, _ = env.reset(seed=0, options={"initial_state": moved})
    for a in o1:
        np.testing.assert_allclose(o1[a], o2[a], atol=1e-12)
    o3, _ = with_pos.reset(seed=0, options={"initial_state": moved})
    position = with_pos.layout.split(o3["agent_2"])["position"]
    np.testing.assert_allclose(position, [9.0, -3.0, 11.0], atol=1e-6)


# ---------------------------------------------------------------------------- rewards
def test_reward_terms_sum_to_the_reward():
    env = ppc_marl.parallel_env("star_n5")
    env.reset(seed=2)
    for k in range(6):
        _, rew, _, _, infos = env.step(seeded_actions(env, k, scale=1.5))
        for a in rew:
            terms = terms_from_info(infos[a])
            assert set(terms) == TERMS
            assert abs(sum(terms.values()) - rew[a]) <= 1e-12
            assert type(rew[a]) is float


def test_team_reward_is_the_team_mean():
    ind = ppc_marl.parallel_env("star_n5")
    team = ppc_marl.parallel_env("star_n5", team_reward=True)
    ind.reset(seed=3)
    team.reset(seed=3)
    for k in range(5):
        acts = seeded_actions(ind, k, scale=1.2)
        _, r_ind, _, _, i_ind = ind.step(acts)
        _, r_team, _, _, i_team = team.step(acts)
        vals = list(r_team.values())
        assert all(v == vals[0] for v in vals)
        assert vals[0] == pytest.approx(np.mean(list(r_ind.values())), abs=1e-12)
        for name in terms_from_info(i_ind["agent_0"]):
            mean = np.mean([i_ind[a][f"reward_{name}"] for a in i_ind])
            assert i_team["agent_3"][f"reward_{name}"] == pytest.approx(mean, abs=1e-12)


def test_reward_weights():
    base = ppc_marl.parallel_env("default")
    off = ppc_marl.parallel_env("default", reward_weights={"distance": 0.0, "effort": 0})
    base.reset(seed=5)
    off.reset(seed=5)
    for k in range(3):
        acts = seeded_actions(base, k)
        _, rb, _, _, ib = base.step(acts)
        _, ro, _, _, io = off.step(acts)
        for a in rb:
            assert io[a]["reward_distance"] == 0.0
            assert io[a]["reward_effort"] == 0.0
            assert ib[a]["reward_distance"] < 0.0  # nonzero with the default weight
            for name in ("orientation", "envelope", "constraint", "band"):
                assert io[a][f"reward_{name}"] == ib[a][f"reward_{name}"]
            terms = terms_from_info(ib[a])
            assert ro[a] == pytest.approx(rb[a] - terms["distance"] - terms["effort"], abs=1e-12)
    with pytest.raises(TypeError, match="speed"):
        ppc_marl.parallel_env("default", reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="distance"):
        ppc_marl.parallel_env("default", reward_weights={"distance": -1.0})


def test_distance_and_effort_terms_by_hand():
    w_d, w_e = 2.5, 0.2
    env = ppc_marl.parallel_env("default", reward_weights={"distance": w_d, "effort": w_e})
    scn = env.scenario
    edges = np.asarray(scn.edges)
    env.reset(seed=9)
    for k in range(4):
        acts = seeded_actions(env, k, scale=1.4)  # some components saturate
        _, _, _, _, infos = env.step(acts)
        p, _, _, _ = unpack_state(state_of(env))
        e_p = ((p[edges[:, 0]] - p[edges[:, 1]]) ** 2).sum(1) - np.asarray(scn.d_des) ** 2
        for i, a in enumerate(env.possible_agents):
            mine = [kk for kk in range(len(edges)) if i in edges[kk]]
            want = -w_d * np.mean([abs(e_p[kk]) / scn.rho_p_inf[kk] for kk in mine])
            assert infos[a]["reward_distance"] == pytest.approx(want, rel=1e-9)
            clipped = np.clip(acts[a].astype(float), -1, 1)
            want_e = -w_e * np.mean(clipped**2)
            assert infos[a]["reward_effort"] == pytest.approx(want_e, rel=1e-6)


# ---------------------------------------------------------------------------- costs, ends
def run_until_done(env, limit):
    steps = 0
    out = None
    while env.agents and steps < limit:
        out = env.step(zeros(env))
        steps += 1
    return steps, out


def test_collision_terminates_everyone_and_costs_the_edge():
    env = ppc_marl.parallel_env("default")
    # agent_0 flies at agent_1 at 12 m/s relative (agents 1-3 move together, keeping
    # edges 1 and 2 at their length): the 1 m gap to d_col closes at t = 1/12 s, in the
    # fifth 20 ms period
    st = chain_state(v=[[6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0]])
    env.reset(seed=0, options={"initial_state": st})
    steps, (obs, rew, term, trunc, infos) = run_until_done(env, 20)
    assert steps == 5
    assert all(term.values()) and not any(trunc.values())
    assert {reason_name(i["termination_code"]) for i in infos.values()} == {"collision"}
    assert infos["agent_0"]["cost"] >= 1 and infos["agent_1"]["cost"] >= 1
    assert infos["agent_2"]["cost"] == 0 and infos["agent_3"]["cost"] == 0
    assert infos["agent_0"]["reward_constraint"] < 0
    assert infos["agent_3"]["reward_constraint"] == 0
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    # and reset() starts over
    env.reset(seed=0)
    assert env.agents == env.possible_agents


def test_connectivity_loss_terminates():
    env = ppc_marl.parallel_env("default")
    # agent_0 leaves at 6 m/s: edge 0 grows from 2 m to sqrt(7) m at t = 0.108 s, period 6
    env.reset(
        seed=0,
        options={"initial_state": chain_state(v=[[-6.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])},
    )
    steps, (_, _, term, _, infos) = run_until_done(env, 20)
    assert steps == 6
    assert all(term.values())
    assert {reason_name(i["termination_code"]) for i in infos.values()} == {"connectivity"}
    assert infos["agent_0"]["cost"] >= 1 and infos["agent_1"]["cost"] >= 1
    assert infos["agent_2"]["cost"] == 0 and infos["agent_3"]["cost"] == 0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(zeros(env))


def test_terminate_on_empty_lets_the_episode_continue():
    env = ppc_marl.parallel_env("default", terminate_on=())
    st = chain_state(v=[[6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0]])
    env.reset(seed=0, options={"initial_state": st})
    costs = []
    for _ in range(8):
        _, _, term, trunc, infos = env.step(zeros(env))
        assert not any(term.values()) and not any(trunc.values())
        assert all(reason_name(i["termination_code"]) is None for i in infos.values())
        costs.append(infos["agent_0"]["cost"])
    assert env.agents == env.possible_agents
    assert max(costs) >= 1  # the collision is still counted


def test_terminate_on_envelope():
    env = ppc_marl.parallel_env("default", terminate_on=("envelope",))
    st = chain_state(v=[[6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0]])
    env.reset(seed=0, options={"initial_state": st})
    steps, (_, _, term, _, infos) = run_until_done(env, 20)
    assert steps <= 5 and all(term.values())
    assert reason_name(infos["agent_0"]["termination_code"]) == "envelope"
    assert infos["agent_0"]["envelope_violated"] and not infos["agent_3"]["envelope_violated"]
    with pytest.raises(ValueError, match="terminate_on"):
        ppc_marl.parallel_env("default", terminate_on=("boredom",))


def test_max_cycles_truncation():
    env = ppc_marl.parallel_env("default", max_cycles=7)
    env.reset(seed=1)
    for k in range(1, 8):
        _, _, term, trunc, infos = env.step(zeros(env))
        assert not any(term.values())
        assert all(trunc.values()) == (k == 7) and any(trunc.values()) == (k == 7)
        assert infos["agent_0"]["t"] == pytest.approx(0.02 * k)
    assert env.agents == []
    # the default is duration / control_period = 10 s / 20 ms
    assert ppc_marl.parallel_env("default").max_cycles == 500
    with pytest.raises(ValueError, match="max_cycles"):
        ppc_marl.parallel_env("default", max_cycles=-3)
    with pytest.raises(ValueError, match="max_cycles"):
        ppc_marl.parallel_env("default", max_cycles=0)
    for bad in (2.5, "7"):
        with pytest.raises((TypeError, ValueError), match="max_cycles"):
            ppc_marl.parallel_env("default", max_cycles=bad)
    one = ppc_marl.parallel_env("default", max_cycles=np.int64(1))
    one.reset(seed=0)
    _, _, _, trunc, _ = one.step(zeros(one))
    assert all(trunc.values()) and one.agents == []


# ---------------------------------------------------------------------------- divergence
def collision_rewards():
    """Each agent's reward at the step in which agent_0 collides with agent_1 (zero
    actions, the default reward weights)."""
    env = ppc_marl.parallel_env("default")
    st = chain_state(v=[[6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0], [-6.0, 0, 0]])
    env.reset(seed=0, options={"initial_state": st})
    _, (_, rew, _, _, infos) = run_until_done(env, 20)
    assert reason_name(infos["agent_0"]["termination_code"]) == "collision"
    return rew


UNBOUNDED = {"force_max": float("inf"), "torque_max": float("inf")}
HUGE = np.full(6, 1e200)  # finite (valid) actions whose forces overflow the state


def check_diverged_step(env, out):
    """A diverged step: a failure on every edge, finite (zero) observations."""
    w = RewardWeights()
    obs, rew, term, trunc, infos = out
    agents = env.possible_agents
    assert set(obs) == set(rew) == set(infos) == set(agents)
    assert all(term.values()) and not any(trunc.values())
    assert all(type(t) is bool for t in (*term.values(), *trunc.values()))
    assert {reason_name(i["termination_code"]) for i in infos.values()} == {"diverged"}
    assert env.agents == [] and env.diverged
    bound = collision_rewards()
    for i, a in enumerate(agents):
        deg = len(env.scenario.graph.neighbours(i))
        assert obs[a].dtype == env.observation_space(a).dtype
        assert np.all(obs[a] == 0.0), a
        assert env.observation_space(a).contains(obs[a])
        info = infos[a]
        # every edge of the agent counts as left, collided and disconnected
        assert info["cost"] >= 1 and info["cost"] == 3 * deg, a
        assert info["envelope_violated"] is True
        terms = terms_from_info(info)
        assert terms["envelope"] == -w.envelope * deg
        assert terms["constraint"] == -w.constraint * deg
        assert terms["band"] == 0.0
        assert all(np.isfinite(v) for v in terms.values())
        assert type(rew[a]) is float and np.isfinite(rew[a])
        assert abs(sum(terms.values()) - rew[a]) <= 1e-12
        assert rew[a] <= bound[a], (a, rew[a], bound[a])


def test_diverged_step_ends_the_episode_as_a_failure():
    env = ppc_marl.parallel_env("default", render_mode="rgb_array", **UNBOUNDED)
    env.reset(seed=0)
    env.step(zeros(env))
    out = env.step({a: HUGE.copy() for a in env.agents})
    check_diverged_step(env, out)
    assert env.render().shape[2] == 3  # a frame, even of a non-finite state
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: ZERO6 for a in env.possible_agents})
    # and the env starts over as a new one would
    got = rollout(env, 4, steps=3)
    want = rollout(ppc_marl.parallel_env("default", **UNBOUNDED), 4, steps=3)
    assert same(got, want)
    assert not env.diverged


def test_diverged_step_in_the_first_period():
    env = ppc_marl.parallel_env("default", **UNBOUNDED)
    env.reset(seed=2)
    check_diverged_step(env, env.step({a: HUGE.copy() for a in env.agents}))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tiny_inertia_never_raises(seed):
    """Bodies of 1e-4 kg m^2 spin up under the disturbances: whatever the state does, a
    step returns (no exception escapes) and ends "diverged" or goes on with finite
    observations and rewards."""
    env = ppc_marl.parallel_env("default", inertia=[1e-4, 1e-4])
    obs, _ = env.reset(seed=seed)
    for _ in range(env.max_cycles):
        obs, rew, term, trunc, infos = env.step(zeros(env))
        assert all(np.isfinite(o).all() for o in obs.values())
        assert all(np.isfinite(r) for r in rew.values())
        reason = reason_name(infos["agent_0"]["termination_code"])
        if any(term.values()):
            assert reason == "diverged"
            check_diverged_step(env, (obs, rew, term, trunc, infos))
            break
        assert reason is None
        if not env.agents:
            break


# ---------------------------------------------------------------------------- seeding
def rollout(env, seed, steps=15, reset_seed=True):
    obs, infos = env.reset(seed=seed) if reset_seed else env.reset()
    rec = [(obs, infos)]
    for k in range(steps):
        out = env.step(seeded_actions(env, 100 + k, scale=0.1))
        rec.append(out)
    return rec


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


def test_same_seed_same_trajectory_different_seed_differs():
    a = rollout(ppc_marl.parallel_env("default"), 11)
    b = rollout(ppc_marl.parallel_env("default"), 11)
    c = rollout(ppc_marl.parallel_env("default"), 12)
    assert same(a, b)
    assert not np.array_equal(a[0][0]["agent_1"], c[0][0]["agent_1"])
    assert not same(a[-1][1], c[-1][1])


def test_reset_without_seed_continues_the_generator():
    e1 = ppc_marl.parallel_env("default")
    first = rollout(e1, 3, steps=3)
    second = rollout(e1, None, steps=3, reset_seed=False)
    assert not np.array_equal(first[0][0]["agent_0"], second[0][0]["agent_0"])
    # ... deterministically: the same seed followed by an unseeded reset repeats it
    e2 = ppc_marl.parallel_env("default")
    rollout(e2, 3, steps=3)
    again = rollout(e2, None, steps=3, reset_seed=False)
    assert same(second, again)


def test_seed_must_be_a_non_negative_integer():
    env = ppc_marl.parallel_env("default")
    twin = ppc_marl.parallel_env("default")
    for e in (env, twin):
        e.reset(seed=1)
        e.step(zeros(e))
    x, stream = env.engine.state.x.copy(), stream_of(env)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    for bad in (1.5, np.array(4), np.float64(2.0), "3"):
        with pytest.raises(TypeError, match="seed"):
            env.reset(seed=bad)
    # rejected: the running episode and the stream are as they were
    np.testing.assert_array_equal(env.engine.state.x, x)
    assert np.array_equal(env.engine.state.stream[0], stream)
    assert env.agents == env.possible_agents
    for k in range(3):
        acts = seeded_actions(env, k)
        assert same(env.step(acts), twin.step(acts))
    # numpy integers are integers
    want = rollout(ppc_marl.parallel_env("default"), 3, steps=3)
    for seed in (np.int64(3), np.uint64(3), np.int32(3)):
        assert same(rollout(env, seed, steps=3), want), type(seed)


def test_seed_fixes_masses_and_disturbances():
    e1 = ppc_marl.parallel_env("default")
    e2 = ppc_marl.parallel_env("default")
    e1.reset(seed=8)
    e2.reset(seed=8)
    np.testing.assert_array_equal(e1.engine.plant, e2.engine.plant)
    np.testing.assert_array_equal(e1.engine.state.gust, e2.engine.state.gust)
    e2.reset(seed=9)
    assert not np.array_equal(e1.engine.plant, e2.engine.plant)
    # the simulator reset with the same seed draws the same team
    sim = TeamSimulator(e1.scenario, 1)
    sim.reset([8])
    np.testing.assert_array_equal(sim.plant, e1.engine.plant)
    np.testing.assert_array_equal(sim.x, e1.engine.state.x)
    np.testing.assert_array_equal(sim.gust, e1.engine.state.gust)


# ---------------------------------------------------------------------------- reset options
def test_initial_state_override_is_used():
    env = ppc_marl.parallel_env("default")
    rng = np.random.default_rng(0)
    st = chain_state()
    st["p"] = st["p"] + rng.uniform(-0.2, 0.2, (4, 3))
    st["q"] = rng.uniform(-0.2, 0.2, (4, 3))
    st["v"] = rng.uniform(-0.5, 0.5, (4, 3))
    st["omega"] = rng.uniform(-0.5, 0.5, (4, 3))
    env.reset(seed=0, options={"initial_state": st})
    p, q, v, w = unpack_state(state_of(env))
    np.testing.assert_allclose(p, st["p"], atol=1e-12)
    np.testing.assert_allclose(q, st["q"], atol=1e-12)
    np.testing.assert_allclose(v, st["v"], atol=1e-12)
    np.testing.assert_allclose(w, st["omega"], atol=1e-12)
    # a partial override keeps the scenario's own draw for the other fields
    e2 = ppc_marl.parallel_env("default")
    e2.reset(seed=4)
    p0, q0, _, w0 = unpack_state(state_of(e2))
    e2.reset(seed=4, options={"initial_state": {"v": st["v"]}})
    p1, q1, v1, w1 = unpack_state(state_of(e2))
    np.testing.assert_array_equal(p1, p0)
    np.testing.assert_allclose(q1, q0, atol=1e-12)
    np.testing.assert_allclose(w1, w0, atol=1e-12)
    np.testing.assert_allclose(v1, st["v"], atol=1e-12)


@pytest.mark.parametrize(
    "bad, match",
    [
        # edge 0 at 0.6 m < d_col = 1 m: a collision at t = 0
        ({"p": np.array([[0.0, 0, 0], [0.6, 0, 0], [2.6, 0, 0], [4.6, 0, 0]])}, "edge 0"),
        # edge 2 at 3 m > d_con = sqrt(7) m
        ({"p": np.array([[0.0, 0, 0], [2, 0, 0], [4, 0, 0], [7, 0, 0]])}, "edge 2"),
        ({"p": np.zeros((3, 3))}, "shape"),
        ({"velocity": np.zeros((4, 3))}, "velocity"),
        # pitch beyond pi/2 - singularity_margin
        ({"q": np.array([[0, 1.56, 0]] + [[0.0, 0, 0]] * 3)}, "agent_0"),
        ({"v": np.full((4, 3), np.nan)}, "non-finite"),
    ],
)
def test_invalid_initial_state_raises_and_env_stays_usable(bad, match):
    env = ppc_marl.parallel_env("default")
    env.reset(seed=1)
    env.step(zeros(env))
    opts = {"initial_state": bad if "velocity" in bad else {**chain_state(), **bad}}
    with pytest.raises(ValueError, match=match):
        env.reset(seed=2, options=opts)
    # still usable: a fresh reset behaves as on a new env
    got = rollout(env, 5, steps=3)
    want = rollout(ppc_marl.parallel_env("default"), 5, steps=3)
    assert same(got, want)


def test_rejected_reset_changes_nothing():
    # DESIGN.md, Bad input: "nothing half-applied". A rejected reset must leave the
    # running episode (generator included) as it was.
    env = ppc_marl.parallel_env("default")
    twin = ppc_marl.parallel_env("default")
    for e in (env, twin):
        e.reset(seed=1)
        e.step(zeros(e))
    stream_before = stream_of(env)
    x_before = env.engine.state.x.copy()
    with pytest.raises(ValueError):
        env.reset(seed=2, options={"initial_state": {"p": np.zeros((4, 3))}})
    np.testing.assert_array_equal(env.engine.state.x, x_before)
    assert env.agents == env.possible_agents
    assert np.array_equal(env.engine.state.stream[0], stream_before)
    for k in range(5):  # the gusts (drawn from the generator) continue identically
        acts = seeded_actions(env, k)
        assert same(env.step(acts), twin.step(acts))


def test_unknown_reset_option_only_warns():
    env = ppc_marl.parallel_env("default")
    with pytest.warns(UserWarning, match="foo"):
        obs, _ = env.reset(seed=0, options={"foo": 1})
    ref, _ = ppc_marl.parallel_env("default").reset(seed=0)
    assert same(obs, ref)


# ---------------------------------------------------------------------------- bad input
def bad_actions():
    good = {f"agent_{i}": np.full(6, 0.1, dtype=np.float32) for i in range(4)}
    cases = []
    d = dict(good)
    del d["agent_2"]
    cases.append((d, "agent_2"))
    cases.append(({**good, "agent_7": ZERO6}, "agent_7"))
    cases.append(({**good, "agent_1": np.zeros(5)}, "agent_1"))
    cases.append(({**good, "agent_1": np.zeros((6, 1))}, "agent_1"))
    cases.append(({**good, "agent_3": np.array(["a"] * 6)}, "agent_3"))
    cases.append(({**good, "agent_0": ["0.1"] * 6}, "agent_0"))
    cases.append(({**good, "agent_2": np.array([0.1] * 6, dtype=object)}, "agent_2"))
    cases.append(({**good, "agent_2": np.array([None] * 6)}, "agent_2"))
    cases.append(({**good, "agent_1": np.array([0, 0, np.nan, 0, 0, 0])}, "agent_1"))
    cases.append(({**good, "agent_3": np.array([0, 0, 0, 0, -np.inf, 0])}, "agent_3"))
    return cases


@pytest.mark.parametrize("case", range(len(bad_actions())))
def test_bad_actions_raise_naming_the_agent_and_change_nothing(case):
    acts, agent = bad_actions()[case]
    env = ppc_marl.parallel_env("default")
    twin = ppc_marl.parallel_env("default")
    for e in (env, twin):
        e.reset(seed=6)
        e.step(zeros(e))
    state = env.state()
    x = env.engine.state.x.copy()
    stream = stream_of(env)
    cycles = env.cycles
    with pytest.raises(ValueError, match=agent):
        env.step(acts)
    np.testing.assert_array_equal(env.state(), state)
    np.testing.assert_array_equal(env.engine.state.x, x)
    assert np.array_equal(env.engine.state.stream[0], stream)
    assert env.cycles == cycles and env.agents == env.possible_agents
    good = seeded_actions(env, 0)
    assert same(env.step(good), twin.step(good))


def test_actions_must_be_a_dict():
    env = ppc_marl.parallel_env("default")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="dict"):
        env.step(np.zeros((4, 6)))


def test_constructor_arguments():
    with pytest.raises(TypeError) as exc:
        ppc_marl.parallel_env("default", max_cycle=3)
    msg = str(exc.value)
    assert "max_cycle" in msg
    valid = ("max_cycles", "observe_position", "reward_weights", "team_reward", "terminate_on")
    for name in (*valid, "obs_dtype", "render_size", "render_mode"):
        assert name in msg
    env = ppc_marl.parallel_env("default", n_agents=6)
    assert env.scenario.n_agents == 6
    assert env.possible_agents == [f"agent_{i}" for i in range(6)]
    obs, _ = env.reset(seed=0)
    assert len(obs) == 6
    env = ppc_marl.parallel_env(scenario=ppc_marl.load_scenario("default"), force_max=30.0)
    np.testing.assert_allclose(env.action_scale, [30, 30, 30, 50, 50, 50])
    with pytest.raises(ValueError, match="n_agents"):
        ppc_marl.parallel_env("default", n_agents=0)


# ---------------------------------------------------------------------------- actions
def held_period_by_hand(env, u):
    """The env's next control period with the force and torque ``u`` (N, 6) [N, N m]
    held, integrated here: K classical RK4 steps of ``rhs_at_time`` from the state,
    gust and plant before the step, each quaternion renormalized after each step (the
    documented zero-order-hold physics). Returns the state (N, NX) at the period's end."""
    eng = env.engine
    ph = eng.setup.physics
    x = eng.state.x[0].copy()
    gust = eng.state.gust[0].copy()  # held over the period (advanced at its end)
    plant = eng.plant[0]
    u = np.ascontiguousarray(u, dtype=float)
    t0, dt = sim_time(eng), ph.dt

    def f(xx, t):
        out = np.empty_like(xx)
        rhs_at_time(np.ascontiguousarray(xx), u, t, plant, gust, ph.gravity, out)
        return out

    for s in range(ph.substeps):
        t = t0 + s * dt
        k1 = f(x, t)
        k2 = f(x + 0.5 * dt * k1, t + 0.5 * dt)
        k3 = f(x + 0.5 * dt * k2, t + 0.5 * dt)
        k4 = f(x + dt * k3, t + dt)
        x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        quat = x[:, X_QUAT : X_QUAT + 4]
        quat /= np.sqrt((quat**2).sum(axis=1))[:, None]
    return x


def test_actions_are_clipped_and_flagged_and_scaled_by_the_limits():
    scn = ppc_marl.load_scenario("default")
    env = ppc_marl.parallel_env(scn)
    ref = ppc_marl.parallel_env(scn)
    raw = {
        "agent_0": np.array([1.7, 0, 0, 0, 0, 0], np.float32),
        "agent_1": np.array([0.5, -0.2, 1.0, -1.0, 0.3, 0.0], np.float32),  # on the bound
        "agent_2": np.array([0, 0, 0, 0, 0, -3.0], np.float32),
        "agent_3": np.array([0.1, 0.1, 0.9, 0, 0, 0], np.float32),
    }
    clipped = {a: np.clip(v, -1, 1) for a, v in raw.items()}
    env.reset(seed=3)
    ref.reset(seed=3)
    # the same period integrated here, with u = clip(a) * (force_max, torque_max)
    u = np.stack([clipped[f"agent_{i}"].astype(float) for i in range(4)]) * LIMITS
    want = held_period_by_hand(env, u)
    _, _, _, _, infos = env.step(raw)
    _, _, _, _, infos_ref = ref.step(clipped)
    saturated = {a: i["saturated"] for a, i in infos.items()}
    assert saturated == {"agent_0": True, "agent_1": False, "agent_2": True, "agent_3": False}
    assert not any(i["saturated"] for i in infos_ref.values())
    np.testing.assert_array_equal(env.engine.state.x, ref.engine.state.x)
    np.testing.assert_allclose(state_of(env), want, rtol=0, atol=1e-13)
    assert sim_time(env.engine) == pytest.approx(scn.control_period)
    # the batched env's copy applies the same force and torque and reaches the same state
    venv = ppc_marl.FormationBatchEnv(scn, n_copies=1, seed=3)
    venv.reset()
    venv.step(np.stack([raw[a] for a in env.possible_agents]))
    np.testing.assert_allclose(venv.last_u[0], u, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(venv.last_saturated[0], [True, False, True, False])
    np.testing.assert_array_equal(venv.engine.state.x, env.engine.state.x)


def test_unbounded_actuators_are_unscaled():
    env = ppc_marl.parallel_env("paper_n4")  # force_max = torque_max = inf
    sp = env.action_space("agent_0")
    assert np.all(np.isinf(sp.low)) and np.all(np.isinf(sp.high))
    env.reset(seed=0)
    acts = {a: np.array([0, 0, 5.0, 0, 0, 0], np.float32) for a in env.agents}
    want = held_period_by_hand(env, np.tile([0, 0, 5.0, 0, 0, 0], (4, 1)))
    _, _, _, _, infos = env.step(acts)
    assert not any(i["saturated"] for i in infos.values())
    np.testing.assert_allclose(state_of(env), want, rtol=0, atol=1e-13)


@pytest.mark.parametrize("name, seed", [("default", 5), ("paper_n4", 0)])
def test_zero_actions_equal_the_simulators_zero_controller(name, seed):
    """Reset with a seed draws what ``TeamSimulator.reset([seed])`` draws, and zero
    actions step as the simulator's ``zero`` controller under ZOH, gusts included."""
    env = ppc_marl.parallel_env(name)
    sim = TeamSimulator(env.scenario, 1)
    env.reset(seed=seed)
    sim.reset([seed])
    np.testing.assert_array_equal(env.engine.state.x, sim.x)
    np.testing.assert_array_equal(env.engine.plant, sim.plant)
    np.testing.assert_array_equal(env.engine.state.gust, sim.gust)
    for _ in range(5):
        env.step(zeros(env))
        sim.advance(1, "zero", "zoh")
        np.testing.assert_allclose(env.engine.state.x, sim.x, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(env.engine.state.gust, sim.gust)
        assert sim_time(env.engine) == pytest.approx(sim_time(sim), abs=1e-15)


@pytest.mark.parametrize("name, seed", [("default", 3), ("star_n5", 1)])
def test_ppc_through_the_env_reproduces_simulate_zoh(name, seed):
    """PPC acting on float64 observations through the env is the simulator's sampled-data
    PPC (``simulate(..., method="zoh")``), position by position over 50 periods."""
    steps = 50
    env = ppc_marl.parallel_env(name, obs_dtype=np.float64)
    policy = ppc_marl.PPCPolicy(env)
    duration = steps * env.scenario.control_period
    roll = ppc_marl.simulate(name, "ppc", seed=seed, duration=duration, method="zoh")
    assert roll.n_samples == steps + 1
    obs, _ = env.reset(seed=seed)
    np.testing.assert_array_equal(unpack_state(state_of(env))[0], roll.p[0])
    for k in range(1, steps + 1):
        acts = policy.act(obs)
        assert all(a.dtype == np.float64 for a in acts.values())
        obs, _, term, trunc, _ = env.step(acts)
        assert not any(term.values()) and not any(trunc.values()), f"step {k}"
        p, _, v, _ = unpack_state(state_of(env))
        np.testing.assert_allclose(p, roll.p[k], rtol=0, atol=1e-12, err_msg=f"step {k}")
        np.testing.assert_allclose(v, roll.v[k], rtol=0, atol=1e-10, err_msg=f"step {k}")
        assert sim_time(env.engine) == pytest.approx(roll.t[k], abs=1e-12)


# ---------------------------------------------------------------------------- rendering
def test_rgb_array_frames():
    env = ppc_marl.parallel_env("default", render_mode="rgb_array", render_size=(240, 160))
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (160, 240, 3) and frame.dtype == np.uint8
    assert frame.min() < frame.max()  # something was drawn
    env.step(zeros(env))
    assert env.render().shape == (160, 240, 3)
    env.close()
    none = ppc_marl.parallel_env("default")
    none.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert none.render() is None


def test_human_render_without_a_display_warns_and_draws_nothing(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.warns(UserWarning, match="display"):
        env = ppc_marl.parallel_env("default", render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    env.step(zeros(env))  # a human-mode step renders: it must not fail either
    assert env.render() is None
    env.close()


def test_invalid_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        ppc_marl.parallel_env("default", render_mode="ansi")


@pytest.mark.parametrize("size", [(0, 10), ("a", 3), (240,), 240, (240, 160, 3), (240, 5000)])
def test_invalid_render_size(size):
    with pytest.raises(ValueError, match="render_size"):
        ppc_marl.parallel_env("default", render_mode="rgb_array", render_size=size)


# ---------------------------------------------------------------------------- pickling
def test_pickle_round_trip_continues_identically():
    env = ppc_marl.parallel_env("default", render_mode="rgb_array")
    env.reset(seed=13)
    env.render()
    for k in range(4):
        env.step(seeded_actions(env, k))
    clone = pickle.loads(pickle.dumps(env))
    assert isinstance(clone, FormationParallelEnv)
    np.testing.assert_array_equal(clone.state(), env.state())
    for k in range(10):
        acts = seeded_actions(env, 50 + k, scale=1.2)
        assert same(env.step(acts), clone.step(acts))
    assert clone.render().shape[2] == 3


# ---------------------------------------------------------------------------- AEC form
@pytest.mark.parametrize("make", [ppc_marl.env, ppc_marl.raw_env])
def test_aec_episode(make):
    aec = make("default", max_cycles=6)
    aec.reset(seed=0)
    seen = set()
    moves = 0
    for agent in aec.agent_iter():
        obs, rew, term, trunc, info = aec.last()
        assert obs.shape == (16 + 4 * 17,)  # formation_v2: 4 neighbour slots
        seen.add(agent)
        if term or trunc:
            action = None
        else:
            action = np.zeros(6, np.float32)
            moves += 1
        aec.step(action)
    assert seen == set(aec.possible_agents)
    assert moves == 6 * 4
    assert aec.agents == []
    aec.close()


def test_aec_rejected_action_mid_cycle_raises_and_the_cycle_continues():
    """A rejected action (NaN, inf, wrong shape) raises naming the agent and is not
    stored: the same agent is asked again, and with valid actions the run equals one
    that never saw the bad ones (no reset needed), also when the rejected agent is the
    cycle's last (whose action would start the step)."""
    aec = ppc_marl.env("default", max_cycles=3)
    ref = ppc_marl.env("default", max_cycles=3)
    aec.reset(seed=4)
    ref.reset(seed=4)
    bad = {
        5: np.array([0, np.nan, 0, 0, 0, 0], np.float32),  # agent_1, second cycle
        7: np.array([0, 0, 0, np.inf, 0, 0], np.float32),  # agent_3, its last
        8: np.zeros(5, np.float32),  # agent_0, third cycle
    }
    rng = np.random.default_rng(0)
    moves = rejected = 0
    for agent in aec.agent_iter():
        assert ref.agent_selection == agent
        got, want = aec.last(), ref.last()
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1:4] == want[1:4]
        if got[2] or got[3]:
            aec.step(None)
            ref.step(None)
            continue
        if moves in bad:
            with pytest.raises(ValueError, match=agent):
                aec.step(bad[moves])
            rejected += 1
            assert aec.agent_selection == agent  # still this agent's turn
            np.testing.assert_array_equal(aec.last()[0], want[0])
        action = (0.5 * rng.uniform(-1, 1, 6)).astype(np.float32)
        aec.step(action)
        ref.step(action.copy())
        moves += 1
    assert rejected == len(bad)
    assert moves == 3 * 4
    assert aec.agents == [] and ref.agents == []
    np.testing.assert_array_equal(aec.unwrapped.state(), ref.unwrapped.state())


# ---------------------------------------------------------------------------- Gymnasium
def test_gymnasium_registration_and_env_checker():
    from gymnasium.utils.env_checker import check_env

    assert gymnasium.spec("ppc_marl/Formation-v2").max_episode_steps == 500
    scn = ppc_marl.load_scenario("default")
    assert round(scn.duration / scn.control_period) == 500
    env = gymnasium.make("ppc_marl/Formation-v2")
    assert isinstance(env.unwrapped, FormationJointEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_stable_baselines3_env_checker():
    pytest.importorskip("stable_baselines3", reason="the rl extra")
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(FormationJointEnv("default"))


def test_joint_view_matches_the_parallel_env():
    joint = FormationJointEnv("default")
    par = ppc_marl.parallel_env("default")
    jo, jinfo = joint.reset(seed=21)
    po, _ = par.reset(seed=21)
    n, size = 4, par.layout.size
    assert joint.observation_space.shape == (n * size,)
    assert joint.action_space.shape == (n * 6,)
    np.testing.assert_array_equal(jo, np.concatenate([po[a] for a in par.possible_agents]))
    assert set(jinfo["agents"]) == set(par.possible_agents)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-1.2, 1.2, n * 6).astype(np.float32)
        jo, jr, jterm, jtrunc, jinfo = joint.step(a)
        po, pr, pterm, ptrunc, pinfo = par.step(
            {f"agent_{i}": a[6 * i : 6 * i + 6] for i in range(n)}
        )
        np.testing.assert_array_equal(jo, np.concatenate([po[x] for x in par.possible_agents]))
        assert jr == pytest.approx(np.mean(list(pr.values())), abs=1e-12)
        assert jterm == any(pterm.values()) and jtrunc == any(ptrunc.values())
        assert jinfo["cost"] == pytest.approx(sum(i["cost"] for i in pinfo.values()))
    with pytest.raises(ValueError, match="shape"):
        joint.step(np.zeros(n * 6 - 1, np.float32))
    with pytest.raises(ValueError, match="shape"):
        joint.step(np.zeros((n, 6), np.float32))


def test_gymnasium_make_truncates_at_max_episode_steps():
    env = gymnasium.make("ppc_marl/Formation-v2", max_cycles=10_000)
    policy = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        act, _ = policy.predict(obs)
        obs, _, term, trunc, _ = env.step(act)
        assert not term
        steps += 1
    assert steps == 500


def test_infos_have_fixed_keys_and_shapes():
    """The same keys and shapes at reset and at every step, for every agent (star_n5: the
    hub has 4 neighbours, the leaves 1); padding slots read as edges at zero error."""
    env = ppc_marl.parallel_env("star_n5")
    _, infos = env.reset(seed=0)
    n_slots = env.layout.n_slots

    def shapes(info):
        return {k: np.asarray(v).shape for k, v in info.items()}

    first = shapes(infos["agent_0"])
    assert first["xi_q"] == (n_slots, 3) and first["margin_p"] == (n_slots,)
    assert {f"reward_{t}" for t in TERMS} <= set(first)
    for k in range(5):
        for a, info in infos.items():
            assert shapes(info) == first, (k, a)
            assert all(np.asarray(v).dtype.kind in "biuf" for v in info.values())
            mask = np.asarray(info["slot_mask"])
            assert mask.sum() == len(env.scenario.graph.neighbours(env._index[a]))
            assert np.all(np.asarray(info["xi_p"])[~mask] == 0)
            assert np.all(np.asarray(info["margin_p"])[~mask] == 1)
            assert np.all(np.asarray(info["margin_q"])[~mask] == 1)
        _, _, _, _, infos = env.step(seeded_actions(env, k))


def test_gymnasium_make_vec_steps_the_joint_view():
    venv = gymnasium.make_vec("ppc_marl/Formation-v2", num_envs=2, vectorization_mode="sync")
    obs, infos = venv.reset(seed=3)
    assert obs.shape == (2, *venv.single_observation_space.shape)
    for _ in range(3):
        obs, rew, term, trunc, infos = venv.step(np.zeros((2, 24), np.float32))
    assert rew.shape == (2,) and np.isfinite(obs).all()
    venv.close()


@pytest.mark.parametrize("name", ppc_marl.scenario_names())
def test_every_shipped_scenario_has_the_same_observation_size(name):
    """formation_v2: one shared policy runs on every shipped team (zero-shot transfer)."""
    env = ppc_marl.parallel_env(name)
    assert env.layout.n_slots == ppc_marl.environments.options.DEFAULT_N_SLOTS == 4
    assert env.observation_space("agent_0").shape == (16 + 4 * 17,)
    obs, _ = env.reset(seed=3)
    degree = env.scenario.graph.degree
    for i, a in enumerate(env.possible_agents):
        mask = env.layout.split(obs[a])["mask"][:, 0]
        np.testing.assert_array_equal(mask, np.arange(4) < degree[i])
        slots = env.layout.split(obs[a])
        for name_, _w in ppc_marl.task.observation.SLOT_FIELDS:
            assert not slots[name_][int(degree[i]) :].any(), (a, name_)


def test_n_slots_option():
    env = ppc_marl.parallel_env("default", n_slots=6)
    assert env.layout.n_slots == 6 and env.observation_space("agent_0").shape == (16 + 6 * 17,)
    ppc = env.reset(seed=0)[0]
    ref = ppc_marl.parallel_env("default").reset(seed=0)[0]
    for a in ref:  # the extra slots are padding only
        np.testing.assert_array_equal(ppc[a][: ref[a].size], ref[a])
        assert not ppc[a][ref[a].size :].any()
    with pytest.raises(ValueError, match=r"n_slots must be >= the scenario's largest degree 4"):
        ppc_marl.parallel_env("star_n5", n_slots=3)
    with pytest.raises(TypeError, match="n_slots must be an integer"):
        ppc_marl.parallel_env("default", n_slots=2.5)
    # a tree of larger degree than the default gets as many slots as it needs
    wide = ppc_marl.parallel_env("star_n5", n_agents=7)
    assert wide.layout.n_slots == 6
