# SAC on the centralized Gymnasium joint view (joint observation -> joint action);
# practical for small teams only.
default:
  total_timesteps: 50000
  policy_kwargs:
    net_arch: [64, 64]           # small: the shipped model stays well under a few MB
  hyperparameters:
    learning_rate: 0.0003
    buffer_size: 200000
    batch_size: 256
    learning_starts: 2000
    gamma: 0.99
    tau: 0.005
    train_freq: 1
    gradient_steps: 1
