"""FormationTorchRLEnv: TorchRL's own spec checker, and the same episodes as the batched
env it is built on (observations, rewards, ends, terminal observations, seeds)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the torchrl extra")
pytest.importorskip("torchrl", reason="the torchrl extra")

from torchrl.envs.utils import check_env_specs  # noqa: E402

import ppc_marl  # noqa: E402
from ppc_marl.task.termination import REASONS  # noqa: E402

SCN = "default"


@pytest.mark.parametrize("scenario", ["default", "chain_n8", "star_n5"])
def test_torchrl_check_env_specs(scenario):
    env = ppc_marl.FormationTorchRLEnv(scenario, n_copies=3, seed=0)
    check_env_specs(env)
    td = env.rollout(40, break_when_any_done=False)
    n = env.n_agents
    assert td.batch_size == torch.Size([3, 40])
    assert td["next", "agents", "observation"].shape[:3] == (3, 40, n)
    assert td["next", "agents", "reward"].shape == (3, 40, n, 1)
    assert td["next", "agents", "info", "cost"].shape == (3, 40, n, 1)
    assert td["next", "state"].shape == (3, 40, 13 * n + 1)
    assert torch.isfinite(td["next", "agents", "observation"]).all()


def _paired(n_copies=4, seed=3, **kw):
    tenv = ppc_marl.FormationTorchRLEnv(SCN, n_copies=n_copies, seed=seed, **kw)
    venv = ppc_marl.FormationBatchEnv(SCN, n_copies=n_copies, seed=seed, **kw)
    return tenv, venv


def test_torchrl_env_is_the_batched_env_with_autoreset():
    """Random actions that end many episodes: every step's next observation, reward,
    cost and ends equal the batched env's (its terminal observation for an episode that
    ended), and after TorchRL's reset the new episode's first observation."""
    tenv, venv = _paired()
    b, n = 4, tenv.n_agents
    td = tenv.reset()
    obs = venv.reset()
    np.testing.assert_array_equal(td["agents", "observation"].numpy().reshape(b * n, -1), obs)
    rng = np.random.default_rng(0)
    ended_total = 0
    for _ in range(60):
        a = rng.uniform(-1, 1, (b * n, 6)).astype(np.float32)
        td.set(("agents", "action"), torch.from_numpy(a.reshape(b, n, 6)))
        td, td_next_root = tenv.step_and_maybe_reset(td)
        nxt = td["next"]
        obs, rew, dones, infos = venv.step(a)
        done = dones.reshape(b, n)[:, 0]
        np.testing.assert_array_equal(nxt["done"].numpy()[:, 0], done)
        np.testing.assert_array_equal(nxt["agents", "reward"].numpy().reshape(-1), rew)
        np.testing.assert_allclose(
            nxt["agents", "info", "cost"].numpy().reshape(b, n), venv.last_costs, rtol=1e-6
        )
        term = nxt["terminated"].numpy()[:, 0]
        np.testing.assert_array_equal(term, venv.last_terminated & done)
        np.testing.assert_array_equal(nxt["truncated"].numpy()[:, 0], done & ~term)
        reasons = [REASONS[c] if c else None for c in nxt["reason"].numpy()[:, 0]]
        assert reasons == venv.last_reasons
        expect_next = obs.copy()
        for e, info in enumerate(infos):
            if "terminal_observation" in info:
                expect_next[e] = info["terminal_observation"]
        got = nxt["agents", "observation"].numpy().reshape(b * n, -1)
        np.testing.assert_array_equal(got, expect_next)
        # after the reset TorchRL sent for the copies that ended: the batched env's obs
        root = td_next_root["agents", "observation"].numpy().reshape(b * n, -1)
        np.testing.assert_array_equal(root, obs)
        ended_total += int(done.sum())
        td = td_next_root
    assert ended_total > 5  # the test saw many episode ends


def test_torchrl_state_is_the_team_state():
    tenv = ppc_marl.FormationTorchRLEnv(SCN, n_copies=2, seed=1)
    td = tenv.reset()
    x = tenv.venv.engine.state.x
    state = td["state"].numpy()
    np.testing.assert_allclose(state[:, :-1], x.reshape(2, -1).astype(np.float32))
    assert (state[:, -1] == 0).all()
    td.set(("agents", "action"), torch.zeros(2, tenv.n_agents, 6))
    nxt = tenv.step(td)["next"]
    period = tenv.venv.engine.setup.physics.substeps * tenv.venv.engine.setup.physics.dt
    np.testing.assert_allclose(nxt["state"].numpy()[:, -1], period, rtol=1e-6)


def test_torchrl_partial_reset_restarts_only_the_masked_copies():
    tenv = ppc_marl.FormationTorchRLEnv(SCN, n_copies=3, seed=5, terminate_on=())
    td = tenv.reset()
    td.set(("agents", "action"), torch.zeros(3, tenv.n_agents, 6))
    td = tenv.step(td)["next"]
    before = td["agents", "observation"].clone()
    mask = torch.tensor([[False], [True], [False]])
    out = tenv.reset(td.clone().set("_reset", mask))
    after = out["agents", "observation"]
    assert torch.equal(after[0], before[0]) and torch.equal(after[2], before[2])
    assert not torch.equal(after[1], before[1])
    assert out["state"][1, -1] == 0 and out["state"][0, -1] > 0


def test_torchrl_set_seed_gives_the_batched_env_episodes():
    tenv = ppc_marl.FormationTorchRLEnv(SCN, n_copies=2)
    tenv.set_seed(11)
    td = tenv.reset()
    venv = ppc_marl.FormationBatchEnv(SCN, n_copies=2, seed=11)
    np.testing.assert_array_equal(
        td["agents", "observation"].numpy().reshape(2 * tenv.n_agents, -1), venv.reset()
    )


def test_torchrl_bad_input_is_named():
    tenv = ppc_marl.FormationTorchRLEnv(SCN, n_copies=2, seed=0)
    td = tenv.reset()
    a = torch.zeros(2, tenv.n_agents, 6)
    a[1, 2, 0] = float("nan")
    td.set(("agents", "action"), a)
    with pytest.raises(ValueError, match=r"copy 1, agent_2"):
        tenv.step(td)
    with pytest.raises(TypeError, match="nonsense"):
        ppc_marl.FormationTorchRLEnv(SCN, n_copies=2, nonsense=1)


def test_import_ppc_marl_loads_no_torch():
    code = (
        "import sys, ppc_marl\n"
        "print(sorted(m for m in ('torch', 'torchrl', 'tensordict') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


# ---------------------------------------------------------------------------- PettingZoo route
@pytest.mark.parametrize("scenario", ppc_marl.scenario_names())
def test_pettingzoo_wrapper_takes_the_env_without_glue(scenario):
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(ppc_marl.parallel_env(scenario), use_mask=False)
    check_env_specs(env)
    env.set_seed(0)
    torch.manual_seed(0)  # the rollout's random actions
    td = env.rollout(5)  # random full-force actions may end a 100-body episode sooner
    assert 1 <= td.shape[0] <= 5
    n = len(env.group_map["agent"])
    assert td["next", "agent", "info", "cost"].shape[:2] == (td.shape[0], n)


# ---------------------------------------------------------------------------- BenchMARL
@pytest.mark.parametrize("algorithm", ["mappo", "ippo"])
def test_benchmarl_trains_and_logs_the_cost(tmp_path, algorithm):
    pytest.importorskip("benchmarl", reason="the torchrl extra")
    from ppc_marl.rl.benchmarl_run import main

    out = tmp_path / algorithm
    argv = ["--max-frames", "600", "--frames-per-batch", "300", "--envs-per-worker", "3"]
    assert main([*argv, "--algorithm", algorithm, "--out", str(out)]) == 0
    costs = list(out.rglob("collection_agents_info_cost.csv"))
    assert len(costs) == 1
    rows = costs[0].read_text().strip().splitlines()
    assert len(rows) == 2  # one value per iteration
    assert all(float(r.split(",")[-1]) >= 0 for r in rows)
    assert list(out.rglob("checkpoint_600.pt"))


def test_exported_benchmarl_actor_is_the_policy_and_is_judged(tmp_path):
    """The numpy actor of --export gives BenchMARL's own deterministic action (tanh of the
    TanhNormal's loc); ppc-marl evaluate scores the folder; the curve has a point per batch."""
    pytest.importorskip("benchmarl", reason="the torchrl extra")
    import yaml
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from ppc_marl.evaluation.curves import read_curve
    from ppc_marl.evaluation.policy_spec import numpy_actor
    from ppc_marl.rl.benchmarl_run import actor_weights, run_benchmarl

    export = tmp_path / "mappo_tiny"
    res = run_benchmarl(
        max_frames=600,
        frames_per_batch=300,
        envs_per_worker=3,
        out=tmp_path / "bm",
        export=export,
        hyper={"experiment.on_policy_n_minibatch_iters": 2},
    )
    policy = res["experiment"].policy
    # the task gives the chain's 2 slots (16 own entries + 2 x 17), not the env's padded 4
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(5, 4, 50)), dtype=torch.float32)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = policy(TensorDict({("agents", "observation"): obs}, batch_size=[5]))
    theirs = td["agents", "action"].numpy().reshape(-1, 6)
    ours = numpy_actor(actor_weights(policy))(obs.numpy().reshape(-1, 50))
    np.testing.assert_allclose(ours, theirs, atol=2e-6)
    with np.load(export / "actor.npz") as saved:
        np.testing.assert_array_equal(saved["w0"], actor_weights(policy)["w0"])
    assert yaml.safe_load((export / "config.yaml").read_text())["n_slots"] == 2
    # judged on the env's default observation (4 slots): it reads the first two, which
    # is the same as judging it on an env with exactly 2 slots
    rep = ppc_marl.evaluate(str(export), "default", episodes=2, max_cycles=10)
    assert rep.policy == "mappo_tiny" and rep.kind == "mappo"
    tight = ppc_marl.evaluate(str(export), "default", episodes=2, max_cycles=10, n_slots=2)
    assert rep.episodes == tight.episodes
    steps = [r["agent_steps"] for r in read_curve(export / "learning_curve.csv")]
    assert steps == [0, 300 * 4, 600 * 4]  # before each batch, then at the end
    # a team the actor was not sized for is refused by name (star_n5: a degree-4 hub)
    with pytest.raises(ppc_marl.PolicyError, match="mappo_tiny.*shape.*4 <= k <= 4"):
        ppc_marl.evaluate(str(export), "star_n5", episodes=1)


