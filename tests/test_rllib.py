"""RLlib on Ray: the shared-policy PPO script trains on a local Ray with 2 env runners,
and the judge scores its checkpoint like any other policy."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="the rllib extra")
pytest.importorskip("torch", reason="the rllib extra")

import ppc_marl  # noqa: E402
from ppc_marl.rl.rllib_run import load_rllib_policy, main  # noqa: E402


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib") / "ppo"
    assert main(["--iterations", "2", "--num-env-runners", "2", "--out", str(out)]) == 0
    return out


def test_rllib_ppo_trains_and_saves(checkpoint):
    text = (checkpoint / "config.yaml").read_text()
    assert "iterations: 2" in text and "num_env_runners: 2" in text
    policy = load_rllib_policy(checkpoint)
    env = ppc_marl.parallel_env("default")
    obs, _ = env.reset(seed=0)
    rows = np.stack([obs[a] for a in env.agents])
    actions, _ = policy.predict(rows)
    assert actions.shape == (4, 6) and np.all(np.abs(actions) <= 1.0)


def test_the_judge_scores_an_rllib_checkpoint(checkpoint):
    report = ppc_marl.evaluate(str(checkpoint), "default", episodes=2, seed=0, max_cycles=20)
    assert report.kind == "rllib_ppo" and report.summary["episodes"] == 2
    assert len(report.episodes) == 2


def test_rllib_script_refuses_a_used_folder(checkpoint, capsys):
    with pytest.raises(SystemExit):
        main(["--iterations", "1", "--out", str(checkpoint)])
    assert "exists and is not empty" in capsys.readouterr().err


def test_evaluation_on_ray_writes_what_the_local_backend_writes(tmp_path):
    from ppc_marl.evaluation.judge import run_evaluation

    kw = dict(
        policies=["ppc", "zero", "gradient"],
        episodes=3,
        seed=5,
        periods=(0.02, 0.04),
        scales=(1.0,),
        map_episodes=2,
        plots=False,
    )
    run_evaluation(out=tmp_path / "local", workers=1, **kw)
    run_evaluation(out=tmp_path / "ray", backend="ray", **kw)
    files = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "ray").iterdir())
    assert {"episodes.csv", "summary.json", "guarantee_map.csv"} <= set(files)
    for name in files:
        a = (tmp_path / "local" / name).read_bytes()
        assert a == (tmp_path / "ray" / name).read_bytes(), name


def test_evaluation_backend_is_validated(tmp_path):
    from ppc_marl.evaluation.judge import run_evaluation

    with pytest.raises(ValueError, match="backend must be"):
        run_evaluation(out=tmp_path, policies=["ppc"], episodes=1, backend="dask")
