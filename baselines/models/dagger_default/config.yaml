name: dagger_default
algo: dagger
scenario: default
seed: 0
n_copies: 16
total_timesteps: 1000000
curve_every: 100000
policy_kwargs:
  net_arch:
  - 256
  - 256
  log_std_init: -3.0
hyperparameters:
  rollout_steps: 500
  expert_decay: 0.5
  gradient_steps: 3000
  batch_size: 1024
  learning_rate: 0.001
  final_learning_rate: 0.0001
  max_rows: 2000000
trained_timesteps: 1024000
wall_seconds: 400.4
judging_seconds: 3.6
command: train.py dagger --name dagger_default --configs /tmp/train_src/baselines/configs
  --runs runs --no-progress --overwrite
interrupted: false
