"""The stable-baselines3 shared-policy VecEnv (one entry per (copy, agent)).

The reference is always the single ParallelEnv (``ppc_marl.parallel_env``) seeded with
the copy's seed and driven by the same actions, SB3's own wrappers and algorithms, or
expectations derived by hand from the documented semantics; never an earlier run of
the vec env itself.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the rl extra (torch, stable-baselines3)")
pytest.importorskip("stable_baselines3", reason="the rl extra")

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecCheckNan, VecEnv, VecMonitor

import ppc_marl
from ppc_marl.rl.vec_env import SharedPolicyVecEnv
from ppc_marl.task.termination import REASONS, reason_name

SCN = "default"
N = 4  # agents in `default` (a chain 0-1-2-3)

# A constant action that tears copy `b`'s chain apart: agent_0 pushed to -x and agent_3
# to +x at the force limit (100 N on 1-2 kg); the end edges exceed the sensing range
# (sqrt(7) m, from at most 2.4 m) within a few control periods: a connectivity loss.
TEAR = np.zeros((N, 6), dtype=np.float32)
TEAR[0, 0] = -1.0
TEAR[N - 1, 0] = 1.0


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def stack(obs: dict, agents) -> np.ndarray:
    return np.stack([obs[a] for a in agents])


def reference_reset(seed: int, **kwargs):
    env = ppc_marl.parallel_env(SCN, **kwargs)
    obs, _ = env.reset(seed=seed)
    return env, obs


def rows(b: int) -> slice:
    return slice(b * N, (b + 1) * N)


def time_of(venv, obs_rows: np.ndarray) -> np.ndarray:
    return obs_rows[:, venv.layout.own["time"]].ravel()


# ---------------------------------------------------------------------------- layout
def test_public_name():
    """DESIGN.md's public contract: ``ppc_marl.SharedPolicyVecEnv("default", n_copies=...)``."""
    assert getattr(ppc_marl, "SharedPolicyVecEnv", None) is SharedPolicyVecEnv


def test_num_envs_and_spaces_match_the_parallel_env():
    venv = SharedPolicyVecEnv(SCN, n_copies=3)
    env = ppc_marl.parallel_env(SCN)
    assert venv.n_agents == N
    assert venv.num_envs == 3 * N
    for a in env.possible_agents:
        assert venv.observation_space == env.observation_space(a)
        assert venv.action_space == env.action_space(a)
    obs = venv.reset()
    assert obs.shape == (3 * N, env.observation_space("agent_0").shape[0])
    assert obs.dtype == np.float32


def test_first_observations_are_the_parallel_envs_with_seed_s_plus_b():
    """Entry b*N + i is agent i of copy b; copy b's first episode is reset(seed=s+b)."""
    s = 7
    venv = SharedPolicyVecEnv(SCN, n_copies=3, seed=s)
    obs = venv.reset()
    for b in range(3):
        env, ref = reference_reset(s + b)
        want = stack(ref, env.possible_agents)
        np.testing.assert_array_equal(obs[rows(b)], want, err_msg=f"copy {b} (seed {s + b})")


def test_seed_then_first_reset_matches_the_parallel_env():
    """``seed(s)`` before the very first ``reset()`` (how SB3 seeds a VecEnv)."""
    s = 21
    venv = SharedPolicyVecEnv(SCN, n_copies=2)
    venv.seed(s)
    obs = venv.reset()
    for b in range(2):
        env, ref = reference_reset(s + b)
        want = stack(ref, env.possible_agents)
        np.testing.assert_array_equal(obs[rows(b)], want, err_msg=f"copy {b} (seed {s + b})")


