"""Team distributions (issue 24 item 1): the distribution env reproduces the single env
copy by copy, in both forms, across episode boundaries; bad input names the field."""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl
from ppc_marl.environments.parallel import FormationParallelEnv
from ppc_marl.environments.teams import TeamBatchEnv
from ppc_marl.scenario.distribution import TeamDistribution

torch = pytest.importorskip("torch")
torch.set_num_threads(1)  # small networks on a shared 2-core machine: threads only spin


def _single_run(scn, seed, actions, n_slots, max_cycles, stream=None):
    """One team in the single ParallelEnv: its observations and rewards per step, the
    step at which its episode ended (or None) and its stream afterwards."""
    env = FormationParallelEnv(scn, n_slots=n_slots, max_cycles=max_cycles)
    if stream is None:
        obs, _ = env.reset(seed=seed)
    else:
        env.engine.state.stream[0] = stream
        obs, _ = env.reset()
    agents = env.possible_agents
    seen, rewards, end = [np.stack([obs[a] for a in agents])], [], None
    for t, act in enumerate(actions):
        obs, rew, term, trunc, _ = env.step({a: act[i] for i, a in enumerate(agents)})
        rewards.append(np.array([rew[a] for a in agents], np.float32))
        if any(term.values()) or any(trunc.values()):
            end = t
            break
        seen.append(np.stack([obs[a] for a in agents]))
    return seen, rewards, end, env.engine.state.stream[0].copy()


def _check_copy_by_copy(teams, n_copies, seed, steps, max_cycles, rng):
    venv = TeamBatchEnv(teams, n_copies=n_copies, seed=seed, max_cycles=max_cycles)
    obs = venv.reset()
    acts = rng.uniform(-0.3, 0.3, size=(steps, venv.num_envs, 6))
    got_obs, got_rew, got_done = [obs], [], []
    first_teams = [venv.team(c) for c in range(n_copies)]
    for t in range(steps):
        o, r, d, _ = venv.step(acts[t])
        got_obs.append(o)
        got_rew.append(r)
        got_done.append(d)
    for c in range(n_copies):
        rows = slice(venv.offsets[c], venv.offsets[c + 1])
        scn, stream, t0, episodes = first_teams[c], None, 0, 0
        while t0 < steps:
            seen, rewards, end, stream = _single_run(
                scn, seed + c, acts[t0:, rows], teams.n_slots, max_cycles, stream
            )
            np.testing.assert_array_equal(got_obs[t0][rows], seen[0])  # the first obs
            for k in range(len(rewards)):
                np.testing.assert_array_equal(got_rew[t0 + k][rows], rewards[k])
                if k + 1 < len(seen):
                    np.testing.assert_array_equal(got_obs[t0 + k + 1][rows], seen[k + 1])
                assert got_done[t0 + k][rows].all() == (end == k)
            if end is None:
                break
            t0 += end + 1
            episodes += 1
            scn = (
                teams.episode_team(int(venv.sizes[c]), seed + c, episodes)
                if teams.per_episode
                else scn
            )
        assert episodes >= 1, "every copy crossed an episode boundary"
    return venv


def test_trees_drawn_per_episode_reproduce_the_single_env_copy_by_copy():
    teams = TeamDistribution(n_agents=(2, 8), max_degree=(2, 4))
    rng = np.random.default_rng(24301)
    venv = _check_copy_by_copy(teams, 9, 24310, 14, 6, rng)
    assert sorted(set(venv.sizes.tolist())) == list(range(2, 9))
    assert venv.num_envs == int(venv.sizes.sum())
    assert venv.observation_space.shape == (16 + 4 * 17,)


def test_a_list_of_scenarios_reproduces_the_single_env_copy_by_copy():
    teams = TeamDistribution(scenarios=["default", "star_n5", "chain_n8"])
    rng = np.random.default_rng(24302)
    venv = _check_copy_by_copy(teams, 5, 24320, 12, 5, rng)
    assert venv.sizes.tolist() == [4, 5, 8, 4, 5]
    assert [venv.team(c).name for c in range(5)] == [
        "default", "star_n5", "chain_n8", "default", "star_n5"
    ]  # fmt: skip


def test_episode_teams_cover_the_ranges_and_are_deterministic():
    teams = TeamDistribution(n_agents=(2, 8), max_degree=(2, 4))
    degrees = set()
    for seed in range(24330, 24370):
        for n in (2, 5, 8):
            scn = teams.episode_team(n, seed, 0)
            assert scn.n_agents == n
            assert scn.graph.max_degree <= min(4, n - 1)
            degrees.add(int(scn.graph.max_degree))
            again = TeamDistribution(n_agents=(2, 8)).episode_team(n, seed, 0)
            np.testing.assert_array_equal(again.edges, scn.edges)
    assert degrees == {1, 2, 3, 4}
    a, b = teams.episode_team(8, 24371, 0), teams.episode_team(8, 24371, 1)
    assert a.tree_seed != b.tree_seed


def test_later_episodes_draw_new_trees():
    teams = TeamDistribution(n_agents=8, max_degree=4)
    venv = TeamBatchEnv(teams, n_copies=1, seed=24380, max_cycles=2)
    venv.reset()
    names = {venv.team(0).name}
    for _ in range(6):
        venv.step(np.zeros((venv.num_envs, 6)))
        names.add(venv.team(0).name)
    assert len(names) >= 3


