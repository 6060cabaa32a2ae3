"""Bad input never gets through, never half-applies, never yields a non-finite value.

Property-based (hypothesis) over the env's ``step`` / ``reset`` inputs and over random
edits of a valid scenario file: every case is either a valid result (finite) or a
``ValueError`` / ``TypeError`` that names the culprit, with the env's state and stream
unchanged. Plus the judge's and the command line's failure modes.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ppc_marl
from ppc_marl.scenario.loading import _envs_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@pytest.fixture(scope="module")
def env():
    e = ppc_marl.parallel_env("default")
    e.reset(seed=0)
    return e


def _snapshot(e):
    s = e.engine.state
    return (s.x.copy(), s.stream.copy(), s.periods.copy(), s.gust.copy(), list(e.agents))


def _unchanged(e, snap) -> bool:
    s = e.engine.state
    x, stream, periods, gust, agents = snap
    return (
        np.array_equal(s.x, x)
        and np.array_equal(s.stream, stream)
        and np.array_equal(s.periods, periods)
        and np.array_equal(s.gust, gust)
        and list(e.agents) == agents
    )


AGENTS = [f"agent_{i}" for i in range(4)]
weird_numbers = st.sampled_from([0.0, 1.0, -1.0, 0.5, 1e200, -1e300, math.nan, math.inf, -math.inf])
action_values = st.one_of(
    st.lists(weird_numbers, min_size=6, max_size=6).map(np.array),
    st.lists(st.floats(-2, 2), min_size=0, max_size=8).map(np.array),
    st.lists(st.floats(-2, 2), min_size=6, max_size=6).map(lambda v: np.array(v, np.float16)),
    st.lists(st.integers(-2, 2), min_size=6, max_size=6).map(np.array),
    st.just(np.zeros((6, 1))),
    st.just("push"),
    st.just(None),
    st.just(np.array(["a"] * 6)),
)


@st.composite
def action_dicts(draw):
    keys = draw(st.lists(st.sampled_from([*AGENTS, "agent_9", "bogus"]), unique=True, max_size=6))
    if draw(st.booleans()):
        keys = sorted(set(keys) | set(AGENTS))
    return {k: draw(action_values) for k in keys}


@SETTINGS
@given(actions=action_dicts())
def test_step_accepts_or_names_the_culprit(env, actions):
    if not env.agents:
        env.reset(seed=1)
    snap = _snapshot(env)
    try:
        obs, rew, term, trunc, infos = env.step(actions)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert any(a in msg for a in [*AGENTS, "agent_9", "bogus", "actions"]), msg
        assert _unchanged(env, snap), "a rejected step changed the env"
        return
    for a, o in obs.items():
        assert np.all(np.isfinite(o)), a
        assert math.isfinite(rew[a]), a
        assert math.isfinite(infos[a]["cost"]), a


seeds = st.one_of(
    st.none(),
    st.integers(-5, 2**70),
    st.floats(allow_nan=True),
    st.text(max_size=3),
    st.sampled_from([np.int64(3), np.uint64(5), np.array(4), np.float64(2.0), True, [1, 2]]),
)
state_fields = st.sampled_from(["p", "q", "v", "omega", "x"])
state_values = st.one_of(
    st.just(np.zeros((4, 3))),
    st.just(np.full((4, 3), 1e300)),
    st.just(np.full((4, 3), np.nan)),
    st.just(np.zeros((3, 3))),
    st.just("up"),
    st.just([[0.0] * 3] * 4),
    st.floats(-10, 10).map(lambda v: np.full((4, 3), v)),
)
options = st.one_of(
    st.none(),
    st.just("options"),
    st.just({}),
    st.dictionaries(state_fields, state_values, max_size=2).map(lambda d: {"initial_state": d}),
    st.just({"initial_state": "p"}),
)


@SETTINGS
@given(seed=seeds, opts=options)
def test_reset_accepts_or_names_the_culprit(env, seed, opts):
    snap = _snapshot(env)
    try:
        obs, infos = env.reset(seed=seed, options=opts)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        named = ("seed", "initial", "options", "edge", "agent_", "field")
        assert any(w in msg for w in named), msg
        assert _unchanged(env, snap), "a rejected reset changed the env"
        return
    for a, o in obs.items():
        assert np.all(np.isfinite(o)), a


batch_actions = st.one_of(
    st.sampled_from([np.float16, np.float32, np.float64, np.longdouble, np.int32]).map(
        lambda t: np.zeros((8, 6), t)
    ),
    st.just(np.full((8, 6), np.nan)),
    st.just(np.zeros((8, 5))),
    st.just(np.zeros(48)),
    st.just(np.array([["a"] * 6] * 8)),
    st.just(np.full((8, 6), 1e300)),
)


@SETTINGS
@given(actions=batch_actions)
def test_batched_step_accepts_or_names_the_culprit(actions):
    venv = _BATCH
    snap = (venv.engine.state.x.copy(), venv.engine.state.stream.copy())
    try:
        obs, rew, dones, infos = venv.step(actions)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert "action" in msg, msg
        assert np.array_equal(venv.engine.state.x, snap[0])
        assert np.array_equal(venv.engine.state.stream, snap[1])
        return
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))


_BATCH = ppc_marl.FormationBatchEnv("default", n_copies=2, seed=0)
_BATCH.reset()

# ---------------------------------------------------------------------- scenario files
_BASE = tomllib.loads((_envs_dir() / "default.toml").read_text())
_KEYS = [(sec, key) for sec, body in _BASE.items() if isinstance(body, dict) for key in body]
edit_values = st.one_of(
    st.sampled_from(
        [
            "heavy",
            "",
            -1.0,
            0.0,
            1e300,
            -1e300,
            True,
            [],
            [1.0],
            [1.0, 2.0, 3.0],
            [[1.0, 2.0], [3.0]],
            ["a", "b"],
            {"x": 1},
            7,
            2.5,
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
)


def _dump(data: dict) -> str:
    def val(v):
        if isinstance(v, str):
            return '"' + v.replace('"', "") + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return (
                "nan"
                if v != v
                else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
            )
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + "}"
        return repr(v)

    lines = [f"{k} = {val(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for sec, body in data.items():
        if isinstance(body, dict):
            lines.append(f"[{sec}]")
            lines += [f"{k} = {val(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


@settings(max_examples=60, deadline=None)
@given(where=st.sampled_from(_KEYS), value=edit_values)
def test_scenario_edits_give_a_scenario_or_name_the_field(tmp_path_factory, where, value):
    sec, key = where
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in _BASE.items()}
    data[sec][key] = value
    path = tmp_path_factory.mktemp("scn") / "edited.toml"
    path.write_text(_dump(data))
    try:
        scn = ppc_marl.load_scenario(path)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert str(path) in msg, msg  # the file
        related = {
            key,
            sec,
            "edge",
            "agent",
            "formation",
            "C_col",
            "C_con",
            "rho",
            "d_des",
            "distance",
            "attitude",
            "topology",
            "n_agents",
        }
        assert any(w in msg for w in related), msg
        return
    assert isinstance(scn, ppc_marl.Scenario)


# ---------------------------------------------------------------------- the judge
def test_a_diverged_episode_is_never_held():
    scn = ppc_marl.load_scenario("default", sinusoid_amplitude=[1e300, 1e300], bias=[1e300, 1e300])
    report = ppc_marl.evaluate("ppc", scn, episodes=2, seed=0)
    assert [r["seed"] for r in report.episodes] == [0, 1]
    for r in report.episodes:
        assert r["diverged"] is True
        assert r["envelopes_held"] is False
        assert r["edge_steps_inside"] < 1.0
        assert r["final_in_band"] is False


def test_simulate_survives_a_degenerate_body():
    scn = ppc_marl.load_scenario("default", inertia=[1e-4, 1e-4])
    for method in ("zoh", "rk4", "continuous"):
        roll = ppc_marl.simulate(scn, controller="zero", method=method, duration=1.0)
        assert roll.metrics["diverged"] or np.all(np.isfinite(roll.p))
        if roll.metrics["diverged"]:
            assert roll.metrics["envelopes_held"] is False


# ---------------------------------------------------------------------- the command line
def _cli(args, capsys):
    from ppc_marl.cli import main

    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_user_error_is_one_line(capsys):
    rc, _, err = _cli(["simulate", "nosuch"], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "nosuch" in err


def test_cli_evaluate_refuses_zero_episodes(capsys):
    rc, _, err = _cli(["evaluate", "--episodes", "0"], capsys)
    assert rc == 2 and "--episodes" in err


def test_cli_evaluate_output_holds_one_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    common = [
        "evaluate",
        "--out",
        str(out),
        "--policies",
        "ppc",
        "--episodes",
        "2",
        "--periods",
        "0.02",
        "--scales",
        "1",
    ]
    rc, stdout, _ = _cli([*common, "--map-episodes", "2", "--no-plots"], capsys)
    assert rc == 0 and (out / "guarantee_map.csv").is_file()
    assert "figures" not in stdout.splitlines()[-1]
    rc, _, _ = _cli([*common, "--map-episodes", "0", "--no-plots"], capsys)
    assert rc == 0 and not (out / "guarantee_map.csv").exists()


def test_cli_evaluate_finds_the_shipped_models_elsewhere(tmp_path, monkeypatch):
    from ppc_marl.evaluation.judge import find_models

    monkeypatch.chdir(tmp_path)
    models, where = find_models("baselines/models")
    assert where is not None and models, "the source tree's shipped models were not found"


# ---------------------------------------------------------------------- issue 9: more items
def test_batched_degenerate_bodies_end_each_copy_cleanly():
    # near-zero inertia: zero torque still lets the attitude blow up within a few steps;
    # seeds 2, 3, 4: copy 2 (seed 4) ends a step before the others
    venv = ppc_marl.FormationBatchEnv(
        "default", n_copies=3, seed=2, inertia=[1e-4, 1e-4], autoreset=False
    )
    obs = venv.reset()
    assert np.all(np.isfinite(obs))
    n = venv.n_agents
    ended: dict[int, str] = {}
    at: dict[int, int] = {}
    for t in range(60):
        obs, rew, dones, infos = venv.step(np.zeros((venv.num_envs, 6)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert np.all(np.isfinite(venv.last_costs))
        for b in ended:  # a copy finished earlier stays finished (frozen), on its own
            assert dones[b * n : (b + 1) * n].all()
            assert not rew[b * n : (b + 1) * n].any()
        for b in np.flatnonzero(venv.last_done).tolist():
            assert b not in ended, f"copy {b} finished twice"
            why = venv.last_reasons[b]
            ended[b], at[b] = why, t
            assert why in ("diverged", "singularity"), (b, why)
            for i in range(n):
                info = infos[b * n + i]
                assert info["termination_reason"] == why
                assert info["TimeLimit.truncated"] is False
                assert np.all(np.isfinite(info["terminal_observation"]))
                assert venv.last_costs[b, i] >= 1.0, "ending by blowing up must cost"
            assert dones[b * n : (b + 1) * n].all()
        if len(ended) == venv.n_copies:
            break
    assert sorted(ended) == [0, 1, 2], f"not every copy ended: {ended}"
    assert len(set(at.values())) > 1, f"the copies should end at different steps: {at}"
    obs, rew, dones, _ = venv.step(np.zeros((venv.num_envs, 6)))  # all frozen now
    assert dones.all() and not rew.any() and np.all(np.isfinite(obs))


def test_batched_divergence_leaves_the_other_copies_alone():
    # with inertia 1e-3 and zero actions, seed 4's team diverges several steps before
    # seed 3's; copy 1 (seed 3) must follow a lone copy seeded 3 bit for bit throughout
    kw = dict(inertia=[1e-3, 1e-3], max_cycles=100)
    venv = ppc_marl.FormationBatchEnv("default", n_copies=2, **kw)
    venv.seed_copies([4, 3])
    lone = ppc_marl.FormationBatchEnv("default", n_copies=1, **kw)
    lone.seed_copies([3])
    n = venv.n_agents
    obs, ref = venv.reset(), lone.reset()
    np.testing.assert_array_equal(obs[n:], ref)
    zeros2, zeros1 = np.zeros((2 * n, 6)), np.zeros((n, 6))
    first_end = None
    for t in range(100):
        obs, rew, dones, infos = venv.step(zeros2)
        ref, ref_rew, ref_dones, ref_infos = lone.step(zeros1)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        if venv.last_done[0] and first_end is None:
            first_end = t
            assert venv.last_reasons[0] in ("diverged", "singularity")
        np.testing.assert_array_equal(obs[n:], ref, err_msg=f"step {t}")
        np.testing.assert_array_equal(rew[n:], ref_rew, err_msg=f"step {t}")
        np.testing.assert_array_equal(venv.last_costs[1], lone.last_costs[0])
        assert venv.last_reasons[1] == lone.last_reasons[0]
        np.testing.assert_array_equal(dones[n:], ref_dones)
        if lone.last_done[0]:
            for i in range(n):
                np.testing.assert_array_equal(
                    infos[n + i]["terminal_observation"], ref_infos[i]["terminal_observation"]
                )
            break
    else:
        pytest.fail("copy 1 never ended")
    assert first_end is not None and first_end < t, (
        f"copy 0 must end (at {first_end}) before copy 1 (at {t}) for this to check anything"
    )
    assert lone.last_reasons[0] in ("diverged", "singularity")


def test_cli_check_reports_a_diverging_scenario_as_a_fail_line(tmp_path, capsys):
    path = tmp_path / "tiny_inertia.toml"
    path.write_text('extends = "default"\n[dynamics]\ninertia = [1e-4, 1e-4]\n')
    rc, out, err = _cli(["check", str(path), "--episodes", "1", "--skip-env"], capsys)
    assert rc == 1
    fails = [line for line in out.splitlines() if line.startswith("FAIL")]
    assert len(fails) == 1, out
    assert str(path) in fails[0] and "diverged" in fails[0], fails[0]
    assert "Traceback" not in out + err


def test_extends_cycle_without_toml_suffix_is_a_value_error(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.write_text('extends = "./b"\nn_agents = 4\n')  # relative to a's folder
    b.write_text(f'extends = "{a}"\n')  # absolute
    for start in (a, str(a), b):
        with pytest.raises(ValueError, match="cycle") as info:
            ppc_marl.load_scenario(start)
        msg = str(info.value)
        assert str(a.resolve()) in msg and str(b.resolve()) in msg, msg


def test_a_name_never_reads_outside_envs(monkeypatch):
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    assert (root / "pyproject.toml").is_file() and (_envs_dir() / "../pyproject.toml").is_file()
    monkeypatch.chdir(root)
    read: list[str] = []
    real = pathlib.Path.read_bytes

    def spy(self):
        read.append(str(self))
        return real(self)

    monkeypatch.setattr(pathlib.Path, "read_bytes", spy)
    for ref in ("../pyproject", "envs/../pyproject"):
        with pytest.raises((FileNotFoundError, ValueError)) as info:
            ppc_marl.load_scenario(ref)
        msg = str(info.value)
        assert "pyproject" in msg, msg
        for parsed in ("build-system", "unknown section", "unknown top-level", "n_agents"):
            assert parsed not in msg, msg
    assert not [p for p in read if "pyproject" in p], read
    ppc_marl.load_scenario("default")  # the spy sees the loader's reads
    assert any(p.endswith("default.toml") for p in read), read


@pytest.mark.parametrize("wrap", [int, np.uint64])
def test_batched_uint64_seed_does_not_wrap(wrap):
    top = 2**64 - 1
    venv = ppc_marl.FormationBatchEnv("default", n_copies=2)
    n = venv.n_agents
    assert venv.seed(wrap(top)) == [top] * n + [2**64] * n
    obs = venv.reset()
    lone = ppc_marl.FormationBatchEnv("default", n_copies=1)
    lone.seed_copies([2**64])
    np.testing.assert_array_equal(obs[n:], lone.reset())
    par = ppc_marl.parallel_env("default")
    first, _ = par.reset(seed=2**64)
    np.testing.assert_array_equal(obs[n:], np.stack([first[a] for a in par.possible_agents]))
    lone.seed_copies([top])
    np.testing.assert_array_equal(obs[:n], lone.reset())
    lone.seed_copies([0])  # a wrapped seed would be 0
    assert not np.array_equal(obs[n:], lone.reset())


def test_numpy_integer_seeds_equal_int_seeds():
    a = ppc_marl.FormationBatchEnv("default", n_copies=3)
    b = ppc_marl.FormationBatchEnv("default", n_copies=3)
    a.seed_copies([np.int64(5), np.uint32(6), np.int8(7)])
    b.seed_copies([5, 6, 7])
    np.testing.assert_array_equal(a.reset(), b.reset())
    acts = np.full((a.num_envs, 6), 0.1)
    np.testing.assert_array_equal(a.step(acts)[0], b.step(acts)[0])
    p, q = ppc_marl.parallel_env("default"), ppc_marl.parallel_env("default")
    op, _ = p.reset(seed=np.int64(5))
    oq, _ = q.reset(seed=5)
    for agent in p.possible_agents:
        np.testing.assert_array_equal(op[agent], oq[agent])


@pytest.mark.parametrize("field", ["v", "omega"])
@pytest.mark.parametrize("big", [1e300, 1e160])
def test_huge_finite_initial_velocity_is_refused(field, big):
    e = ppc_marl.parallel_env("default")
    e.reset(seed=0)
    snap = _snapshot(e)
    value = np.zeros((4, 3))
    value[2, 1] = big
    with pytest.raises(ValueError) as info:
        e.reset(seed=1, options={"initial_state": {field: value}})
    msg = str(info.value)
    assert "agent_2" in msg and f"initial {field}" in msg, msg
    assert _unchanged(e, snap), "a refused reset changed the env"
    obs, _ = e.reset(seed=3)
    fresh, _ = ppc_marl.parallel_env("default").reset(seed=3)
    for agent in e.possible_agents:
        np.testing.assert_array_equal(obs[agent], fresh[agent])
        assert np.all(np.isfinite(obs[agent]))


@pytest.mark.parametrize("size", [(math.nan, 240), (240, math.nan), (math.inf, 240)])
def test_render_size_nan_is_refused(size):
    with pytest.raises(ValueError, match="render_size"):
        ppc_marl.parallel_env("default", render_mode="rgb_array", render_size=size)
    with pytest.raises(ValueError, match="render_size"):
        ppc_marl.FormationBatchEnv("default", render_mode="rgb_array", render_size=size)


def test_guarantee_map_counts_a_diverged_cell_as_violated():
    from ppc_marl.evaluation.judge import _scaled_disturbance, guarantee_map

    # the cell's scenario, built independently: every episode of it diverges
    base = ppc_marl.load_scenario("default")
    scn = base.replace(control_period=0.02, **_scaled_disturbance(base, 1e300))
    report = ppc_marl.evaluate("ppc", scn, episodes=2, seed=0)
    assert all(r["diverged"] for r in report.episodes)
    rows = guarantee_map(
        ["ppc"], "default", periods=[0.02], scales=[1e300, 1.0], seeds=range(2), workers=1
    )
    by_scale = {r["disturbance_scale"]: r["violation_rate"] for r in rows}
    assert by_scale[1e300] == 1.0
    assert by_scale[1.0] == 0.0  # the default scenario's own disturbance is held


def test_judge_worker_processes_compute_on_one_thread_each():
    """The guarantee map's two workers take a core each: neither may start numba's (or
    torch's) team of threads on top, as a batch of 16 copies or more would."""
    import numba

    from ppc_marl.evaluation.judge import worker_pool

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core: numba has no team of threads to start")
    with worker_pool(2) as pool:
        assert pool.apply(numba.get_num_threads) == 1
        torch = pytest.importorskip("torch")
        assert pool.apply(torch.get_num_threads) == 1


def test_check_env_names_pettingzoos_bare_assertion(tmp_path):
    """PettingZoo's max_cycles_test asserts without a message when an episode ends before
    max_cycles (here: the bodies diverge); check_env names the group and the test."""
    from ppc_marl.checker import EnvCheckError

    env = ppc_marl.parallel_env("default", inertia=[1e-4, 1e-4], max_cycles=20)
    with pytest.raises(EnvCheckError, match=r"check_env \[pettingzoo\]: PettingZoo's \w+_test: .+"):
        ppc_marl.check_env(env, groups=["pettingzoo"], render=False)