def test_whole_episode_under_ppc_equals_the_parallel_env():
    """Observations, rewards and the end of the episode, step by step, for every copy.

    The vec env is reset once before seeding so that this test checks stepping and
    autoreset even if the very first reset were off (that is the test above).
    """
    s, b_n = 11, 3
    venv = SharedPolicyVecEnv(SCN, n_copies=b_n)
    venv.reset()
    venv.seed(s)
    obs = venv.reset()
    vpol = ppc_marl.PPCPolicy(venv)
    envs, sobs, spols = [], [], []
    for b in range(b_n):
        env, o = reference_reset(s + b)
        envs.append(env)
        sobs.append(o)
        spols.append(ppc_marl.PPCPolicy(env))
        np.testing.assert_array_equal(obs[rows(b)], stack(o, env.possible_agents))
    agents = envs[0].possible_agents
    max_cycles = envs[0].max_cycles
    assert max_cycles == venv.max_cycles
    for k in range(1, max_cycles + 1):
        actions, _ = vpol.predict(obs)
        assert actions.shape == (b_n * N, 6)
        obs, rew, dones, infos = venv.step(actions)
        assert rew.dtype == np.float32 and rew.shape == (b_n * N,)
        for b, env in enumerate(envs):
            o, r, te, tr, _ = env.step(spols[b].act(sobs[b]))
            sobs[b] = o
            ref = stack(o, agents)
            ended = any(te.values()) or any(tr.values())
            assert bool(dones[rows(b)].all()) == ended, f"step {k}, copy {b}"
            assert bool(dones[rows(b)].any()) == ended, f"step {k}, copy {b}"
            want_r = [r[a] for a in agents]
            msg = f"step {k}, copy {b}"
            np.testing.assert_allclose(rew[rows(b)], want_r, rtol=1e-6, atol=1e-6, err_msg=msg)
            if ended:
                term = np.stack([infos[b * N + i]["terminal_observation"] for i in range(N)])
                np.testing.assert_array_equal(term, ref, err_msg=f"step {k}, copy {b}")
                time_limit = any(tr.values()) and not any(te.values())
                for i in range(N):
                    assert infos[b * N + i]["TimeLimit.truncated"] == time_limit
                assert (time_of(venv, obs[rows(b)]) == 0).all()
            else:
                np.testing.assert_array_equal(obs[rows(b)], ref, err_msg=f"step {k}, copy {b}")
        if dones.all():
            break
    # PPC holds `default` to the end: every copy is truncated at max_cycles
    assert k == max_cycles


ALL_REASONS = ("collision", "connectivity", "singularity", "envelope")


@pytest.mark.parametrize("terminate_on", [ALL_REASONS, ("envelope",), ()])
def test_random_episodes_and_autoresets_equal_the_parallel_envs(terminate_on):
    """Many short episodes per copy under random actions: every step's observations,
    rewards, costs, ends and reasons equal the single env's, whose unseeded ``reset()``
    continues its generator as a copy's autoreset continues the copy's stream."""
    s, b_n, steps = 30, 3, 120
    kw = {"terminate_on": terminate_on, "max_cycles": 25}
    venv = SharedPolicyVecEnv(SCN, n_copies=b_n, seed=s, **kw)
    obs = venv.reset()
    envs = []
    sobs = []
    for b in range(b_n):
        env, o = reference_reset(s + b, **kw)
        envs.append(env)
        sobs.append(o)
    agents = envs[0].possible_agents
    rng = np.random.default_rng(4)
    ends = 0
    for k in range(1, steps + 1):
        a = (rng.uniform(-1.5, 1.5, (b_n * N, 6))).astype(np.float32)  # some saturate
        obs, rew, dones, infos = venv.step(a)
        for b, env in enumerate(envs):
            o, r, te, tr, info = env.step({ag: a[b * N + i] for i, ag in enumerate(agents)})
            ended = any(te.values()) or any(tr.values())
            msg = f"step {k}, copy {b}"
            assert bool(dones[rows(b)].all()) == ended, msg
            want_r = [r[ag] for ag in agents]
            np.testing.assert_allclose(rew[rows(b)], want_r, rtol=1e-6, atol=1e-6, err_msg=msg)
            np.testing.assert_array_equal(venv.last_costs[b], [info[ag]["cost"] for ag in agents])
            want_sat = [info[ag]["saturated"] for ag in agents]
            np.testing.assert_array_equal(venv.last_saturated[b], want_sat)
            assert venv.last_reasons[b] == reason_name(info["agent_0"]["termination_code"]), msg
            if ended:
                ends += 1
                term = np.stack([infos[b * N + i]["terminal_observation"] for i in range(N)])
                np.testing.assert_array_equal(term, stack(o, agents), err_msg=msg)
                assert infos[b * N]["termination_reason"] == reason_name(
                    info["agent_0"]["termination_code"]
                )
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[rows(b)], stack(o, agents), err_msg=msg)
            sobs[b] = o
    assert ends >= 2 * b_n, ends  # several autoresets per copy were exercised


