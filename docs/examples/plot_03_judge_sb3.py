"""
Judging a stable-baselines3 model
=================================

The judge loads a shipped model by its path (``baselines/models/NAME/model.zip``, or
the run folder) and runs it on the seeded episodes every policy gets. Here the DAgger
model, which learned PPC's map from observation to action (the ``rl`` extra loads it),
is judged against PPC on ``default``. (Zero-shot on other teams: the Results page.)
"""

import os
from pathlib import Path

import matplotlib.pyplot as plt

import ppc_marl

# the repository root (the docs build sets PPC_MARL_REPO; a run from the root needs nothing)
root = Path(os.environ.get("PPC_MARL_REPO", "."))
model = root / "baselines" / "models" / "dagger_default" / "model.zip"

ppc = ppc_marl.evaluate("ppc", "default", episodes=10, seed=0)
dagger = ppc_marl.evaluate(str(model), "default", episodes=10, seed=0)
print(ppc_marl.compare([ppc, dagger]))

# %%
# The final distance error [mm] and the smallest margin, per episode.
fig, axes = plt.subplots(1, 2, figsize=(7.5, 3))
for label, report in (("ppc", ppc), ("dagger_default", dagger)):
    axes[0].plot([1000 * r["final_distance_error"] for r in report.episodes], "o-", label=label)
    axes[1].plot([r["min_margin"] for r in report.episodes], "o-", label=label)
axes[0].set_ylabel("final distance error [mm]")
axes[1].set_ylabel("min margin")
for ax in axes:
    ax.set_xlabel("episode seed")
axes[0].legend(fontsize=8)
fig.tight_layout()
