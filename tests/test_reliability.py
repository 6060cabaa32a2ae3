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