OPTIONS = {"observe_position": True, "team_reward": True, "obs_dtype": np.float64}


@pytest.mark.parametrize(
    ("name", "options"),
    [("paper_n4", {}), ("star_n5", {}), ("default", OPTIONS)],
    ids=["paper_n4", "star_n5", "default_position_team_float64"],
)
def test_other_scenarios_step_and_autoreset_as_the_parallel_env(name, options):
    """A scenario with a given formation (paper_n4), one with degree-4 slots (star_n5)
    and the other observation/reward options: observations, rewards and ends over
    several autoresets."""
    s, b_n = 2, 2
    kw = {"max_cycles": 8, **options}
    venv = ppc_marl.FormationBatchEnv(name, n_copies=b_n, seed=s, **kw)
    obs = venv.reset()
    n = venv.n_agents
    envs, refs = [], []
    for b in range(b_n):
        env = ppc_marl.parallel_env(name, **kw)
        refs.append(env.reset(seed=s + b)[0])
        envs.append(env)
    agents = envs[0].possible_agents
    rng = np.random.default_rng(1)
    for k in range(20):
        a = rng.uniform(-0.3, 0.3, (b_n * n, 6)).astype(np.float32)
        obs, rew, dones, _ = venv.step(a)
        for b, env in enumerate(envs):
            o, r, te, tr, _ = env.step({ag: a[b * n + i] for i, ag in enumerate(agents)})
            ended = any(te.values()) or any(tr.values())
            assert bool(dones[b * n : (b + 1) * n].all()) == ended, (k, b)
            want_r = [r[ag] for ag in agents]
            np.testing.assert_allclose(rew[b * n : (b + 1) * n], want_r, rtol=1e-6, atol=1e-6)
            if ended:
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[b * n : (b + 1) * n], stack(o, agents))


