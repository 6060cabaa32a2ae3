# PPO-Lagrangian with parameter sharing: PPO on (r - lambda c) / (1 + lambda), the
# multiplier lambda ascending on (episode cost - cost_limit) after every rollout
# (ppc_marl/rl/lagrangian.py). Everything else as ppo.yaml, for a like-for-like pair.
default:
  cost_limit: 0.0              # per agent and episode: no envelope left, no collision
  lr_lambda: 0.01              # dual step per rollout, per unit of episode cost
  lambda_init: 0.0
  n_copies: 32
  total_timesteps: 20000000    # agent-steps, as ppo.yaml
  policy_kwargs:
    net_arch: [128, 128]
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