def test_benchmarl_task_gives_the_trees_largest_degree_of_slots_unless_told():
    pytest.importorskip("benchmarl", reason="the torchrl extra")
    from ppc_marl.rl.benchmarl_task import task_options

    assert task_options({"scenario": "default", "max_cycles": 9}) == (
        "default",
        {"max_cycles": 9, "n_slots": 2},  # a chain
    )
    assert task_options({"scenario": "star_n5"})[1] == {"n_slots": 4}  # a hub of 4
    assert task_options({"scenario": "default", "n_slots": 4})[1] == {"n_slots": 4}
    assert task_options({})[0] == "default"


def test_benchmarl_task_leaves_out_the_keys_no_algorithm_reads():
    pytest.importorskip("benchmarl", reason="the torchrl extra")
    from torchrl.envs import Compose, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from ppc_marl.rl.benchmarl_task import UNREAD, FormationTask

    task = FormationTask.FORMATION.get_from_yaml()
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    assert {"reason", "truncated"} <= set(env.rollout(2).keys(True, True))  # the env has them
    seen = TransformedEnv(env, Compose(*task.get_env_transforms(env)))
    check_env_specs(seen)
    keys = set(seen.rollout(2).keys(True, True))
    for key in UNREAD:
        assert key not in keys and ("next", key) not in keys
    assert {("next", "done"), ("next", "terminated"), "state", ("next", "state")} <= keys


def test_benchmarl_script_rejects_bad_arguments(tmp_path, capsys):
    pytest.importorskip("benchmarl", reason="the torchrl extra")
    from ppc_marl.rl.benchmarl_run import main

    with pytest.raises(SystemExit):
        main(["--max-frames", "10", "--frames-per-batch", "300", "--out", str(tmp_path)])
    assert "--max-frames (10) must be at least --frames-per-batch (300)" in capsys.readouterr().err
    for flag in (["--n-slots", "2"], ["--export", str(tmp_path / "actor")]):
        out = tmp_path / f"refused{flag[0]}"
        argv = ["--max-frames", "600", "--task", "vmas_navigation", *flag, "--out", str(out)]
        with pytest.raises(SystemExit):
            main(argv)
        assert f"{flag[0]} needs the formation task" in capsys.readouterr().err
        assert not out.exists()  # refused before anything was written
