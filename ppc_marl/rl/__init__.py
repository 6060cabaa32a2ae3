"""Everything that imports stable-baselines3 or torch: the SB3 VecEnv, the residual
wrapper, the training of the baselines."""
