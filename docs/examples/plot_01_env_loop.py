"""
The env loop with PPC
=====================

The PettingZoo loop every RL user writes, with the paper's controller acting from the
agents' local observations (:class:`ppc_marl.PPCPolicy`), and the distance errors of
the episode's three edges against the envelope PPC keeps them in.
"""

import matplotlib.pyplot as plt
import numpy as np

import ppc_marl

env = ppc_marl.parallel_env("default")
policy = ppc_marl.PPCPolicy(env)
obs, infos = env.reset(seed=0)
layout = env.layout
times, e_p, rho_p, total = [], [], [], 0.0
while env.agents:
    obs, rewards, terminations, truncations, infos = env.step(policy.act(obs))
    if not obs:
        break
    total += float(np.mean(list(rewards.values())))
    f = layout.split(obs["agent_1"])  # agent_1 is on edges 0 (to agent_0) and 1 (to agent_2)
    times.append(float(f["time"][0]))
    e_p.append(f["e_p"][:2, 0].copy())
    rho_p.append(f["rho_p"][:2, 0].copy())

print(f"{len(times)} steps, team-mean return {total:.1f}")
print("costs in the last step:", {a: i["cost"] for a, i in infos.items()})

# %%
# The distance errors seen by ``agent_1`` on its two edges, inside ``±ρ_p(t)``
# (the observation carries both: the slot fields ``e_p`` and ``rho_p``).
times, e_p, rho_p = np.array(times), np.array(e_p), np.array(rho_p)
fig, ax = plt.subplots(figsize=(6, 3.2))
for k in range(2):
    ax.plot(times, e_p[:, k], label=f"slot {k}: e_p")
ax.plot(times, rho_p[:, 0], "k--", lw=1, label="envelope ±ρ_p")
ax.plot(times, -rho_p[:, 0], "k--", lw=1)
ax.set_xlabel("t [s]")
ax.set_ylabel("e_p [m²]")
ax.legend(loc="upper right", fontsize=8)
ax.set_title("default, seed 0: PPC from observations")
fig.tight_layout()
