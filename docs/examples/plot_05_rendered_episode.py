"""
A rendered episode
==================

``render_mode="rgb_array"`` makes :meth:`~ppc_marl.FormationParallelEnv.render` return
a frame (bodies, body axes, edges coloured by their margin); here four frames of one
episode under PPC, from the first step to the settled formation.
(``ppc-marl render --policy ppc --out episode.gif`` writes the whole episode as a GIF.)
"""

import matplotlib.pyplot as plt

import ppc_marl

env = ppc_marl.parallel_env("default", render_mode="rgb_array")
policy = ppc_marl.PPCPolicy(env)
obs, infos = env.reset(seed=0)
keep = {0, 25, 100, 499}
frames, step = [], 0
while env.agents:
    if step in keep:
        frames.append((step, env.render()))
    obs, *_ = env.step(policy.act(obs))
    step += 1
print(f"{step} steps; frames {frames[0][1].shape} {frames[0][1].dtype}")

fig, axes = plt.subplots(2, 2, figsize=(8, 8))
for ax, (k, frame) in zip(axes.flat, frames, strict=True):
    ax.imshow(frame)
    ax.set_title(f"step {k} (t = {k * 0.02:.2f} s)", fontsize=10)
    ax.axis("off")
fig.tight_layout()
