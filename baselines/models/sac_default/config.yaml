name: sac_default
algo: sac
scenario: default
seed: 0
total_timesteps: 50000
policy_kwargs:
  net_arch:
  - 64
  - 64
hyperparameters:
  learning_rate: 0.0003
  buffer_size: 200000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
trained_timesteps: 50000
wall_seconds: 401.8
command: train.py sac --name sac_default --runs runs --no-progress
