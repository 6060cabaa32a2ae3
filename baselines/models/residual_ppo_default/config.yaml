name: residual_ppo_default
algo: residual_ppo
scenario: default
seed: 0
beta: 0.1
n_copies: 32
total_timesteps: 2000000
reward_weights:
  distance: 20.0
  orientation: 10.0
  effort: 1.0
  band: 0.0
policy_kwargs:
  net_arch:
  - 64
  - 64
  log_std_init: -2.0
hyperparameters:
  n_steps: 256
  batch_size: 4096
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
trained_timesteps: 2031616
wall_seconds: 92.7
judging_seconds: 35.7
command: train.py residual_ppo --name residual_ppo_default --configs /tmp/train_src/baselines/configs
  --runs runs --no-progress --overwrite
interrupted: false
