"""Judging any policy (issue 15): ``ppc_marl.evaluate`` on every form a policy can take,
its report (violations, worst episodes, files), ``compare``, its errors and the command line.

Each test checks the judge against a truth of its own: PPC's report for a callable that
delegates to PPC, one form of a policy against another, the single ParallelEnv stepped by
hand (termination step, per-step envelope flags and margins, positions in the engine's
state), the files read back, hand-built expectations. Episodes are few and short
(``max_cycles``) wherever their length does not change what is tested.
"""

from __future__ import annotations

import csv
import json
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

import ppc_marl
from ppc_marl.cli import main as cli_main
from ppc_marl.core.records import X_P
from ppc_marl.environments.batch import FormationBatchEnv
from ppc_marl.evaluation import COLUMNS, resolve_policy
from ppc_marl.evaluation.policy_spec import ANALYTIC
from ppc_marl.task.termination import reason_name

SCN = ppc_marl.load_scenario("default")
N = SCN.n_agents
T = SCN.control_period
LAYOUT = ppc_marl.parallel_env("default").layout
OBS_SIZE = ppc_marl.parallel_env("default").observation_space("agent_0").shape[0]
AGENTS = [f"agent_{i}" for i in range(N)]
CYCLES = 40  # 0.8 s episodes where the length does not matter
EPS = 1e-9  # event times are sums of physics steps: float rounding only


def _edge(a: int, b: int) -> int:
    """The index of the edge joining agents a and b in the scenario's edge list."""
    (k,) = [k for k, e in enumerate(SCN.edges.tolist()) if set(e) == {a, b}]
    return k


def _assert_same_report(got, want) -> None:
    """Same seeds, summary, episode rows and violations; ``policy`` and ``kind`` aside."""
    assert got.seeds == want.seeds and got.scenario == want.scenario
    drop = ("policy", "kind")
    assert {k: v for k, v in got.summary.items() if k != "kind"} == {
        k: v for k, v in want.summary.items() if k != "kind"
    }
    assert len(got.episodes) == len(want.episodes)
    for g, w in zip(got.episodes, want.episodes, strict=True):
        assert {k: v for k, v in g.items() if k not in drop} == {
            k: v for k, v in w.items() if k not in drop
        }, f"seed {w['seed']}"
    assert got.violations == want.violations


# ------------------------------------------------------------------ a: PPC by delegation
@pytest.mark.parametrize("period", [SCN.control_period, 0.07])
def test_a_callable_delegating_to_ppc_gets_ppcs_report(period):
    """Dict form, one episode at a time, against the batched ``"ppc"``; at 70 ms PPC
    leaves envelopes, so the violations are compared too."""
    scn = SCN.replace(control_period=period)
    ppc = ppc_marl.PPCPolicy(ppc_marl.parallel_env(scn))
    seen = []

    def mine(obs):
        seen.append(list(obs))
        return ppc.act(obs)

    rep = ppc_marl.evaluate(mine, scn, episodes=4, seed=0, max_cycles=CYCLES)
    ref = ppc_marl.evaluate("ppc", scn, episodes=4, seed=0, max_cycles=CYCLES)
    assert (rep.policy, rep.kind) == ("mine", "dict")
    assert (ref.policy, ref.kind) == ("ppc", "analytic")
    _assert_same_report(rep, ref)
    # one call per step of every episode, each with every agent's observation
    assert len(seen) == sum(r["steps"] for r in ref.episodes)
    assert all(keys == AGENTS for keys in seen)
    if period == SCN.control_period:
        assert ref.summary["envelopes_held"] == 1.0 and ref.violations == []
    else:
        assert 0 < ref.summary["envelopes_held"] < 1.0 and ref.violations


# ------------------------------------------------------------- b: batched == dict form
def _damper(rows: np.ndarray) -> np.ndarray:
    """A hand-written controller on the rows (R, size): damp the velocity, pull each
    edge toward its desired length, damp the body rates (elementwise: exact per row)."""
    f = LAYOUT.split(rows)
    pull = (f["mask"] * f["xi_p"] * f["rel_p"]).sum(axis=-2)  # (R, 3)
    force = -0.3 * f["v"] - 0.2 * pull
    torque = -0.2 * f["omega"]
    return np.concatenate([force, torque], axis=-1)


def _damper_dict(obs: dict) -> dict:
    return {a: _damper(o[None])[0] for a, o in obs.items()}


class _DamperAct:
    def act(self, obs):
        return _damper_dict(obs)


class _DamperPredict:
    def predict(self, obs, deterministic=True):
        return _damper(obs), None


def _damper_batched_attr(rows):
    return _damper(rows)


_damper_batched_attr.batched = True

FORMS = {
    "batched=True": (_damper, {"batched": True}, "batched"),
    "batched attribute": (_damper_batched_attr, {}, "batched"),
    "predict object": (_DamperPredict(), {}, "batched"),
    "act object": (_DamperAct(), {}, "dict"),
}