def test_batch_env_is_the_vec_env_without_sb3():
    """``FormationBatchEnv`` steps exactly as ``SharedPolicyVecEnv`` (same class body), and
    a process using it never imports stable-baselines3 or torch."""
    a_env = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=3)
    v_env = SharedPolicyVecEnv(SCN, n_copies=2, seed=3)
    assert not isinstance(a_env, VecEnv) and isinstance(v_env, VecEnv)
    assert a_env.num_envs == v_env.num_envs and a_env.observation_space == v_env.observation_space
    np.testing.assert_array_equal(a_env.reset(), v_env.reset())
    rng = np.random.default_rng(0)
    for _ in range(30):
        act = rng.uniform(-1, 1, (a_env.num_envs, 6)).astype(np.float32)
        for x, y in zip(a_env.step(act)[:3], v_env.step(act)[:3], strict=True):
            np.testing.assert_array_equal(x, y)
    code = (
        "import sys, numpy as np, ppc_marl\n"
        "v = ppc_marl.FormationBatchEnv('default', n_copies=2, seed=0)\n"
        "v.reset(); v.step(np.zeros((v.num_envs, 6), np.float32))\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


# ---------------------------------------------------------------------------- autoreset
def _run_with_tear(s: int, tear_copy: int | None, steps: int, autoreset: bool = True):
    """PPC on every copy except ``tear_copy`` (TEAR there); the per-step outputs."""
    venv = SharedPolicyVecEnv(SCN, n_copies=3, autoreset=autoreset)
    venv.reset()
    venv.seed(s)
    obs = venv.reset()
    pol = ppc_marl.PPCPolicy(venv)
    out = [(obs, None, None, None, venv.engine.state.x.copy())]
    for _ in range(steps):
        a, _ = pol.predict(obs)
        if tear_copy is not None:
            a[rows(tear_copy)] = TEAR
        obs, rew, dones, infos = venv.step(a)
        out.append((obs, rew, dones, infos, venv.engine.state.x.copy()))
    return venv, out


def test_autoreset_of_one_finished_copy():
    s, torn, steps = 3, 1, 30
    venv, run = _run_with_tear(s, torn, steps)
    # the single-env reference of the torn copy under the same constant action
    env, o = reference_reset(s + torn)
    agents = env.possible_agents
    end = None
    for k in range(1, steps + 1):
        o, _, te, tr, info = env.step({a: TEAR[i] for i, a in enumerate(agents)})
        if any(te.values()) or any(tr.values()):
            end = k
            break
    assert end is not None and any(te.values()), "the reference copy did not terminate"
    assert end < steps
    reason = reason_name(info["agent_0"]["termination_code"])
    for k in range(1, end):
        assert not run[k][2].any(), f"step {k}: nothing should be done yet"
    obs, _, dones, infos, _ = run[end]
    assert dones[rows(torn)].all()
    assert not dones[: torn * N].any() and not dones[(torn + 1) * N :].any()
    term = np.stack([infos[torn * N + i]["terminal_observation"] for i in range(N)])
    np.testing.assert_array_equal(term, stack(o, agents))
    assert np.isfinite(term).all()
    assert not np.array_equal(term, obs[rows(torn)])
    for i in range(N):
        info_e = infos[torn * N + i]
        assert info_e["TimeLimit.truncated"] is False
        assert info_e["termination_reason"] == reason
    for e in range(3 * N):
        if e // N != torn:
            assert "terminal_observation" not in infos[e]
    # the returned observation is a new episode's first one (time 0) ...
    assert (time_of(venv, obs[rows(torn)]) == 0).all()
    assert (time_of(venv, obs[: torn * N]) > 0).all()
    # ... and the copy goes on: the next step is at time one control period
    nxt = run[end + 1][0]
    period = venv.scenario.control_period
    np.testing.assert_allclose(time_of(venv, nxt[rows(torn)]), period, rtol=1e-6)

    # the other copies are exactly those of a run in which nobody was torn
    _, calm = _run_with_tear(s, None, steps)
    others = [b for b in range(3) if b != torn]
    for k in range(steps + 1):
        for b in others:
            msg = f"step {k}, copy {b}"
            np.testing.assert_array_equal(run[k][0][rows(b)], calm[k][0][rows(b)], err_msg=msg)
            if k:
                np.testing.assert_array_equal(run[k][1][rows(b)], calm[k][1][rows(b)])


def test_truncation_at_max_cycles():
    venv = SharedPolicyVecEnv(SCN, n_copies=2, seed=0, max_cycles=5)
    obs = venv.reset()
    pol = ppc_marl.PPCPolicy(venv)
    for k in range(1, 6):
        obs, _, dones, infos = venv.step(pol.predict(obs)[0])
        if k < 5:
            assert not dones.any(), f"step {k}"
    assert dones.shape == (2 * N,) and dones.all()
    for e in range(2 * N):
        assert infos[e]["TimeLimit.truncated"] is True
        assert np.isfinite(infos[e]["terminal_observation"]).all()
        t_end = infos[e]["terminal_observation"][venv.layout.own["time"]]
        np.testing.assert_allclose(t_end, 5 * venv.scenario.control_period, rtol=1e-6)
    assert (time_of(venv, obs) == 0).all()


# ---------------------------------------------------------------------------- seeding
def test_copies_get_distinct_seeds_and_formations():
    s = 100
    venv = SharedPolicyVecEnv(SCN, n_copies=3)
    seeds = venv.seed(s)
    assert len(seeds) == 3 * N
    for e, v in enumerate(seeds):
        assert v == s + e // N
    first = venv.reset()
    for b in range(3):
        for c in range(b + 1, 3):
            assert not np.array_equal(first[rows(b)], first[rows(c)])
    # reseeding reproduces the first observations (and they are the references')
    venv.seed(s)
    again = venv.reset()
    np.testing.assert_array_equal(again, first)
    for b in range(3):
        env, ref = reference_reset(s + b)
        np.testing.assert_array_equal(again[rows(b)], stack(ref, env.possible_agents))


# ---------------------------------------------------------------------------- SB3
def test_vec_check_nan_and_vec_monitor_over_random_episodes():
    venv = SharedPolicyVecEnv(SCN, n_copies=2, seed=5, max_cycles=40)
    wrapped = VecCheckNan(VecMonitor(venv), raise_exception=True)
    obs = wrapped.reset()
    rng = np.random.default_rng(0)
    episodes = np.zeros(wrapped.num_envs, int)
    for _ in range(400):
        a = rng.uniform(-1, 1, (wrapped.num_envs, 6)).astype(np.float32)
        obs, rew, dones, infos = wrapped.step(a)
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        for e in np.flatnonzero(dones):
            ep = infos[e]["episode"]  # VecMonitor's record
            assert 1 <= ep["l"] <= 40
            episodes[e] += 1
        if (episodes >= 2).all():
            break
    assert (episodes >= 2).all(), episodes


def test_ppo_learns_on_the_vec_env():
    venv = SharedPolicyVecEnv(SCN, n_copies=2, seed=0, max_cycles=20)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=32,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [16, 16]},
    )
    model.learn(64)
    assert model.num_timesteps >= 64
    a, _ = model.predict(venv.reset(), deterministic=True)
    assert a.shape == (venv.num_envs, 6)


