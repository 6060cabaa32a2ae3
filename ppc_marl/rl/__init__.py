"""Everything that imports stable-baselines3 or torch.

The SB3 VecEnv, the residual wrapper, the training of the baselines.
"""