@pytest.mark.parametrize("form", list(FORMS))
def test_batched_and_dict_forms_of_one_policy_give_identical_reports(form):
    policy, kw, kind = FORMS[form]
    shapes = []

    def dict_form(obs):
        shapes.append(len(obs))
        return _damper_dict(obs)

    opts = {"episodes": 3, "seed": 7, "max_cycles": CYCLES}
    ref = ppc_marl.evaluate(dict_form, "default", **opts)
    rep = ppc_marl.evaluate(policy, "default", **kw, **opts)
    assert ref.kind == "dict" and rep.kind == kind
    _assert_same_report(rep, ref)
    assert set(shapes) == {N}
    assert ref.summary["integral_u2"] > 0  # it acted
    if kind == "batched":  # all copies in one call: rows of 3 copies x N agents
        seen = []

        def spy(rows):
            seen.append(rows.shape)
            return _damper(rows)

        ppc_marl.evaluate(spy, "default", batched=True, **opts)
        assert seen[0] == (3 * N, OBS_SIZE)


# ------------------------------------------------------------- c: a collision, located
PUSHER, TARGET = 3, 2  # agent_3 (an end of the chain) rams agent_2, its only neighbour


def _ram(obs: dict) -> dict:
    """agent_3 at full force toward agent_2 (``rel_p = p_3 - p_2`` of its slot); others idle."""
    k = SCN.graph.neighbours(PUSHER).index(TARGET)
    rel = np.asarray(obs[f"agent_{PUSHER}"][LAYOUT.slot(k, "rel_p")], float)
    out = {a: np.zeros(6) for a in obs}
    out[f"agent_{PUSHER}"][:3] = -rel / np.linalg.norm(rel)
    return out


def _by_hand(seed: int, policy=_ram, cycles=CYCLES) -> dict:
    """The episode in the single ParallelEnv: terminating step and reason, first step with
    the pushed edge's envelope left, distances from the engine's state, margins."""
    env = ppc_marl.parallel_env("default", max_cycles=cycles)
    obs, _ = env.reset(seed=seed)
    p = env.engine.state.x[0, :, X_P : X_P + 3]
    # the policy reads what it means to: rel_p of agent_3's slot is p_3 - p_2
    k = SCN.graph.neighbours(PUSHER).index(TARGET)
    np.testing.assert_allclose(
        obs[f"agent_{PUSHER}"][LAYOUT.slot(k, "rel_p")], p[PUSHER] - p[TARGET], atol=1e-5
    )
    dist = [np.linalg.norm(p[PUSHER] - p[TARGET])]
    first_exit, margins, step, reason = None, [], 0, None
    while env.agents:
        obs, _, _, _, infos = env.step(policy(obs))
        step += 1
        p = env.engine.state.x[0, :, X_P : X_P + 3]
        dist.append(np.linalg.norm(p[PUSHER] - p[TARGET]))
        info = infos[f"agent_{PUSHER}"]
        margins.append(float(info["margin_p"][k]))
        if first_exit is None and info["envelope_violated"]:
            first_exit = step
        reason = reason_name(info["termination_code"])
    return {
        "steps": step,
        "reason": reason,
        "first_exit": first_exit,
        "dist": dist,
        "margins": margins,
    }


def test_a_policy_ramming_its_neighbour_is_reported_with_the_collision_located():
    edge, pair = _edge(PUSHER, TARGET), (TARGET, PUSHER)
    assert tuple(SCN.edges[edge]) == pair
    d_col = float(SCN.d_col[edge])
    seeds = [0, 1, 2]
    rep = ppc_marl.evaluate(_ram, "default", episodes=len(seeds), seed=seeds[0], max_cycles=CYCLES)
    for row in rep.episodes:
        s = row["seed"]
        truth = _by_hand(s)
        k = truth["steps"]
        assert truth["reason"] == "collision" and k < CYCLES, f"seed {s}"
        assert row["collision"] is True and row["envelopes_held"] is False
        assert row["connectivity_loss"] is False and row["steps"] == k
        events = rep.violations_of(s)
        # nothing happens on the other edges: they idle for < 0.3 s
        assert {v["edge"] for v in events} == {edge}, events
        assert all(v["agents"] == pair for v in events)
        (coll,) = [v for v in events if v["kind"] == "collision"]
        # the collision lies in the terminating period, where the distance crosses d_col
        assert (k - 1) * T - EPS < coll["time"] <= k * T + EPS, (coll, k)
        assert truth["dist"][k - 1] > d_col >= truth["dist"][k]
        # the closest approach is the last state (they close until the end)
        assert coll["distance"] == pytest.approx(truth["dist"][k], rel=1e-9)
        # the first envelope exit: the same edge, distance level, no later than the collision,
        # in the first period the ParallelEnv flags agent_3's edge as left
        exits = [v for v in events if v["kind"] == "envelope"]
        first = min(exits, key=lambda v: v["time"])
        assert first["edge"] == edge and first["level"] == "p"
        assert first["time"] <= coll["time"]
        j = truth["first_exit"]
        assert j is not None and (j - 1) * T - EPS < first["time"] <= j * T + EPS
        # its margin is the smallest the ParallelEnv saw on that edge, and negative
        assert first["margin"] == pytest.approx(min(truth["margins"]), rel=1e-9, abs=1e-12)
        assert first["margin"] <= 0 and row["min_margin"] <= first["margin"]
    assert rep.summary["collision"] == 1.0 and rep.summary["envelopes_held"] == 0.0


