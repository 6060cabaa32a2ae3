name: mappo_default
algo: mappo
scenario: default
seed: 0
frames: 2007040
trained_timesteps: 8028160
envs_per_worker: 32
frames_per_batch: 8192
hyperparameters:
  experiment.lr: 0.0003
  experiment.on_policy_n_minibatch_iters: 10
  experiment.on_policy_minibatch_size: 2048
  lmbda: 0.95
wall_seconds: 723.3
judging_seconds: 61.2
benchmarl_folder: runs/benchmarl/mappo_formation_mlp__2d6b62d3_26_12_15-08_42_39
command: benchmarl_mappo.py --max-frames 2000000 --out runs/benchmarl --export runs/mappo_default
  --envs-per-worker 32 --frames-per-batch 8192 --set experiment.lr=0.0003 experiment.on_policy_n_minibatch_iters=10
  experiment.on_policy_minibatch_size=2048 lmbda=0.95
activation: tanh
head: tanh_normal_loc
