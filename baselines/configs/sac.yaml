# SAC with parameter sharing on the shared batched env: one actor and one pair of critics
# for every agent, one replay buffer of every agent's transitions (decentralized: each
# agent acts on its own local observation).
default:
  n_copies: 16                 # 16 teams x 4 agents = 64 entries per step
  total_timesteps: 4000000     # agent-steps
  policy_kwargs:
    net_arch: [128, 128]       # small: the shipped model stays well under a few MB
    log_std_init: -2.0
  hyperparameters:
    learning_rate: 0.0003
    buffer_size: 1000000
    batch_size: 256
    learning_starts: 20000
    gamma: 0.99
    tau: 0.005
    train_freq: 1
    gradient_steps: 2          # 2 updates per step of the 64 entries
