name: ppo_lag_default
algo: ppo_lag
scenario: default
seed: 0
cost_limit: 0.0
lr_lambda: 0.01
lambda_init: 0.0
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
wall_seconds: 504.6
judging_seconds: 5.6
command: train.py ppo_lag --name ppo_lag_default --configs /tmp/train_src/baselines/configs
  --runs runs --no-progress --overwrite
interrupted: false
multiplier: 32.0159912109375