# ---------------------------------------------------------------------------- bad input
def test_bad_actions_raise_and_leave_the_state_unchanged():
    venv = SharedPolicyVecEnv(SCN, n_copies=2, seed=1)
    clean = SharedPolicyVecEnv(SCN, n_copies=2, seed=1)
    obs = venv.reset()
    clean.reset()
    x0 = venv.engine.state.x.copy()
    good = np.zeros((venv.num_envs, 6), np.float32)
    with pytest.raises(ValueError, match=r"shape"):
        venv.step(np.zeros((venv.num_envs, 5), np.float32))
    with pytest.raises(ValueError, match=r"shape"):
        venv.step(np.zeros((venv.num_envs - 1, 6), np.float32))
    np.testing.assert_array_equal(venv.engine.state.x, x0)
    for e, val in ((6, np.nan), (1, np.inf)):
        bad = good.copy()
        bad[e, 2] = val
        with pytest.raises(ValueError) as exc:
            venv.step(bad)
        msg = str(exc.value)
        assert f"entry {e}" in msg and f"copy {e // N}" in msg and f"agent_{e % N}" in msg
        np.testing.assert_array_equal(venv.engine.state.x, x0)
    np.testing.assert_array_equal(venv.engine.state.periods, 0)
    # nothing half-applied: the next valid step equals a clean env's
    o1, r1, d1, _ = venv.step(good)
    o2, r2, d2, _ = clean.step(good)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    assert not np.array_equal(o1, obs)


def test_without_autoreset_a_finished_copy_stays_frozen():
    torn, steps = 0, 25
    venv, run = _run_with_tear(9, torn, steps, autoreset=False)
    end = next(k for k in range(1, steps + 1) if run[k][2][rows(torn)].all())
    assert end < steps - 3
    x_end = run[end][4][torn]
    obs_end = run[end][0][rows(torn)]
    assert not (time_of(venv, obs_end) == 0).any()  # not reset
    for k in range(end + 1, steps + 1):
        obs, rew, dones, infos, x = run[k]
        assert dones[rows(torn)].all(), f"step {k}"
        assert not dones[N:].any(), f"step {k}"
        np.testing.assert_array_equal(rew[rows(torn)], 0.0)
        np.testing.assert_array_equal(x[torn], x_end)
        np.testing.assert_array_equal(obs[rows(torn)], obs_end)
        assert not np.array_equal(x[1:], run[k - 1][4][1:])  # the others go on
        assert "terminal_observation" not in infos[torn * N]


def test_unseeded_reset_continues_each_copys_stream_like_the_single_env():
    # gust noise is drawn in blocks; a reset must rewind each generator to the rows used
    venv = SharedPolicyVecEnv("default", n_copies=3, seed=5)
    env = ppc_marl.parallel_env("default")
    obs = venv.reset()
    obs1, _ = env.reset(seed=6)  # copy 1
    pol, pol1 = ppc_marl.PPCPolicy(venv), ppc_marl.PPCPolicy(env)
    for _ in range(40):  # not a multiple of the noise block
        obs, *_ = venv.step(pol.predict(obs)[0])
        obs1, *_ = env.step(pol1.act(obs1))
    obs = venv.reset()
    obs1, _ = env.reset()
    for _ in range(50):
        np.testing.assert_array_equal(obs[4:8], np.stack([obs1[a] for a in env.possible_agents]))
        obs, *_ = venv.step(pol.predict(obs)[0])
        obs1, *_ = env.step(pol1.act(obs1))


