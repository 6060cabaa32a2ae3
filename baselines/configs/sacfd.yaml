# SAC from demonstrations (ppc_marl/rl/sacfd.py): shared-parameter SAC as sac.yaml, plus
# a buffer of PPC's transitions that supplies half of every batch and a
# behaviour-cloning actor step after every SAC gradient step.
default:
  n_copies: 16                 # 16 teams x 4 agents = 64 entries per step
  total_timesteps: 2000000     # agent-steps of SAC's own
  demo_steps: 2000             # PPC steps of the 64 entries: 128,000 transitions (4 episodes each)
  demo_fraction: 0.5
  bc_weight: 1.0
  curve_every: 100000
  policy_kwargs:
    net_arch: [256, 256]
  hyperparameters:
    learning_rate: 0.0003
    buffer_size: 1000000
    batch_size: 256
    learning_starts: 0         # the demonstrations are there from the start
    gamma: 0.99
    tau: 0.005
    train_freq: 1
    gradient_steps: 2