# ------------------------------------------------------------------ d: one SB3 model, 3 ways
def test_an_sb3_model_as_object_zip_and_run_folder_gives_identical_reports(tmp_path):
    torch = pytest.importorskip("torch", reason="the rl extra (torch, stable-baselines3)")
    pytest.importorskip("stable_baselines3", reason="the rl extra")
    yaml = pytest.importorskip("yaml", reason="the rl extra")
    from stable_baselines3 import PPO

    from ppc_marl.rl.vec_env import SharedPolicyVecEnv

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the judge's worker processes
    try:
        venv = SharedPolicyVecEnv("default", n_copies=1, seed=0, max_cycles=20)
        hyper = {"n_steps": 32, "batch_size": 64, "n_epochs": 1}
        net = {"net_arch": [16, 16]}
        model = PPO("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs=net, **hyper)
        model.learn(total_timesteps=128)  # one rollout of 4 agents x 32 steps
        run = tmp_path / "tiny_ppo"
        run.mkdir()
        model.save(run / "model.zip")
        config = {  # as `ppc-marl train` writes it
            "name": "tiny_ppo",
            "algo": "ppo",
            "scenario": "default",
            "seed": 0,
            "n_copies": 1,
            "total_timesteps": 128,
            "policy_kwargs": net,
            "hyperparameters": hyper,
            "trained_timesteps": int(model.num_timesteps),
            "wall_seconds": 1.0,
            "command": "test",
        }
        (run / "config.yaml").write_text(yaml.safe_dump(config))

        opts = {"episodes": 3, "seed": 2, "max_cycles": CYCLES}
        as_object = ppc_marl.evaluate(model, "default", **opts)
        as_zip = ppc_marl.evaluate(run / "model.zip", "default", **opts)
        as_folder = ppc_marl.evaluate(str(run), "default", **opts)
        # loading a model caps torch's threads but never raises them: side by side, the
        # judge's workers would oversubscribe the cores
        threads_while_judging = torch.get_num_threads()
    finally:
        torch.set_num_threads(threads)
    assert threads_while_judging == 1
    assert as_object.kind == "sb3" and as_zip.kind == as_folder.kind == "ppo"
    assert as_folder.policy == as_zip.policy == "tiny_ppo"
    _assert_same_report(as_zip, as_object)
    _assert_same_report(as_folder, as_object)
    # the model acted (not a zero policy), in seeded episodes of the asked length
    assert [r["seed"] for r in as_object.episodes] == [2, 3, 4]
    assert as_object.summary["integral_u2"] > 0
    assert all(1 <= r["steps"] <= CYCLES for r in as_object.episodes)


# ------------------------------------------------------------------ e: bad policies
class _FakeModel:
    """SB3-shaped: ``predict``, ``observation_space``, ``action_space``."""

    def __init__(self, obs_shape, act_shape):
        self.observation_space = spaces.Box(-np.inf, np.inf, obs_shape, np.float32)
        self.action_space = spaces.Box(-1, 1, act_shape, np.float32)
        self.calls = 0

    def predict(self, obs, deterministic=True):
        self.calls += 1
        return np.zeros((obs.shape[0], self.action_space.shape[0]), np.float32), None


@pytest.fixture
def env_steps(monkeypatch):
    """Counts the batched env's steps (every judged step goes through one)."""
    count = [0]
    original = FormationBatchEnv.step

    def step(self, actions):
        count[0] += 1
        return original(self, actions)

    monkeypatch.setattr(FormationBatchEnv, "step", step)
    return count


def test_a_model_of_the_wrong_observation_size_is_refused_before_acting(env_steps):
    fake = _FakeModel((OBS_SIZE + 3,), (6,))
    want = (
        rf"'_FakeModel' expects observations of shape \({OBS_SIZE + 3},\); "
        rf"this scenario gives \({OBS_SIZE},\) per agent"
    )
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(fake, "default", episodes=2)
    assert fake.calls == 0 and env_steps[0] == 0
    fake = _FakeModel((OBS_SIZE,), (3,))
    with pytest.raises(ppc_marl.PolicyError, match=r"actions of shape \(3,\).*needs \(6,\)"):
        ppc_marl.evaluate(fake, "default", episodes=2)
    assert fake.calls == 0 and env_steps[0] == 0


def test_fewer_slots_are_the_first_slots_of_the_padded_observation():
    """What narrowed_to relies on: on the chain (largest degree 2) the 2-slot observation
    is the first entries of the default (4-slot) one, at reset and along an episode."""
    wide, tight = ppc_marl.parallel_env("default"), ppc_marl.parallel_env("default", n_slots=2)
    assert (wide.layout.size, tight.layout.size) == (16 + 4 * 17, 16 + 2 * 17)
    (ow, _), (ot, _) = wide.reset(seed=3), tight.reset(seed=3)
    pol = ppc_marl.PPCPolicy(wide)
    for _ in range(5):
        for a in wide.agents:
            np.testing.assert_array_equal(ow[a][: tight.layout.size], ot[a])
            assert not ow[a][tight.layout.size :].any()  # the padding is all zero
        act = pol.act(ow)
        ow, *_ = wide.step(act)
        ot, *_ = tight.step(act)


def test_an_actor_with_fewer_slots_is_judged_on_its_first_slots(tmp_path):
    """A 2-slot numpy actor (as BenchMARL's task trains it) judged on the default 4-slot
    env gets the report it gets on an env with exactly 2 slots; a team with a hub of
    more neighbours than it has slots is refused by name."""
    rng = np.random.default_rng(0)
    size = 16 + 2 * 17
    weights = {"w0": 0.1 * rng.normal(size=(8, size)), "b0": np.zeros(8)}
    weights |= {"w1": 0.1 * rng.normal(size=(12, 8)), "b1": np.zeros(12)}
    np.savez(tmp_path / "actor.npz", **weights)
    opts = {"episodes": 2, "seed": 5, "max_cycles": CYCLES}
    rep = ppc_marl.evaluate(str(tmp_path), "default", **opts)
    tight = ppc_marl.evaluate(str(tmp_path), "default", n_slots=2, **opts)
    _assert_same_report(rep, tight)
    assert rep.summary["integral_u2"] > 0  # it acted
    with pytest.raises(ppc_marl.PolicyError, match=r"shape \(50,\).*4 <= k <= 4"):
        ppc_marl.evaluate(str(tmp_path), "star_n5", episodes=1)


def test_a_joint_model_acts_on_one_row_per_copy():
    """observation_space (N * size,): the joint form; zeros are the zero controller."""
    joint = _FakeModel((N * OBS_SIZE,), (N * 6,))
    rep = ppc_marl.evaluate(joint, "default", episodes=2, seed=1, max_cycles=CYCLES)
    assert joint.calls == max(r["steps"] for r in rep.episodes)  # one call per step
    _assert_same_report(rep, ppc_marl.evaluate("zero", "default", 2, 1, max_cycles=CYCLES))


def test_a_wrong_action_shape_on_the_first_step_is_refused_before_the_first_step(env_steps):
    def five(rows):
        return np.zeros((rows.shape[0], 5))

    rows = 2 * N
    want = (
        rf"policy 'five' returned actions of shape \({rows}, 5\) on the first observations; "
        rf"expected \({rows}, 6\)"
    )
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(five, "default", episodes=2, batched=True)
    assert env_steps[0] == 0

    def short(obs):
        return {a: np.zeros(5) for a in obs}

    want = r"policy 'short' returned an action of shape \(5,\) for agent_0; expected \(6,\)"
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(short, "default", episodes=2, on_error="fail")  # refused either way
    assert env_steps[0] == 0

    def scalar(obs):
        return 0.0

    with pytest.raises(ppc_marl.PolicyError, match=r"'scalar' \(dict form\) returned float"):
        ppc_marl.evaluate(scalar, "default", episodes=1)


class _Flaky:
    """A dict policy (zero actions) that raises at ``step`` of its ``episode``-th episode
    (both counted from 0; an episode starts where the observed time is 0)."""

    def __init__(self, episode: int, step: int):
        self.episode, self.step = episode, step
        self.k, self.n = -1, 0

    def __call__(self, obs):
        if obs["agent_0"][LAYOUT.own["time"]][0] == 0.0:
            self.k, self.n = self.k + 1, 0
        else:
            self.n += 1
        if (self.k, self.n) == (self.episode, self.step):
            raise RuntimeError("boom")
        return {a: np.zeros(6) for a in obs}


def test_a_policy_raising_mid_episode_is_named_with_its_seed_and_step():
    flaky = _Flaky(episode=1, step=3)
    want = r"policy 'flaky' raised at step 3 \(seed 6\): RuntimeError: boom"
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(flaky, "default", episodes=3, seed=5, name="flaky")

    calls = [0]

    def batched(rows):  # all copies at once: the error names their seeds
        calls[0] += 1
        if calls[0] == 5:
            raise KeyError("gone")
        return np.zeros((rows.shape[0], 6))

    want = r"policy 'batched' raised at step 4 \(seeds 0\.\.2\): KeyError: 'gone'"
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(batched, "default", episodes=3, batched=True)

    def broken(obs):  # raising on the first observations
        raise ZeroDivisionError("first")

    with pytest.raises(ppc_marl.PolicyError, match=r"'broken' failed on the first obs.*first"):
        ppc_marl.evaluate(broken, "default", episodes=1, on_error="fail")


def test_a_non_finite_action_mid_episode_names_policy_seed_step_and_agent():
    calls = [0]

    def nan_rows(rows):
        calls[0] += 1
        a = np.zeros((rows.shape[0], 6))
        if calls[0] == 5:  # step 4: copy 1 (seed 1), agent 2 -> row 1 * N + 2
            a[1 * N + 2, 4] = np.nan
        return a

    want = r"policy 'nan_rows' returned a non-finite action at step 4 \(seed 1, agent_2\)"
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(nan_rows, "default", episodes=3, batched=True)

    steps = [0]

    def inf_dict(obs):
        steps[0] += 1
        out = {a: np.zeros(6) for a in obs}
        if steps[0] == 3:  # step 2 of the first episode
            out["agent_3"][0] = -np.inf
        return out

    want = r"policy 'inf_dict' returned a non-finite action at step 2 \(seed 5, agent_3\)"
    with pytest.raises(ppc_marl.PolicyError, match=want):
        ppc_marl.evaluate(inf_dict, "default", episodes=2, seed=5)


@pytest.mark.parametrize("form", ["batched", "dict"])
def test_a_wrong_action_shape_mid_episode_names_seed_and_step(form):
    calls = [0]

    def late(rows):
        calls[0] += 1
        return np.zeros((rows.shape[0], 5 if calls[0] == 4 else 6))

    def late_dict(obs):
        calls[0] += 1
        return {a: np.zeros(5 if calls[0] == 4 and a == "agent_1" else 6) for a in obs}

    policy = late if form == "batched" else late_dict
    with pytest.raises(ppc_marl.PolicyError) as err:
        ppc_marl.evaluate(policy, "default", episodes=1, seed=4, batched=form == "batched")
    assert "step 3" in str(err.value) and "seed 4" in str(err.value), str(err.value)


def test_a_dict_policy_missing_an_agent_is_named():
    def lazy(obs):
        return {a: np.zeros(6) for a in obs if a != "agent_2"}

    with pytest.raises(ppc_marl.PolicyError, match="policy 'lazy' returned no action for agent_2"):
        ppc_marl.evaluate(lazy, "default", episodes=1)


def test_unloadable_specs_are_refused_with_what_is_wrong(tmp_path):
    env = ppc_marl.parallel_env("default")
    cases = {
        "no_such_policy": re.escape(f"'no_such_policy': not one of {list(ANALYTIC)}"),
        "no_such_module_xyz:make": r"cannot import 'no_such_module_xyz'",
        "ppc_marl.policies:nope": r"'ppc_marl.policies' has no attribute 'nope'",
        f"{tmp_path}/absent.py:make": r"no such file .*absent\.py",
        f"{tmp_path}/absent.zip": r"no model file .*absent\.zip",
        str(tmp_path): r"no model file .*model\.zip",
    }
    for spec, want in cases.items():
        with pytest.raises(ppc_marl.PolicyError, match=want):
            resolve_policy(spec, env)
        with pytest.raises(ppc_marl.PolicyError, match=want):
            ppc_marl.evaluate(spec, "default", episodes=1)
    with pytest.raises(ppc_marl.PolicyError, match="not a policy"):
        ppc_marl.evaluate(42, "default", episodes=1)
    two = tmp_path / "two_args.py"
    two.write_text("def make(a, b):\n    return None\n")
    with pytest.raises(ppc_marl.PolicyError, match=r"must take no argument or one.*takes 2"):
        ppc_marl.evaluate(f"{two}:make", "default", episodes=1)


FACTORY = textwrap.dedent(
    """
    import numpy as np

    import ppc_marl


    def make(scenario):
        return ppc_marl.PPCPolicy(ppc_marl.parallel_env(scenario))


    def make_zero():
        def zero(obs):
            return {a: np.zeros(6) for a in obs}

        return zero
    """
)


def test_a_py_file_factory_is_judged_like_what_it_returns(tmp_path, monkeypatch):
    file = tmp_path / "judge_me.py"
    file.write_text(FACTORY)
    opts = {"episodes": 2, "seed": 3, "max_cycles": CYCLES}
    rep = ppc_marl.evaluate(f"{file}:make", "default", **opts)
    assert rep.policy == "make"
    _assert_same_report(rep, ppc_marl.evaluate("ppc", "default", **opts))
    rep = ppc_marl.evaluate(f"{file}:make_zero", "default", **opts)
    assert (rep.policy, rep.kind) == ("make_zero", "dict")
    _assert_same_report(rep, ppc_marl.evaluate("zero", "default", **opts))
    # module:function, from an importable module
    monkeypatch.syspath_prepend(str(tmp_path))
    rep = ppc_marl.evaluate("judge_me:make", "default", **opts)
    assert rep.policy == "make"
    _assert_same_report(rep, ppc_marl.evaluate("ppc", "default", **opts))


def test_on_error_fail_scores_the_failing_episode_and_goes_on():
    opts = {"episodes": 3, "seed": 0, "max_cycles": CYCLES}
    ppc = ppc_marl.PPCPolicy(ppc_marl.parallel_env("default"))
    flaky = _Flaky(episode=1, step=5)

    def ppc_but_flaky(obs):
        flaky(obs)  # raises at step 5 of seed 1
        return ppc.act(obs)

    with pytest.raises(ppc_marl.PolicyError, match=r"step 5 \(seed 1\)"):
        ppc_marl.evaluate(ppc_but_flaky, "default", **opts)
    flaky.k = -1
    rep = ppc_marl.evaluate(ppc_but_flaky, "default", on_error="fail", **opts)
    ref = ppc_marl.evaluate("ppc", "default", **opts)
    good, bad = [rep.episodes[0], rep.episodes[2]], rep.episodes[1]
    for g, w in zip(good, [ref.episodes[0], ref.episodes[2]], strict=True):
        assert {k: v for k, v in g.items() if k not in ("policy", "kind")} == {
            k: v for k, v in w.items() if k not in ("policy", "kind")
        }
    assert bad["seed"] == 1 and bad["envelopes_held"] is False and bad["cost_free"] is False
    assert bad["steps"] == 5 and bad["final_in_band"] is False
    assert re.search(r"raised at step 5 \(seed 1\): RuntimeError: boom", bad["policy_error"])
    assert all(r["policy_error"] is None for r in good)
    assert rep.summary["policy_errors"] == 1
    assert rep.summary["envelopes_held"] == pytest.approx(2 / 3)
    assert rep.worst(1) == [1]  # a failed episode ranks first

    calls = [0]

    def nan_in_copy_2(rows):  # batched: only copy 2 (seed 2) fails, at step 3
        calls[0] += 1
        a = np.zeros((rows.shape[0], 6))
        if calls[0] == 4:
            a[2 * N + 1] = np.nan
        return a

    rep = ppc_marl.evaluate(nan_in_copy_2, "default", batched=True, on_error="fail", **opts)
    zero = ppc_marl.evaluate("zero", "default", **opts)
    assert [r["steps"] for r in rep.episodes] == [r["steps"] for r in zero.episodes[:2]] + [3]
    assert rep.episodes[2]["envelopes_held"] is False
    assert "step 3 (seed 2, agent_1)" in rep.episodes[2]["policy_error"]
    assert [r["envelopes_held"] for r in rep.episodes[:2]] == [
        r["envelopes_held"] for r in zero.episodes[:2]
    ]


def test_a_failed_copy_is_scored_up_to_its_failure_only():
    calls = [0]

    def fail_then_ram(rows):
        calls[0] += 1
        a = np.zeros((rows.shape[0], 6))
        if calls[0] == 4:  # step 3: copy 1 (seed 1) fails
            a[1 * N + 2] = np.nan
        elif calls[0] > 4:  # afterwards copy 1's agent_3 rams agent_2 (never judged)
            rel = np.asarray(rows[1 * N + 3, LAYOUT.slot(0, "rel_p")], float)
            a[1 * N + 3, :3] = -rel / np.linalg.norm(rel)
        return a

    rep = ppc_marl.evaluate(
        fail_then_ram, "default", episodes=2, batched=True, on_error="fail", max_cycles=CYCLES
    )
    row = rep.episodes[1]
    assert row["steps"] == 3 and row["policy_error"] is not None
    assert all(v["time"] <= 3 * T + EPS for v in rep.violations_of(1)), rep.violations_of(1)
    assert row["collision"] is False


# ------------------------------------------------------------------ f: the report
def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_report_save_writes_what_it_says_and_the_violations_read_back(tmp_path):
    import matplotlib.pyplot as plt

    rep = ppc_marl.evaluate(_ram, "default", episodes=3, seed=0, max_cycles=CYCLES, trace=True)
    assert rep.violations
    made = rep.save(tmp_path / "out")
    names = {p.name for p in made}
    tables = {"episodes.csv", "violations.csv", "report.json", "report.md"}
    assert names == tables | {"episode_errors.png", "satisfaction_default.png"}
    assert {p.name for p in (tmp_path / "out").iterdir()} == names
    rows = _read_csv(tmp_path / "out" / "violations.csv")
    assert len(rows) == len(rep.violations)
    for r, v in zip(rows, rep.violations, strict=True):
        assert int(r["seed"]) == v["seed"] and float(r["time"]) == v["time"]
        assert r["kind"] == v["kind"] and r["level"] == (v["level"] or "")
        assert int(r["edge"]) == v["edge"]
        assert tuple(int(a) for a in r["agents"].split("-")) == v["agents"]
        assert float(r["margin"]) == v["margin"]
        assert r["distance"] == ("" if v["distance"] is None else repr(v["distance"]))
    episodes = _read_csv(tmp_path / "out" / "episodes.csv")
    assert [int(r["seed"]) for r in episodes] == rep.seeds
    assert [int(r["steps"]) for r in episodes] == [r["steps"] for r in rep.episodes]
    data = json.loads((tmp_path / "out" / "report.json").read_text())
    assert data["seeds"] == rep.seeds and data["worst_seeds"] == rep.worst()
    assert [{**v, "agents": tuple(v["agents"])} for v in data["violations"]] == rep.violations
    assert data["summary"] == pytest.approx(rep.summary, nan_ok=True)  # nan: no shield
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| policy | episodes |" in md and f"| {rep.policy} | 3 |" in md
    listed = md.split("| seed | time [s] | kind |")[1].splitlines()[2:]
    assert len(listed) == len(rep.violations)  # fewer than 20: all of them
    for line, v in zip(listed, rep.violations, strict=True):
        assert line.startswith(f"| {v['seed']} | {v['time']:.4f} | {v['kind']} | ")
    img = plt.imread(tmp_path / "out" / "episode_errors.png")
    assert img.ndim == 3 and min(img.shape[:2]) > 50
    # figures=False: the tables only
    plain = ppc_marl.evaluate("zero", "default", episodes=1, max_cycles=5)
    assert {p.name for p in plain.save(tmp_path / "plain", figures=False)} == tables


def test_worst_orders_failures_first_then_by_margin():
    scn = SCN.replace(control_period=0.07)  # PPC fails some of these episodes, not all
    rep = ppc_marl.evaluate("ppc", scn, episodes=4, seed=0, max_cycles=CYCLES)
    rows = {r["seed"]: r for r in rep.episodes}
    held = [r["envelopes_held"] for r in rep.episodes]
    assert any(held) and not all(held)
    order = rep.worst(len(rows))
    assert sorted(order) == rep.seeds
    keys = [(rows[s]["envelopes_held"], rows[s]["min_margin"]) for s in order]
    assert keys == sorted(keys)
    failed = [s for s in order if not rows[s]["envelopes_held"]]
    assert order[: len(failed)] == failed  # every failure before every success
    assert all(rows[s]["min_margin"] <= 0 for s in failed)  # left an envelope: margin <= 0
    assert all(rows[s]["min_margin"] > 0 for s in order[len(failed) :])
    assert rep.worst(2) == order[:2] and rep.worst(1) == order[:1]
    assert {v["seed"] for v in rep.violations} == set(failed)


def _table(md: str) -> dict:
    """A markdown table's rows: {first cell: the other cells}."""
    lines = [ln for ln in md.splitlines() if ln.startswith("|")][2:]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    return {c[0]: c[1:] for c in cells}


def _cells(report) -> list[str]:
    return [str(len(report.seeds))] + [f"{report.summary[c[0]]:.4g}" for c in COLUMNS]


def test_compare_puts_ppc_first_as_the_reference():
    opts = {"episodes": 2, "seed": 3, "max_cycles": CYCLES}
    zero = ppc_marl.evaluate("zero", "default", **opts)
    ppc = ppc_marl.evaluate("ppc", "default", **opts)
    mine = ppc_marl.evaluate(_damper, "default", batched=True, name="damper", **opts)
    # PPC missing: evaluated on the same seeds and options (max_cycles too)
    md = ppc_marl.compare([zero, mine])
    table = _table(md)
    assert list(table) == ["ppc (reference)", "zero", "damper"]
    assert table["ppc (reference)"] == _cells(ppc)
    assert table["zero"] == _cells(zero) and table["damper"] == _cells(mine)
    # PPC given, anywhere: its row first
    table = _table(ppc_marl.compare([mine, zero, ppc]))
    assert list(table) == ["ppc (reference)", "damper", "zero"]
    assert table["ppc (reference)"] == _cells(ppc)
    # different seeds or scenarios are not comparable
    other = ppc_marl.evaluate("zero", "default", episodes=2, seed=4, max_cycles=CYCLES)
    with pytest.raises(ValueError, match="seeds"):
        ppc_marl.compare([zero, other])
    other = ppc_marl.evaluate("zero", SCN.replace(name="other"), **opts)
    with pytest.raises(ValueError, match="other"):
        ppc_marl.compare([zero, other])
    with pytest.raises(ValueError):
        ppc_marl.compare([])


def test_to_pandas_gives_the_same_tables():
    pd = pytest.importorskip("pandas")
    rep = ppc_marl.evaluate(_ram, "default", episodes=2, seed=0, max_cycles=CYCLES)
    frames = rep.to_pandas()
    assert isinstance(frames["episodes"], pd.DataFrame)
    assert frames["episodes"]["seed"].tolist() == rep.seeds
    assert len(frames["violations"]) == len(rep.violations)
    assert frames["violations"]["kind"].tolist() == [v["kind"] for v in rep.violations]
    assert frames["summary"]["envelopes_held"].tolist() == [rep.summary["envelopes_held"]]


# ------------------------------------------------------------------ g: the command line
def test_cli_evaluate_takes_a_py_factory_beside_the_shipped_names(tmp_path, capsys):
    file = tmp_path / "judge_me.py"
    file.write_text(FACTORY)
    out = tmp_path / "ev"
    args = ["evaluate", "--policies", "zero", "--policy", f"{file}:make", "--episodes", "2"]
    rc = cli_main([*args, "--map-episodes", "0", "--no-plots", "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    assert "| zero | 2 |" in printed and "| make | 2 |" in printed
    rows = _read_csv(out / "episodes.csv")
    assert [r["policy"] for r in rows] == ["zero", "zero", "make", "make"]
    # the factory's PPC holds like PPC on these seeds
    ppc = ppc_marl.evaluate("ppc", "default", episodes=2, seed=0)
    held = [str(r["envelopes_held"]) for r in ppc.episodes]
    assert [r["envelopes_held"] for r in rows[2:]] == held
    assert [int(r["steps"]) for r in rows[2:]] == [r["steps"] for r in ppc.episodes]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["summary"]["default"]) == {"zero", "make"}
    assert not (out / "guarantee_map.csv").exists() and not list(out.glob("*.png"))


def _cli_bad_spec(tmp_path, capsys, spec) -> tuple[int, list[str]]:
    rc = cli_main(
        ["evaluate", "--policies", "zero", "--policy", spec, "--episodes", "1"]
        + ["--map-episodes", "0", "--no-plots", "--out", str(tmp_path / "ev")]
    )
    return rc, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("spec", ["no_such_policy", "no_such_module_xyz:make"])
def test_cli_evaluate_a_bad_spec_is_one_error_line_and_status_2(tmp_path, capsys, spec):
    rc, lines = _cli_bad_spec(tmp_path, capsys, spec)
    assert rc == 2
    errors = [ln for ln in lines if "%|" not in ln]  # tqdm's progress bars aside
    assert len(errors) == 1, lines
    assert errors[0].startswith("ppc-marl evaluate: error: policy ") and spec in errors[0]
    assert not (tmp_path / "ev" / "episodes.csv").exists()


def test_cli_evaluate_a_bad_spec_is_refused_before_anything_runs(tmp_path, capsys):
    rc, lines = _cli_bad_spec(tmp_path, capsys, "no_such_policy")
    assert rc == 2 and len(lines) == 1, lines


def test_cli_render_draws_the_episode_and_prints_its_violations(tmp_path, capsys):
    from PIL import Image

    gif = tmp_path / "z.gif"
    rc = cli_main(["render", "--policy", "zero", "--seed", "3", "--steps", "80", "--out", str(gif)])
    printed = capsys.readouterr().out
    assert rc == 0
    assert gif.is_file() and (tmp_path / "z_errors.png").is_file()
    # the episode by hand: zero actions from seed 3, until it ends (or 80 steps)
    env = ppc_marl.parallel_env("default")
    obs, _ = env.reset(seed=3)
    steps, reason = 0, None
    while env.agents and steps < 80:
        obs, _, _, _, infos = env.step({a: np.zeros(6, np.float32) for a in env.agents})
        steps += 1
        reason = reason_name(infos["agent_0"]["termination_code"])
    ended = not env.agents
    frames = 1 + len({s for s in range(1, steps + 1) if s % 5 == 0} | ({steps} if ended else set()))
    with Image.open(gif) as im:
        assert im.n_frames == frames
    assert f"{steps} steps of default (zero, seed 3)" in printed
    # what it prints: the judged episode's violations, one line each
    report = ppc_marl.evaluate("zero", "default", episodes=1, seed=3)
    assert report.violations
    for v in report.violations:
        a, b = v["agents"]
        assert f"t = {v['time']:.4f} s: {v['kind']}" in printed
        assert f"on edge {v['edge']} (agents {a}-{b})" in printed
    if ended:  # the ParallelEnv's reason is among them, at its last period
        kind = {"collision": "collision", "connectivity": "connectivity_loss"}[reason]
        (ev,) = [v for v in report.violations if v["kind"] == kind]
        assert (steps - 1) * T - EPS < ev["time"] <= steps * T + EPS
        p = env.engine.state.x[0, :, X_P : X_P + 3]
        a, b = ev["agents"]
        d = np.linalg.norm(p[a] - p[b])
        if kind == "connectivity_loss":
            assert d >= SCN.d_con[ev["edge"]]
        else:
            assert d <= SCN.d_col[ev["edge"]]


def test_a_policy_that_cannot_act_on_a_team_is_skipped_there_with_its_reason(tmp_path, capsys):
    """A joint policy sized for default's 4 agents runs on default and is skipped, with a
    one-line reason in the summary, on chain_n8 (8 agents); the rest of the run goes on."""
    from gymnasium import spaces

    from ppc_marl.evaluation.judge import run_evaluation

    size = ppc_marl.parallel_env("default").layout.size

    class JointZero:
        observation_space = spaces.Box(-np.inf, np.inf, (4 * size,), np.float32)
        action_space = spaces.Box(-1, 1, (24,), np.float32)

        def predict(self, obs, deterministic=True):
            return np.zeros((len(obs), 24), np.float32), None

    res = run_evaluation(
        out=tmp_path,
        scenarios=("default", "chain_n8"),
        policies=["ppc", JointZero()],
        episodes=2,
        map_episodes=0,
        plots=False,
    )
    assert set(res["summary"]["default"]) == {"ppc", "JointZero"}
    assert set(res["summary"]["chain_n8"]) == {"ppc"}
    (skip,) = res["skipped"]
    assert skip["scenario"] == "chain_n8" and skip["policy"] == "JointZero"
    assert "expects observations of shape" in skip["reason"]
    assert "skipped" in (tmp_path / "summary.md").read_text()
    assert "note: skipping" in capsys.readouterr().err


@pytest.mark.parametrize("plots", [True, False])
def test_evaluation_traces_only_what_its_figures_draw(tmp_path, monkeypatch, plots):
    # a large team's per-step trace is large: only the first scenario's reports carry one,
    # and only when the figures are drawn
    from ppc_marl.evaluation import judge

    calls = []
    real = judge.evaluate

    def spy(policy, scenario, *args, **kwargs):
        calls.append((scenario, kwargs.get("trace")))
        return real(policy, scenario, *args, **kwargs)

    monkeypatch.setattr(judge, "evaluate", spy)
    judge.run_evaluation(
        out=tmp_path,
        scenarios=("default", "star_n5"),
        policies=["zero"],
        episodes=1,
        map_episodes=0,
        plots=plots,
    )
    assert ("default", plots) in calls and ("star_n5", False) in calls
    assert ("star_n5", True) not in calls
