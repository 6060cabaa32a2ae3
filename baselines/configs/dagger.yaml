# DAgger: the shared network learns PPC's action from each agent's local observation
# (ppc_marl/rl/imitation.py). The result is a PPO model.zip (policy only trained).
default:
  n_copies: 16                 # 64 entries per step
  total_timesteps: 1000000     # agent-steps collected (rows of the dataset)
  curve_every: 100000
  policy_kwargs:
    net_arch: [256, 256]
    log_std_init: -3.0
  hyperparameters:
    rollout_steps: 500         # one episode of default per iteration
    expert_decay: 0.5          # P(copy driven by PPC) = 0.5 ** iteration
    gradient_steps: 3000
    batch_size: 1024
    learning_rate: 0.001
    final_learning_rate: 0.0001
    max_rows: 2000000
