# BenchMARL task config of ppc_marl's formation env (ppc_marl.rl.benchmarl_task).
# scenario: a shipped scenario's name or a TOML file; every other key is an option of
# ppc_marl.parallel_env (max_cycles, reward_weights, terminate_on, team_reward, ...).
scenario: default
max_cycles: 500