# ---------------------------------------------------------------------------- action dtypes
@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.longdouble, np.int64])
def test_actions_of_any_real_dtype_equal_their_float64_values(dtype):
    rng = np.random.default_rng(2)
    venv = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=4)
    ref = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=4)
    venv.reset()
    ref.reset()
    for k in range(6):
        a = rng.uniform(-1.3, 1.3, (venv.num_envs, 6)).astype(dtype)  # some saturate
        got, want = venv.step(a), ref.step(a.astype(np.float64))
        for x, y in zip(got[:3], want[:3], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"step {k}")
        np.testing.assert_array_equal(venv.last_u, ref.last_u)
        np.testing.assert_array_equal(venv.engine.state.x, ref.engine.state.x)


# ---------------------------------------------------------------------------- step_async
def test_step_async_before_reset_raises():
    venv = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step_async(np.zeros((venv.num_envs, 6), np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((venv.num_envs, 6), np.float32))
    with pytest.raises(RuntimeError):
        venv.step_wait()
    # and the env is still fine: the first reset is the seeded one
    obs = venv.reset()
    for b in range(2):
        env, ref = reference_reset(b)
        np.testing.assert_array_equal(obs[rows(b)], stack(ref, env.possible_agents))


def test_reset_discards_a_pending_step_async():
    venv = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=6)
    twin = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=6)
    venv.reset()
    twin.reset()
    pending = np.full((venv.num_envs, 6), 0.9, np.float32)
    venv.step_async(pending)
    obs = venv.reset()
    np.testing.assert_array_equal(obs, twin.reset())
    with pytest.raises(RuntimeError):
        venv.step_wait()  # nothing pending anymore
    # the next step is the given one, from the new episodes' start
    a = np.random.default_rng(0).uniform(-0.5, 0.5, (venv.num_envs, 6)).astype(np.float32)
    for x, y in zip(venv.step(a)[:3], twin.step(a)[:3], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(venv.engine.state.x, twin.engine.state.x)


# ---------------------------------------------------------------------------- set_attr
def test_set_attr_max_cycles_is_honoured_and_nothing_else_is_settable():
    venv = SharedPolicyVecEnv(SCN, n_copies=2, seed=0)
    venv.set_attr("max_cycles", 3)
    assert venv.max_cycles == 3
    assert venv.get_attr("max_cycles") == [3] * venv.num_envs
    obs = venv.reset()
    pol = ppc_marl.PPCPolicy(venv)
    for episode in range(2):  # every episode, autoresets included
        for k in range(1, 4):
            obs, _, dones, infos = venv.step(pol.predict(obs)[0])
            assert dones.all() == (k == 3) and dones.any() == (k == 3), (episode, k)
        for e in range(venv.num_envs):
            assert infos[e]["TimeLimit.truncated"] is True
            t_end = infos[e]["terminal_observation"][venv.layout.own["time"]]
            np.testing.assert_allclose(t_end, 3 * venv.scenario.control_period, rtol=1e-6)
        assert (time_of(venv, obs) == 0).all()
    with pytest.raises(ValueError, match="max_cycles"):
        venv.set_attr("max_cycles", 0)
    for name, value in (("render_mode", "human"), ("scenario", None), ("foo", 1)):
        with pytest.raises(AttributeError, match=name):
            venv.set_attr(name, value)
    assert venv.max_cycles == 3 and venv.render_mode is None
    assert not hasattr(venv, "foo")


# ---------------------------------------------------------------------------- divergence
UNBOUNDED = {"force_max": float("inf"), "torque_max": float("inf")}


def _degrees(scn) -> np.ndarray:
    return np.array([len(scn.graph.neighbours(i)) for i in range(scn.n_agents)])


@pytest.mark.parametrize("autoreset", [True, False])
def test_a_diverged_copy_ends_alone_as_a_failure(autoreset):
    """Actions of 1e200 N on unbounded actuators make copy 1's state overflow at step 3:
    that copy ends "diverged" (every edge flagged, cost >= 1, the single env's rewards,
    zero terminal observations), the other copies are exactly an undisturbed run's."""
    s, b_n, torn, k_div, steps = 3, 3, 1, 3, 8
    kw = {"autoreset": autoreset, **UNBOUNDED}
    venv = ppc_marl.FormationBatchEnv(SCN, n_copies=b_n, seed=s, **kw)
    calm = ppc_marl.FormationBatchEnv(SCN, n_copies=b_n, seed=s, **kw)
    env, o = reference_reset(s + torn, **UNBOUNDED)
    agents = env.possible_agents
    obs = venv.reset()
    calm.reset()
    np.testing.assert_array_equal(obs[rows(torn)], stack(o, agents))
    others = [b for b in range(b_n) if b != torn]
    deg = _degrees(venv.scenario)
    rng = np.random.default_rng(5)
    for k in range(1, steps + 1):
        a = rng.uniform(-3.0, 3.0, (venv.num_envs, 6))  # [N, N m]: a gentle push
        bad = a.copy()
        if k == k_div:
            bad[rows(torn)] = 1e200
        obs, rew, dones, infos = venv.step(bad)
        c_obs, c_rew, c_dones, _ = calm.step(a)
        msg = f"step {k}"
        bad_copies = sorted({int(e) // N for e in np.flatnonzero(~np.isfinite(obs).all(axis=1))})
        assert not bad_copies, f"{msg}: non-finite observations of copies {bad_copies}"
        assert np.isfinite(rew).all(), msg
        for b in others:
            np.testing.assert_array_equal(obs[rows(b)], c_obs[rows(b)], err_msg=msg)
            np.testing.assert_array_equal(rew[rows(b)], c_rew[rows(b)], err_msg=msg)
            np.testing.assert_array_equal(dones[rows(b)], c_dones[rows(b)], err_msg=msg)
            np.testing.assert_array_equal(venv.engine.state.x[b], calm.engine.state.x[b])
            assert venv.last_reasons[b] is None
        if k < k_div:
            o, r, _, _, _ = env.step({ag: bad[torn * N + i] for i, ag in enumerate(agents)})
            np.testing.assert_array_equal(obs[rows(torn)], stack(o, agents), err_msg=msg)
        elif k == k_div:
            o, r, te, _, info = env.step({ag: bad[torn * N + i] for i, ag in enumerate(agents)})
            assert reason_name(info["agent_0"]["termination_code"]) == "diverged" and all(
                te.values()
            )
            assert dones[rows(torn)].all()
            assert venv.last_reasons[torn] == "diverged"
            assert venv.last_reason_codes[torn] == REASONS.index("diverged")
            assert venv.last_terminated[torn] and venv.last_done[torn]
            np.testing.assert_array_equal(venv.last_flags[torn], 1.0)  # every edge, every flag
            np.testing.assert_array_equal(venv.last_costs[torn], 3 * deg)
            assert (venv.last_costs[torn] >= 1).all()
            np.testing.assert_array_equal(rew[rows(torn)], np.float32([r[ag] for ag in agents]))
            for i, ag in enumerate(agents):
                info_e = infos[torn * N + i]
                assert info_e["termination_reason"] == "diverged"
                assert info_e["TimeLimit.truncated"] is False
                assert info_e["cost"] == info[ag]["cost"] == 3 * deg[i]
                np.testing.assert_array_equal(info_e["terminal_observation"], 0.0)
                np.testing.assert_array_equal(info_e["terminal_observation"], o[ag])
            if autoreset:  # a new episode, continuing the copy's stream
                o, _ = env.reset()
                np.testing.assert_array_equal(obs[rows(torn)], stack(o, agents))
                assert (time_of(venv, obs[rows(torn)]) == 0).all()
            else:
                np.testing.assert_array_equal(obs[rows(torn)], 0.0)
        elif autoreset:
            o, r, _, _, _ = env.step({ag: bad[torn * N + i] for i, ag in enumerate(agents)})
            assert not dones[rows(torn)].any(), msg
            np.testing.assert_array_equal(obs[rows(torn)], stack(o, agents), err_msg=msg)
        else:  # frozen: still done, zero reward, the (zero) terminal observation
            assert dones[rows(torn)].all(), msg
            np.testing.assert_array_equal(rew[rows(torn)], 0.0, err_msg=msg)
            np.testing.assert_array_equal(obs[rows(torn)], 0.0, err_msg=msg)
