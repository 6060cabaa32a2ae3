"""
The guarantee map
=================

PPC's guarantee is a continuous-time one; an env step holds the action for a whole
control period. The guarantee map measures where the guarantee survives sampling: the
fraction of episodes that left an envelope over a grid of control periods and
disturbance scales (``ppc-marl evaluate`` draws it over 10-80 ms and 0-8x with 10
episodes per cell; here a small grid with 3 episodes per cell).
"""

import matplotlib.pyplot as plt
import numpy as np

from ppc_marl.evaluation.judge import guarantee_map

periods = (0.02, 0.04, 0.08)
scales = (0.0, 4.0)
rows = guarantee_map(["ppc", "gradient"], "default", periods, scales, seeds=range(3), workers=1)
for row in rows:
    print(row)

# %%
# One heat map per policy: control period against disturbance scale.
fig, axes = plt.subplots(1, 2, figsize=(7, 3), sharey=True)
for ax, policy in zip(axes, ("ppc", "gradient"), strict=True):
    grid = np.array(
        [
            [
                next(
                    r["violation_rate"]
                    for r in rows
                    if r["policy"] == policy
                    and r["control_period"] == t
                    and r["disturbance_scale"] == s
                )
                for s in scales
            ]
            for t in periods
        ]
    )
    ax.imshow(grid, vmin=0, vmax=1, cmap="RdYlGn_r", origin="lower", aspect="auto")
    for i in range(len(periods)):
        for j in range(len(scales)):
            ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center")
    ax.set_xticks(range(len(scales)), [f"{s:g}" for s in scales])
    ax.set_yticks(range(len(periods)), [f"{t * 1000:g}" for t in periods])
    ax.set_xlabel("disturbance scale")
    ax.set_title(policy)
axes[0].set_ylabel("control period [ms]")
fig.suptitle("fraction of episodes that left an envelope")
fig.tight_layout()
