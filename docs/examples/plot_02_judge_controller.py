"""
Judging a hand-written controller
=================================

Any callable from the observation dict to the action dict is a policy for the judge,
:func:`ppc_marl.evaluate`: here a spring-damper on the edges (pull along each edge by
its distance error, turn by its orientation error, damp, and hold up about 0.6 kg),
judged on the same seeded episodes as PPC, then side by side with it
(:func:`ppc_marl.compare`).
"""

import matplotlib.pyplot as plt
import numpy as np

import ppc_marl

layout = ppc_marl.parallel_env("default").layout


def spring_damper(obs):
    """Pull along each edge, turn by its orientation error, damp, hold up ~0.6 kg."""
    actions = {}
    for agent, o in obs.items():
        f = layout.split(o)
        pull = -(f["mask"] * f["e_p"] * f["rel_p"]).sum(axis=0)
        force = 4.0 * pull - 3.0 * f["v"] + [0.0, 0.0, 0.6 * 9.81]
        torque = -10.0 * (f["mask"] * f["e_q"]).sum(axis=0) - 2.5 * f["omega"]
        # as fractions of the default scenario's force_max (100 N) and torque_max (50 N m)
        actions[agent] = np.clip(np.r_[force / 100.0, torque / 50.0], -1, 1)
    return actions


mine = ppc_marl.evaluate(spring_damper, "default", episodes=10, seed=0)
ppc = ppc_marl.evaluate("ppc", "default", episodes=10, seed=0)
print(ppc_marl.compare([ppc, mine]))

# %%
# Where each episode came closest to leaving an envelope (smallest normalized margin per
# episode: 1 at zero error, 0 on the bound, negative outside).
fig, ax = plt.subplots(figsize=(6, 3))
for label, report in (("ppc", ppc), ("spring_damper", mine)):
    margins = [row["min_margin"] for row in report.episodes]
    ax.plot(range(len(margins)), margins, "o-", label=label)
ax.axhline(0.0, color="k", lw=0.8)
ax.set_xlabel("episode seed")
ax.set_ylabel("min margin")
ax.legend(fontsize=8)
fig.tight_layout()
