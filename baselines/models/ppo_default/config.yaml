name: ppo_default
algo: ppo
scenario: default
seed: 0
n_copies: 32
total_timesteps: 20000000
policy_kwargs:
  net_arch:
  - 128
  - 128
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
trained_timesteps: 20021248
wall_seconds: 486.3
judging_seconds: 12.8
command: train.py ppo --name ppo_default --configs /tmp/train_src/baselines/configs
  --runs runs --no-progress --overwrite
interrupted: false
