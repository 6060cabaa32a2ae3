"""stable-baselines3 baselines (training runs, residual PPO) and the evaluation against
PPC's guarantees.

Runs are tiny (a few hundred steps, small networks, short episodes): these tests check
the plumbing (files, configs, resuming, the residual's bound, the evaluation's tables)
against SB3's own readers, the single ParallelEnv and hand-derived expectations, not
what a policy learns.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the rl extra (torch, stable-baselines3)")
pytest.importorskip("stable_baselines3", reason="the rl extra")
yaml = pytest.importorskip("yaml", reason="the rl extra")

from stable_baselines3.common.vec_env import VecMonitor

import ppc_marl
import ppc_marl.evaluation.judge as evaluation
import ppc_marl.evaluation.policy_spec as policy_spec
import ppc_marl.rl.training as training
from ppc_marl.cli import main as cli_main
from ppc_marl.rl.residual import ResidualVecEnv, residual_action
from ppc_marl.rl.vec_env import SharedPolicyVecEnv

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "baselines" / "configs"
N = 4  # agents in `default`
CYCLES = 20  # episode length of the tiny training runs
BUDGET = {
    "ppo": 512,
    "ppo_lag": 512,
    "residual_ppo": 512,
    "sac": 300,
    "sacfd": 300,
    "dagger": 240,
}
_CURVE = {"curve_episodes": 2, "curve_every": 256}  # learning-curve points: cheap ones
_PPO_SMALL = {
    "n_copies": 2,
    "max_cycles": CYCLES,
    "policy_kwargs": {"net_arch": [32, 32]},
    "hyperparameters": {"n_steps": 16, "batch_size": 64, "n_epochs": 1},
    **_CURVE,
}  # 2 copies x 4 agents x 16 steps = 128 agent-steps per rollout
OVERRIDES = {
    "ppo": _PPO_SMALL,
    "ppo_lag": _PPO_SMALL,
    "residual_ppo": _PPO_SMALL,
    "sac": {
        "n_copies": 2,
        "max_cycles": CYCLES,
        "policy_kwargs": {"net_arch": [32, 32]},
        "hyperparameters": {"learning_starts": 50, "batch_size": 32, "buffer_size": 1000},
        **_CURVE,
    },
    "sacfd": {
        "n_copies": 2,
        "max_cycles": CYCLES,
        "demo_steps": 30,  # 240 transitions of PPC
        "policy_kwargs": {"net_arch": [32, 32]},
        "hyperparameters": {"learning_starts": 0, "batch_size": 32, "buffer_size": 1000},
        **_CURVE,
    },
    "dagger": {
        "n_copies": 2,
        "max_cycles": CYCLES,
        "policy_kwargs": {"net_arch": [32, 32]},
        "hyperparameters": {"rollout_steps": 10, "gradient_steps": 20, "batch_size": 64},
        **_CURVE,
    },  # 2 copies x 4 agents x 10 steps = 80 rows per iteration, 3 iterations
}


def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module", autouse=True)
def _light_torch():
    """One torch thread, also inside training/evaluation (they would ask for two)."""
    before = torch.get_num_threads()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(training, "_set_threads", _one_thread)
        mp.setattr(policy_spec, "_torch_threads", _one_thread)
        torch.set_num_threads(1)
        yield
    torch.set_num_threads(before)


def _train(algo: str, runs: Path, name: str | None = None, **kw) -> Path:
    return training.train(
        algo,
        "default",
        name=name or algo,
        total_timesteps=kw.pop("total_timesteps", BUDGET[algo]),
        runs_dir=runs,
        config_dir=str(CONFIGS),
        progress=False,
        overrides=OVERRIDES[algo],
        **kw,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    return {algo: _train(algo, root) for algo in training.ALGOS}


# ---------------------------------------------------------------------------- training
@pytest.mark.parametrize("algo", training.ALGOS)
def test_tiny_training_run_writes_model_config_and_monitor(runs, algo):
    run = runs[algo]
    assert run.name == algo
    for f in ("model.zip", "config.yaml", "monitor.csv"):
        assert (run / f).is_file(), f
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["algo"] == algo
    assert cfg["scenario"] == "default"
    assert cfg["seed"] == 0
    assert cfg["trained_timesteps"] >= BUDGET[algo]
    assert isinstance(cfg["command"], str) and cfg["command"]
    assert cfg["max_cycles"] == CYCLES
    if algo == "residual_ppo":
        assert 0 < cfg["beta"] <= 1
    # SB3's monitor format: a '#' JSON line (t_start), then columns r, l, t
    head, *body = (run / "monitor.csv").read_text().splitlines()
    assert head.startswith("#") and "t_start" in json.loads(head[1:])
    table = list(csv.DictReader(body))
    assert body[0].split(",")[:3] == ["r", "l", "t"]
    # episodes of at most CYCLES steps fit in the budget: some were recorded
    assert len(table) >= 1
    lengths = [int(r["l"]) for r in table]
    assert min(lengths) >= 1 and max(lengths) <= CYCLES
    assert all(math.isfinite(float(r["r"])) and float(r["t"]) >= 0 for r in table)
    # the saved model loads with SB3 and acts in the action space
    from stable_baselines3 import PPO, SAC

    model = (SAC if algo.startswith("sac") else PPO).load(run / "model.zip", device="cpu")
    assert model.num_timesteps == cfg["trained_timesteps"]


@pytest.mark.parametrize("algo", training.ALGOS)
def test_every_run_writes_its_learning_curve(runs, algo):
    """Judged at the start, every curve_every agent-steps and at the end, on the curve's
    own seeds (never the evaluation's 0-99)."""
    from ppc_marl.evaluation.curves import CURVE_FIELDS, CURVE_SEED, read_curve

    path = runs[algo] / "learning_curve.csv"
    assert path.read_text().splitlines()[0].split(",") == list(CURVE_FIELDS)
    rows = read_curve(path)
    cfg = yaml.safe_load((runs[algo] / "config.yaml").read_text())
    steps = [r["agent_steps"] for r in rows]
    assert steps[0] == 0 and steps[-1] == cfg["trained_timesteps"]
    assert steps == sorted(steps) and len(set(steps)) == len(steps) >= 2
    walls = [r["wall_s"] for r in rows]
    assert walls == sorted(walls) and walls[0] >= 0
    for r in rows:
        assert 0.0 <= r["held"] <= 1.0 and 0.0 <= r["cost_free"] <= 1.0 and r["cost"] >= 0
    # the first point is the untrained policy, judged as ppc_marl.evaluate judges it
    assert CURVE_SEED >= 10_000 + 1000
    if algo == "ppo_lag":
        assert all(r["extra"] >= 0 for r in rows)  # the multiplier
        assert cfg["multiplier"] == pytest.approx(rows[-1]["extra"])
    else:
        assert all(math.isnan(r["extra"]) for r in rows)


def test_lagrangian_penalty_and_dual_step_by_hand():
    """(r - lambda c) / (1 + lambda) against the env's own reward and cost, and the dual
    step lambda <- max(0, lambda + lr (mean cost per agent-step x max_cycles - d))."""
    from ppc_marl.rl.lagrangian import LagrangianVecEnv

    steps = 60
    plain = SharedPolicyVecEnv("default", n_copies=2, seed=5, max_cycles=steps)
    wrapped = LagrangianVecEnv(
        SharedPolicyVecEnv("default", n_copies=2, seed=5, max_cycles=steps),
        cost_limit=0.5,
        lr_lambda=0.1,
        lambda_init=2.0,
    )
    plain.reset(), wrapped.reset()
    zero = np.zeros((8, 6), np.float32)
    zero[:, 0] = np.tile([1.0, -1.0], 4)  # full force apart and together: costs appear
    costs = []
    for _ in range(steps):
        _, r_plain, _, _ = plain.step(zero)
        _, r_lag, _, _ = wrapped.step(zero)
        c = plain.last_costs.reshape(-1).copy()
        costs.append(c)
        np.testing.assert_allclose(r_lag, (r_plain - 2.0 * c) / 3.0, rtol=1e-6, atol=1e-6)
    assert np.concatenate(costs).sum() > 0
    jc = np.concatenate(costs).mean() * steps
    assert wrapped.update_multiplier() == pytest.approx(jc)
    assert wrapped.multiplier == pytest.approx(max(0.0, 2.0 + 0.1 * (jc - 0.5)))
    # a cost below the limit lowers lambda, never below 0
    wrapped.multiplier, wrapped.cost_limit = 0.01, 1e6
    wrapped.step(zero)
    wrapped.update_multiplier()
    assert wrapped.multiplier == 0.0
    for bad in ({"cost_limit": -1.0}, {"lr_lambda": 0.0}, {"lambda_init": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LagrangianVecEnv(SharedPolicyVecEnv("default"), **bad)


def test_sacfd_batches_mix_demonstrations_and_its_own_transitions():
    """Every batch takes demo_fraction of its rows from PPC's transitions, whose actions
    are PPC's on the stored observations and whose next observations follow them."""
    from stable_baselines3.common.buffers import ReplayBuffer

    from ppc_marl.policies import PPCPolicy
    from ppc_marl.rl.sacfd import MixedReplayBuffer, SACfD, collect_demonstrations

    venv = SharedPolicyVecEnv("default", n_copies=2, seed=3, max_cycles=15)
    demos = collect_demonstrations(venv, 40)  # episodes of 15 steps: ends included
    assert demos.full and demos.actions.shape == (40, 8, 6)
    # replayed in order, PPC's action on each stored observation is the stored action
    replay = SharedPolicyVecEnv("default", n_copies=2, seed=3, max_cycles=15)
    expert, obs = PPCPolicy(replay), replay.reset()
    for t in range(40):
        np.testing.assert_array_equal(demos.observations[t], obs)
        want = np.clip(expert.predict(obs)[0], -1, 1)
        np.testing.assert_allclose(demos.actions[t], want, rtol=1e-6)
        obs, _, done, infos = replay.step(want)
        for i in np.flatnonzero(done):  # the stored next observation is the episode's last
            np.testing.assert_array_equal(
                demos.next_observations[t, i], infos[i]["terminal_observation"]
            )
    model = SACfD(
        "MlpPolicy", venv, demos=demos, demo_fraction=0.25, buffer_size=100, learning_starts=0
    )
    assert isinstance(model.replay_buffer, MixedReplayBuffer)
    own = np.full(venv.observation_space.shape, 7.0, np.float32)  # a marked transition
    for _ in range(5):
        model.replay_buffer.add(
            own[None].repeat(8, 0),
            own[None].repeat(8, 0),
            np.zeros((8, 6)),
            np.zeros(8),
            np.zeros(8),
            [{}] * 8,
        )
    batch = model.replay_buffer.sample(40)
    marked = (batch.observations == 7.0).all(dim=1).numpy()
    assert marked.sum() == 30 and not marked[30:].any()  # 10 of 40 rows are demonstrations
    assert isinstance(demos, ReplayBuffer)
    with pytest.raises(ValueError, match="demo_fraction"):
        SACfD("MlpPolicy", venv, demos=demos, demo_fraction=1.0)


def test_dagger_fits_ppc_on_the_states_it_visits(tmp_path):
    """After a few iterations the network's action is much closer to PPC's than the
    untrained network's was, on observations neither has seen (other seeds)."""
    from stable_baselines3 import PPO

    from ppc_marl.policies import PPCPolicy
    from ppc_marl.rl.imitation import DaggerSettings, dagger

    venv = SharedPolicyVecEnv("default", n_copies=4, seed=11, max_cycles=50)
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs={"net_arch": [64, 64]})
    probe = SharedPolicyVecEnv("default", n_copies=4, seed=99, max_cycles=50)
    expert = PPCPolicy(probe)
    obs, rows, labels = probe.reset(), [], []
    for _ in range(50):
        rows.append(obs)
        labels.append(expert.predict(obs)[0])  # along the episode: PPC's memory is set
        obs = probe.step(labels[-1])[0]
    rows, target = np.concatenate(rows), np.clip(np.concatenate(labels), -1, 1)

    def error() -> float:
        act = model.predict(rows, deterministic=True)[0]
        return float(np.mean((act - target) ** 2))

    before = error()
    seen = []
    # expert_decay 1: every copy driven by PPC (behaviour cloning), the states of `rows`
    settings = DaggerSettings(
        rollout_steps=50, gradient_steps=300, batch_size=256, expert_decay=1.0
    )
    dagger(model, venv, 3 * 50 * 16, settings, on_iteration=lambda m: seen.append(error()))
    assert model.num_timesteps == 3 * 50 * 16 and len(seen) == 3
    assert seen[-1] < seen[0] < before and seen[-1] < 0.5 * before, (before, seen)
    with pytest.raises(ValueError, match="unknown.*nope"):
        DaggerSettings.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="expert_decay"):
        DaggerSettings.from_dict({"expert_decay": 1.5})


def test_resume_continues_up_to_the_total(runs, tmp_path):
    first = yaml.safe_load((runs["ppo"] / "config.yaml").read_text())["trained_timesteps"]
    total = first + 256  # two more rollouts of 128 agent-steps
    run = _train(
        "ppo", tmp_path, name="resumed", total_timesteps=total, resume=runs["ppo"] / "model.zip"
    )
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert total <= cfg["trained_timesteps"] < total + 128
    assert cfg["interrupted"] is False
    assert (run / "model.zip").is_file() and (run / "monitor.csv").is_file()


def test_resume_into_its_own_folder_appends_to_the_monitor(tmp_path):
    run = _train("ppo", tmp_path, name="grow")
    before = (run / "monitor.csv").read_text().splitlines()
    wall = yaml.safe_load((run / "config.yaml").read_text())["wall_seconds"]
    first = yaml.safe_load((run / "config.yaml").read_text())["trained_timesteps"]
    _train("ppo", tmp_path, name="grow", total_timesteps=first + 256, resume=run / "model.zip")
    after = (run / "monitor.csv").read_text().splitlines()
    assert after[: len(before)] == before and len(after) > len(before)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["trained_timesteps"] >= first + 256 and cfg["wall_seconds"] >= wall


def test_an_existing_run_is_never_overwritten_silently(tmp_path):
    run = _train("ppo", tmp_path, name="keep")
    monitor = (run / "monitor.csv").read_bytes()
    model = (run / "model.zip").read_bytes()
    with pytest.raises(FileExistsError, match="keep"):
        _train("ppo", tmp_path, name="keep")
    with pytest.raises(FileNotFoundError, match="nope.zip"):
        _train("ppo", tmp_path, name="keep", resume=tmp_path / "nope.zip")
    with pytest.raises(ValueError, match="no_such_scenario"):
        training.train(
            "ppo",
            "no_such_scenario",
            name="keep",
            runs_dir=tmp_path,
            config_dir=str(CONFIGS),
            progress=False,
        )
    assert (run / "monitor.csv").read_bytes() == monitor  # nothing was written
    assert (run / "model.zip").read_bytes() == model
    _train("ppo", tmp_path, name="keep", overwrite=True, seed=1)
    assert yaml.safe_load((run / "config.yaml").read_text())["seed"] == 1


def test_an_interrupted_run_saves_a_resumable_model(tmp_path, monkeypatch):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 128:
                raise KeyboardInterrupt
            return True

    monkeypatch.setattr(training, "_progress_callback", lambda total: Interrupt())
    run = training.train(
        "ppo",
        "default",
        name="cut",
        total_timesteps=1024,
        runs_dir=tmp_path,
        config_dir=str(CONFIGS),
        progress=True,
        overrides=OVERRIDES["ppo"],
    )
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["interrupted"] is True and 128 <= cfg["trained_timesteps"] < 1024
    monkeypatch.undo()
    _train("ppo", tmp_path, name="cut", total_timesteps=512, resume=run / "model.zip")
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["interrupted"] is False and cfg["trained_timesteps"] >= 512


def test_train_command_lines_share_one_parser(capsys):
    import subprocess
    import sys

    from ppc_marl.rl.options import add_train_arguments

    script = subprocess.run(
        [sys.executable, str(REPO / "baselines" / "train.py"), "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    import argparse

    opts = [a.option_strings for a in add_train_arguments(argparse.ArgumentParser())._actions]
    for flags in opts:
        for flag in flags:
            assert flag in script, flag
    with pytest.raises(SystemExit):
        cli_main(["train", "ppo", "--timesteps", "0"])
    assert "--timesteps" in capsys.readouterr().err


def test_unknown_algo_is_rejected():
    with pytest.raises(ValueError, match="a2c"):
        training.load_config("a2c", "default", CONFIGS)
    with pytest.raises(ValueError, match="a2c"):
        training.train("a2c", "default", config_dir=str(CONFIGS), progress=False)


def test_configs_exist_for_every_algo():
    for algo in training.ALGOS:
        cfg = training.load_config(algo, "default", CONFIGS)
        assert int(cfg["total_timesteps"]) > 0
        # an unknown scenario falls back to the `default` entry
        assert training.load_config(algo, "no_such_scenario", CONFIGS) == cfg


# ---------------------------------------------------------------------------- residual
def test_residual_action_is_bounded_by_beta():
    rng = np.random.default_rng(0)
    for beta in (0.05, 0.1, 0.5, 1.0):
        a_ppc = rng.uniform(-1.5, 1.5, (500, 6))  # PPC's own may sit outside [-1, 1]
        a_rl = rng.normal(0, 1, (500, 6)) * rng.choice([0.1, 1.0, 1e3], (500, 6))
        a = residual_action(a_ppc, a_rl, beta)
        assert a.dtype == np.float32 and a.shape == (500, 6)
        assert (np.abs(a) <= 1).all()
        dev = np.abs(a.astype(np.float64) - np.clip(a_ppc, -1, 1))
        assert dev.max() <= beta + 1e-6
        # |a_rl| >> 1 pushes exactly beta towards its sign (until the limit)
        big = np.abs(a_rl) > 1
        hand = np.clip(a_ppc + beta * np.sign(a_rl), -1, 1)
        np.testing.assert_allclose(a[big], hand[big], atol=1e-6)
    # a zero residual is PPC's clipped action
    a_ppc = rng.uniform(-2, 2, (50, 6))
    np.testing.assert_allclose(
        residual_action(a_ppc, np.zeros((50, 6)), 0.3), np.clip(a_ppc, -1, 1), atol=1e-7
    )


@pytest.mark.parametrize("monitored", [False, True])
def test_residual_vec_env_applies_ppc_plus_at_most_beta(monitored):
    beta = 0.1
    inner = SharedPolicyVecEnv("default", n_copies=2, seed=4)
    venv = ResidualVecEnv(VecMonitor(inner) if monitored else inner, beta=beta)
    ppc = ppc_marl.PPCPolicy(inner)  # our own PPC, fed the same observations
    obs = venv.reset()
    rng = np.random.default_rng(1)
    for k in range(6):
        a_ppc, _ = ppc.predict(obs)
        a_rl = rng.normal(0, 5, (venv.num_envs, 6)).astype(np.float32)  # mostly |a| >> 1
        if k == 0:
            a_rl[:] = 0.0
        obs, _, _, _ = venv.step(a_rl)
        applied = (inner.last_u / inner.action_scale).reshape(-1, 6)
        dev = np.abs(applied - np.clip(a_ppc.astype(np.float64), -1, 1))
        assert dev.max() <= beta + 1e-6, f"step {k}"
        if k == 0:
            np.testing.assert_allclose(applied, np.clip(a_ppc, -1, 1), atol=1e-6)
        else:
            hand = np.clip(a_ppc + beta * np.clip(a_rl, -1, 1), -1, 1)
            np.testing.assert_allclose(applied, hand, atol=1e-6)


def test_residual_beta_is_validated():
    for beta in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="beta"):
            ResidualVecEnv(SharedPolicyVecEnv("default"), beta=beta)


# ---------------------------------------------------------------------------- evaluation
ROW_KEYS = set(evaluation.METRICS) | {
    "policy",
    "kind",
    "scenario",
    "seed",
    "steps",
    "policy_error",
}


def test_ppc_holds_and_zero_does_not():
    report = ppc_marl.evaluate("ppc", "default", episodes=3, seed=0)
    assert report.trace is None  # no trace unless asked
    rows = report.episodes
    assert [r["seed"] for r in rows] == [0, 1, 2]
    steps = ppc_marl.load_scenario("default").n_steps  # 10 s / 20 ms
    for r in rows:
        assert set(r) == ROW_KEYS
        assert r["policy"] == "ppc" and r["kind"] == "analytic" and r["scenario"] == "default"
        assert r["envelopes_held"] is True and r["collision"] is False
        assert r["connectivity_loss"] is False
        assert r["steps"] == steps
        assert r["edge_steps_inside"] == 1.0
        assert 0 < r["min_margin"] <= 1
        assert r["integral_u2"] > 0
        assert r["policy_error"] is None
    assert report.violations == []
    zero = ppc_marl.evaluate("zero", "default", episodes=3, seed=0).episodes
    for r in zero:
        assert set(r) == ROW_KEYS
        assert r["policy"] == "zero"
        assert r["envelopes_held"] is False
        assert r["integral_u2"] == 0.0 and r["saturation_fraction"] == 0.0
        assert 1 <= r["steps"] <= steps


def test_evaluation_episodes_are_the_parallel_envs_seeded_episodes():
    """Each row's episode is ``parallel_env().reset(seed=seed)`` under the same policy."""
    seeds, cycles = [5, 6], 100
    # seeds are consecutive: one evaluate call covers them
    rows = ppc_marl.evaluate(
        "ppc", "default", episodes=len(seeds), seed=seeds[0], max_cycles=cycles
    ).episodes
    scn = ppc_marl.load_scenario("default")
    for row, s in zip(rows, seeds, strict=True):
        env = ppc_marl.parallel_env("default", max_cycles=cycles)
        pol = ppc_marl.PPCPolicy(env)
        obs, _ = env.reset(seed=s)
        ret, u2, steps = 0.0, 0.0, 0
        while env.agents:
            act = pol.act(obs)
            u = np.clip(np.stack(list(act.values())), -1, 1) * env.action_scale
            u2 += float((u**2).sum()) * scn.control_period
            obs, rew, _, _, _ = env.step(act)
            ret += float(np.mean(list(rew.values())))
            steps += 1
        assert row["seed"] == s
        assert row["steps"] == steps, f"seed {s}"
        assert row["return"] == pytest.approx(ret, rel=1e-5, abs=1e-5), f"seed {s}"
        assert row["integral_u2"] == pytest.approx(u2, rel=1e-5), f"seed {s}"
        assert row["min_margin"] == pytest.approx(env.episode_min_margin.min(), rel=1e-6)


@pytest.mark.parametrize("algo", training.ALGOS)
def test_evaluate_a_trained_model_folder(runs, algo):
    report = ppc_marl.evaluate(str(runs[algo]), "default", episodes=2, seed=0, max_cycles=CYCLES)
    rows = report.episodes
    assert len(rows) == 2
    for r in rows:
        assert set(r) == ROW_KEYS
        assert r["policy"] == algo and r["kind"] == algo
        assert 1 <= r["steps"] <= CYCLES
        assert all(math.isfinite(r[k]) for k in ("return", "integral_u2", "min_margin"))


def test_resolve_policy_rejects_an_unknown_spec(tmp_path):
    from ppc_marl.evaluation import resolve_policy

    venv = SharedPolicyVecEnv("default")
    with pytest.raises(ppc_marl.PolicyError, match="no_such_policy"):
        resolve_policy("no_such_policy", venv)
    with pytest.raises(ppc_marl.PolicyError, match="not_a_model"):
        resolve_policy(str(tmp_path / "not_a_model"), venv)
    # a .zip that is not there, or a run folder without model.zip
    with pytest.raises(ppc_marl.PolicyError, match="no model file"):
        resolve_policy(str(tmp_path / "missing.zip"), venv)
    with pytest.raises(ppc_marl.PolicyError, match="no model file"):
        resolve_policy(str(tmp_path), venv)


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_run_evaluation_writes_tables_map_and_figures(runs, tmp_path):
    import matplotlib.pyplot as plt

    out = tmp_path / "eval"
    model = str(runs["ppo"])
    res = evaluation.run_evaluation(
        out=out,
        episodes=3,
        policies=["ppc", "zero", model],
        periods=(0.02,),
        scales=(1.0,),
        map_episodes=2,
        workers=1,
    )
    rows = _read_csv(out / "episodes.csv")
    assert len(rows) == 3 * 3
    assert ROW_KEYS <= set(rows[0])
    names = [r["policy"] for r in rows]
    assert sorted(set(names)) == sorted({"ppc", "zero", "ppo"})
    for name in ("ppc", "zero", "ppo"):
        mine = [r for r in rows if r["policy"] == name]
        assert sorted(int(r["seed"]) for r in mine) == [0, 1, 2]
    assert all(r["envelopes_held"] == "True" for r in rows if r["policy"] == "ppc")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes_per_policy"] == 3
    per = summary["summary"]["default"]
    assert set(per) == {"ppc", "zero", "ppo"}
    assert per["ppc"]["envelopes_held"] == 1.0 and per["zero"]["envelopes_held"] == 0.0
    assert per["ppc"]["episodes"] == 3
    md = (out / "summary.md").read_text()
    assert "| ppc |" in md and "| zero |" in md and "Guarantee map" in md
    grid = _read_csv(out / "guarantee_map.csv")
    assert list(grid[0]) == ["policy", "control_period", "disturbance_scale", "violation_rate"]
    # the map covers the policies that are not plain baselines: ppc and the model
    assert sorted(r["policy"] for r in grid) == ["ppc", "ppo"]
    for r in grid:
        assert float(r["control_period"]) == 0.02 and float(r["disturbance_scale"]) == 1.0
        assert 0.0 <= float(r["violation_rate"]) <= 1.0
    assert float(next(r for r in grid if r["policy"] == "ppc")["violation_rate"]) == 0.0
    assert res["guarantee_map"] and len(res["guarantee_map"]) == 2
    pngs = sorted(out.glob("*.png"))
    assert {"errors_vs_envelopes.png", "satisfaction_default.png", "guarantee_map.png"} <= {
        p.name for p in pngs
    }
    for p in pngs:
        img = plt.imread(p)
        assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50


def test_cli_evaluate_returns_zero(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = cli_main(
        [
            "evaluate",
            "--out",
            str(out),
            "--episodes",
            "2",
            "--policies",
            "ppc",
            "--periods",
            "0.02",
            "--scales",
            "1",
            "--map-episodes",
            "1",
            "--workers",
            "1",
            "--no-plots",
        ]
    )
    assert rc == 0
    rows = _read_csv(out / "episodes.csv")
    assert [r["policy"] for r in rows] == ["ppc", "ppc"]
    assert (out / "summary.json").is_file() and (out / "summary.md").is_file()
    assert len(_read_csv(out / "guarantee_map.csv")) == 1
    assert not list(out.glob("*.png"))
    assert "ppc" in capsys.readouterr().out
