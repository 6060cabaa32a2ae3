# PPO with parameter sharing: one policy for every agent, decentralized execution (each
# SharedPolicyVecEnv entry is one agent's local observation). Keyed by scenario.
default:
  n_copies: 32                 # 32 teams x 4 agents = 128 entries
  total_timesteps: 20000000    # agent-steps (about 17 min here)
  policy_kwargs:
    net_arch: [128, 128]
    log_std_init: -2.0         # start with small forces: std 0.14 of the actuator limits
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
