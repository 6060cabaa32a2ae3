name: sac_default
algo: sac
scenario: default
seed: 0
n_copies: 16
total_timesteps: 4000000
policy_kwargs:
  net_arch:
  - 128
  - 128
  log_std_init: -2.0
hyperparameters:
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 20000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
trained_timesteps: 4000000
wall_seconds: 1085.3
judging_seconds: 5.9
command: train.py sac --name sac_default --configs /tmp/train_src/baselines/configs
  --runs runs --no-progress --overwrite
interrupted: false
