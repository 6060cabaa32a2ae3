"""Figures of a rollout: the paper's Figs. 2-6 (errors against their envelopes, distances
against the collision / connectivity bounds, control inputs). matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_distance_errors", "plot_orientation_errors", "plot_distances",
           "plot_velocity_errors", "plot_inputs", "paper_figures"]  # fmt: skip

_COMP_Q = (r"$\phi$", r"$\theta$", r"$\psi$")
_COMP_V = ("$v_x$", "$v_y$", "$v_z$", r"$\omega_x$", r"$\omega_y$", r"$\omega_z$")


def _edge_label(roll, k: int) -> str:
    a, b = roll.scenario.edges[k]
    return f"edge {k} ({a}-{b})"


def plot_distance_errors(roll):
    """Fig. 2: ``e_p,k(t)`` between ``-C_col rho_p`` and ``C_con rho_p`` [m^2]."""
    m = roll.scenario.n_edges
    fig, axes = plt.subplots(m, 1, figsize=(7, 1.9 * m + 0.6), sharex=True, squeeze=False)
    for k, a in enumerate(axes[:, 0]):
        a.plot(roll.t, roll.e_p[:, k], color="C0", lw=1.4, label=r"$e^p_k$")
        a.plot(roll.t, roll.upper_p[:, k], "r--", lw=1, label=r"$C_{con}\rho^p_k$")
        a.plot(roll.t, roll.lower_p[:, k], "k--", lw=1, label=r"$-C_{col}\rho^p_k$")
        a.set_ylabel(r"[m$^2$]")
        a.set_title(_edge_label(roll, k), fontsize=9, loc="left")
        a.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Distance errors and their envelopes")
    fig.tight_layout()
    return fig


def plot_orientation_errors(roll):
    """Fig. 3: ``e^q_k,n(t)`` within ``+-rho_q,k`` [rad]."""
    m = roll.scenario.n_edges
    fig, axes = plt.subplots(m, 1, figsize=(7, 1.9 * m + 0.6), sharex=True, squeeze=False)
    for k, a in enumerate(axes[:, 0]):
        for n in range(3):
            a.plot(roll.t, roll.e_q[:, k, n], lw=1.3, label=_COMP_Q[n])
        a.plot(roll.t, roll.rho_q[:, k], "k--", lw=1, label=r"$\pm\rho^q_k$")
        a.plot(roll.t, -roll.rho_q[:, k], "k--", lw=1)
        a.set_ylabel("[rad]")
        a.set_title(_edge_label(roll, k), fontsize=9, loc="left")
        a.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Orientation errors and their envelopes")
    fig.tight_layout()
    return fig


def plot_distances(roll):
    """Fig. 4: neighbour distances with ``d_col``, ``d_des`` and ``d_con`` [m]."""
    scn = roll.scenario
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for k in range(scn.n_edges):
        ax.plot(roll.t, roll.distance[:, k], lw=1.5, label=_edge_label(roll, k))
    same = np.allclose(scn.d_col, scn.d_col[0]) and np.allclose(scn.d_con, scn.d_con[0])
    if same:
        ax.axhline(scn.d_col[0], color="k", ls="--", lw=1, label=r"$d_{col}$")
        ax.axhline(scn.d_con[0], color="r", ls="--", lw=1, label=r"$d_{con}$")
    if np.allclose(scn.d_des, scn.d_des[0]):
        ax.axhline(scn.d_des[0], color="g", ls=":", lw=1, label=r"$d_{des}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title("Neighbour distances, collision and connectivity bounds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3, loc="best")
    fig.tight_layout()
    return fig


def plot_velocity_errors(roll):
    """Fig. 5: ``e^v_i,m(t)`` within ``+-rho^v_i,m`` (linear [m/s] left, angular [rad/s] right)."""
    n = roll.scenario.n_agents
    fig, axes = plt.subplots(n, 2, figsize=(9, 1.8 * n + 0.6), sharex=True, squeeze=False)
    for i in range(n):
        for side, comps in ((0, range(3)), (1, range(3, 6))):
            a = axes[i, side]
            for c in comps:
                line = a.plot(roll.t, roll.e_v[:, i, c], lw=1.2, label=_COMP_V[c])[0]
                a.plot(roll.t, roll.rho_v[:, i, c], "--", lw=0.8, color=line.get_color())
                a.plot(roll.t, -roll.rho_v[:, i, c], "--", lw=0.8, color=line.get_color())
            a.set_title(f"agent_{i}", fontsize=9, loc="left")
            a.grid(alpha=0.3)
            if i == 0:
                a.legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(r"Velocity errors within $\pm\rho^v$ (dashed)")
    fig.tight_layout()
    return fig


def plot_inputs(roll):
    """Fig. 6: control inputs ``u_i(t)``: forces [N] left, torques [N m] right."""
    n = roll.scenario.n_agents
    fig, axes = plt.subplots(n, 2, figsize=(9, 1.8 * n + 0.6), sharex=True, squeeze=False)
    names = ("$f_x$", "$f_y$", "$f_z$", r"$\tau_x$", r"$\tau_y$", r"$\tau_z$")
    for i in range(n):
        for side in (0, 1):
            a = axes[i, side]
            for c in range(3 * side, 3 * side + 3):
                a.plot(roll.t, roll.u[:, i, c], lw=1.1, label=names[c])
            a.set_title(f"agent_{i}", fontsize=9, loc="left")
            a.grid(alpha=0.3)
            if i == 0:
                a.legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle("Control inputs")
    fig.tight_layout()
    return fig


def paper_figures(roll, out_dir) -> list[Path]:
    """Write Figs. 2-6 of the paper for ``roll`` as PNG files into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    made = []
    for name, fn in (
        ("fig2_distance_errors.png", plot_distance_errors),
        ("fig3_orientation_errors.png", plot_orientation_errors),
        ("fig4_distances.png", plot_distances),
        ("fig5_velocity_errors.png", plot_velocity_errors),
        ("fig6_inputs.png", plot_inputs),
    ):
        fig = fn(roll)
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        made.append(path)
    return made
