"""Make ``docs/figures/team_drift.png``: under PPC the team sinks at a steady rate.

``python docs/figures/team_drift.py`` (a few seconds with the kernels compiled). The
model-free velocity law holds gravity with a steady velocity error inside ``rho_v``, and
absolute position is not part of the task, so nothing brings the team back up.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

import ppc_marl
from ppc_marl.viz.plotting import plot_team_drift

HERE = Path(__file__).resolve().parent


def main() -> Path:
    rolls = {
        name: ppc_marl.simulate(name, controller="ppc", seed=3, method="zoh")
        for name in ("default", "chain_n8")
    }
    for name, roll in rolls.items():
        z = roll.p[:, :, 2].mean(axis=1)
        vz = roll.v[:, :, 2].mean(axis=1)
        print(
            f"{name}: centroid z {z[0]:+.3f} -> {z[-1]:+.3f} m in {roll.t[-1]:g} s, "
            f"steady v_z {vz[len(vz) // 2 :].mean():+.4f} m/s"
        )
    fig = plot_team_drift({f"{name} (PPC, seed 3, zoh)": r for name, r in rolls.items()})
    path = HERE / "team_drift.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(main())
