name: dagger_graph
algo: dagger
scenario: default
seed: 24500
net: graph
n_copies: 16
total_timesteps: 800000
curve_every: 200000
policy_kwargs:
  net_arch:
  - 128
  - 128
  log_std_init: -3.0
hyperparameters:
  rollout_steps: 500
  expert_decay: 0.5
  gradient_steps: 2000
  batch_size: 512
  learning_rate: 0.001
  final_learning_rate: 0.0001
  max_rows: 2000000
teams:
  n_agents:
  - 2
  - 8
  max_degree:
  - 2
  - 4
curve_episodes: 10
graph:
  hidden: 64
  features_dim: 64
trained_timesteps: 750000
wall_seconds: 1241.2
judging_seconds: 9.2
command: 'ppc_marl.rl.training.train(''dagger'', ''default'', name=''dagger_graph'',
  seed=24500, net=''graph'', overrides={the teams, n_copies, total_timesteps, curve_every,
  curve_episodes, graph, policy_kwargs and hyperparameters recorded in this file});
  stopped by SIGINT at 750,000 agent-steps (interrupted: true), the model saved then'
interrupted: true