def test_the_sb3_vec_env_and_the_graph_policy_train_on_it():
    from stable_baselines3 import PPO

    from ppc_marl.rl.graph_policy import graph_policy_kwargs
    from ppc_marl.rl.vec_env import TeamsVecEnv

    venv = TeamsVecEnv({"n_agents": [2, 6], "max_degree": [2, 4]}, n_copies=5, seed=24390)
    assert venv.num_envs == 2 + 3 + 4 + 5 + 6
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=40,
        n_epochs=1,
        seed=24391,
        policy_kwargs=graph_policy_kwargs({"net_arch": [16]}, hidden=16, features_dim=16),
    )
    model.learn(total_timesteps=3 * 8 * venv.num_envs)
    assert model.num_timesteps >= 3 * 8 * venv.num_envs
    assert venv.get_attr("max_cycles") == [venv.max_cycles] * venv.num_envs


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(), "either scenarios"),
        (dict(scenarios=["default"], n_agents=(2, 4)), "either scenarios"),
        (dict(n_agents=(1, 4)), "n_agents must satisfy 2 <= lo"),
        (dict(n_agents=(5, 4)), "n_agents must satisfy"),
        (dict(n_agents=(2, 8), max_degree=(1, 3)), "max_degree must satisfy 2 <= lo"),
        (dict(n_agents=(2, 8), n_slots=3), "n_slots must be >= .* \\(4\\)"),
        (dict(n_agents=(2, 8), base="paper_n4"), "gives its formation"),
    ],
)
def test_bad_distributions_name_the_field(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        TeamDistribution(**kwargs)


def test_bad_env_input_names_the_field():
    with pytest.raises(ValueError, match="unknown keys \\['sizes'\\]"):
        TeamDistribution.from_spec({"sizes": [2, 3]})
    with pytest.raises(TypeError, match="unexpected keyword"):
        TeamDistribution(n_agents=(2, 3), bogus=1)
    teams = TeamDistribution(n_agents=(2, 3))
    with pytest.raises(ValueError, match="n_slots"):
        TeamBatchEnv(teams, n_copies=2, n_slots=6)
    with pytest.raises(ValueError, match="n_copies must be >= 1"):
        TeamBatchEnv(teams, n_copies=0)
    venv = TeamBatchEnv(teams, n_copies=2, seed=24395)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((venv.num_envs, 6)))
    venv.reset()
    a = np.zeros((venv.num_envs, 6))
    a[3, 2] = np.nan  # copy 1 (3 agents from row 2), agent_1
    with pytest.raises(ValueError, match="entry 3 \\(copy 1, agent_1\\)"):
        venv.step(a)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((venv.num_envs + 1, 6)))
    assert ppc_marl.scenario.distribution.TeamDistribution is TeamDistribution


def test_dagger_trains_the_graph_policy_on_a_team_distribution(tmp_path, monkeypatch):
    """A short curriculum run: DAgger on trees of 2..6 agents drawn per episode. On
    held-out teams, driving them itself, the trained network is much closer to PPC's
    action than the untrained one (DAgger's own measure), and the run records its teams
    and its net."""
    import torch
    import yaml
    from stable_baselines3 import PPO

    from ppc_marl.rl.imitation import TeamExpert, _mean_action
    from ppc_marl.rl.training import train
    from ppc_marl.rl.vec_env import TeamsVecEnv

    monkeypatch.setenv("PPC_MARL_TORCH_THREADS", "1")  # small nets: threads only spin
    teams = {"n_agents": [2, 6], "max_degree": [2, 4]}
    over = {
        "teams": teams,
        "n_copies": 5,
        "total_timesteps": 5 * 50 * 20,
        "curve_every": 10**9,
        "curve_episodes": 1,
        "graph": {"hidden": 32, "features_dim": 32},
        "policy_kwargs": {"net_arch": [32], "log_std_init": -3.0},
        "hyperparameters": {"rollout_steps": 50, "gradient_steps": 200, "batch_size": 64},
    }
    run = train(
        "dagger", "default", name="dg", seed=24399, runs_dir=tmp_path,
        progress=False, overrides=over, net="graph",
    )  # fmt: skip
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["net"] == "graph" and cfg["teams"]["n_agents"] == [2, 6]
    trained = PPO.load(run / "model.zip", device="cpu")

    def on_policy_error(model) -> float:
        held_out = TeamsVecEnv(teams, n_copies=5, seed=24400)  # trees never trained on
        expert, obs, err = TeamExpert(held_out), held_out.reset(), []
        for _ in range(40):
            y = np.clip(expert.predict(obs)[0], -1, 1)
            with torch.no_grad():
                a = np.clip(_mean_action(model.policy, torch.as_tensor(obs)).numpy(), -1, 1)
            err.append(((a - y) ** 2).mean())
            obs = held_out.step(a.astype(np.float32))[0]
        return float(np.mean(err))

    fresh = PPO("MlpPolicy", TeamsVecEnv(teams, 1), seed=24399, policy_kwargs=trained.policy_kwargs)
    assert on_policy_error(trained) < 0.5 * on_policy_error(fresh)
    with pytest.raises(ValueError, match="residual_ppo cannot train on a team distribution"):
        train("residual_ppo", "default", name="r", runs_dir=tmp_path, progress=False,
              overrides={"teams": {"n_agents": [2, 3]}})  # fmt: skip
    assert not (tmp_path / "r").exists()  # refused before anything was written
