name: sacfd_default
algo: sacfd
scenario: default
seed: 0
n_copies: 16
total_timesteps: 2000000
demo_steps: 2000
demo_fraction: 0.5
bc_weight: 1.0
curve_every: 100000
policy_kwargs:
  net_arch:
  - 256
  - 256
hyperparameters:
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 0
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
trained_timesteps: 400000
wall_seconds: 191.4
selected_checkpoint: 'checkpoints/model_400000_steps.zip of a run stopped at about
  850,000 agent-steps: the last point of its learning curve (seeds 100000-100019)
  at which every episode held; later points fell to 0.25-0.55 held'
command: train.py sacfd --name sacfd_default --configs baselines/configs --runs runs
  --no-progress --overwrite (stopped at about 850,000 agent-steps)
interrupted: true
