# BenchMARL task config of ppc_marl's formation env (ppc_marl.rl.benchmarl_task).
# scenario: a shipped scenario's name or a TOML file; every other key is an option of
# ppc_marl.parallel_env (max_cycles, reward_weights, terminate_on, team_reward, ...).
# n_slots left out (or null): as many neighbour slots as the tree's largest degree, no
# padding (the parallel_env's default pads to 4).
scenario: default
max_cycles: 500
