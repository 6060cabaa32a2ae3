"""Make ``docs/figures/held_vs_team_size.png``: the held fraction against team size.

``python docs/figures/held_vs_team_size.py RESULTS_DIR [RESULTS_DIR ...]`` reads the
``summary.json`` of ``ppc-marl evaluate`` runs (the Results page names the two commands:
the small teams at 100 episodes, ``random_n1024`` at 10) and draws, per policy, the
fraction of episodes in which every envelope held against the number of agents of each
scenario (4, 5, 8, 100, 1024).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import ppc_marl  # noqa: E402

HERE = Path(__file__).resolve().parent


def held_by_size(result_dirs) -> dict:
    """``{policy: {n_agents: held fraction}}`` from the runs' ``summary.json``."""
    out: dict = {}
    for d in result_dirs:
        summary = json.loads((Path(d) / "summary.json").read_text())["summary"]
        for scn, per in summary.items():
            n = ppc_marl.load_scenario(scn).n_agents
            for pol, row in per.items():
                out.setdefault(pol, {})[n] = float(row["envelopes_held"])
    return out


def main(result_dirs) -> Path:
    """Draw the figure from ``result_dirs``; returns its path."""
    held = held_by_size(result_dirs)
    fig, ax = plt.subplots(figsize=(9.0, 4.2), layout="constrained")
    colors = plt.get_cmap("tab20").colors
    analytic = set(ppc_marl.CONTROLLERS)
    for k, (pol, per) in enumerate(held.items()):
        sizes = sorted(per)
        style = "--" if pol in analytic else "-"
        ax.plot(sizes, [per[n] for n in sizes], style, marker="o", lw=1.3,
                color=colors[(2 * k) % 20 + (2 * k) // 20], label=pol)  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("agents in the team (default 4, star_n5 5, chain_n8 8, random trees)")
    ax.set_ylabel("episodes with every envelope held")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title("Zero-shot: shared policies trained on 4-agent teams (graph: N <= 8)")
    path = HERE / "held_vs_team_size.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(main(sys.argv[1:] or ["results/transfer", "results/transfer1024"]))
