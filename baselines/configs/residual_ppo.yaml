# Residual PPO: the applied action is clip(a_ppc + beta * clip(a_rl, -1, 1), -1, 1).
# beta bounds the learned part (a bounded disturbance to PPC's closed loop).
default:
  beta: 0.1
  n_copies: 32
  total_timesteps: 1000000
  reward_weights: {effort: 0.5}   # the residual's job: hold the formation with less effort
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -1.5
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
