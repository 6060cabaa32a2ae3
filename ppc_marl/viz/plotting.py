"""Figures of a rollout, of the judge and of the team's drift (matplotlib, Agg backend).

The paper's Figs. 2-6 (errors against their envelopes, distances against the collision /
connectivity bounds, control inputs), the judge's (errors against envelopes,
satisfaction, the guarantee map, learning curves) and the team's drift.

Long series are drawn from a min/max envelope copy (:func:`envelope_decimate`): at most
:data:`DRAWN_BINS` bins per line, each keeping its smallest and largest sample in time
order, which looks the same as every sample at the figures' resolution (a few hundred
pixels wide) and draws many times faster. Data files (``trajectory.csv``) keep every
sample.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .paper import PAPER_FIGURE_NAMES  # noqa: E402

__all__ = [
    "DRAWN_BINS",
    "envelope_decimate",
    "plot_distance_errors",
    "plot_orientation_errors",
    "plot_distances",
    "plot_velocity_errors",
    "plot_inputs",
    "paper_figures",
    "save_paper_figure",
    "PAPER_FIGURES",
    "evaluation_figures",
    "errors_vs_envelopes_figure",
    "satisfaction_figure",
    "guarantee_map_figure",
    "learning_curves_figure",
    "episode_errors_figure",
    "plot_team_drift",
]

#: Bins per drawn line: a few per pixel of the widest figure (10 in at 110 dpi).
DRAWN_BINS = 2000


def envelope_decimate(t, y, bins: int = DRAWN_BINS):
    """A copy of the line ``(t, y)`` that looks the same when drawn.

    In each of ``bins`` consecutive runs of samples, the smallest and the largest (in time
    order), plus the first and last sample. Lines of at most ``2 * bins`` samples come back
    as they are.

    Parameters
    ----------
    t, y : array_like, shape (T,)
        The line's times and values.
    bins : int
        >= 1.

    Returns
    -------
    t, y : ndarray, shape (at most 2 * bins + 2,)
        The samples kept, in time order.

    Raises
    ------
    ValueError
        If ``t`` and ``y`` are not 1-D of one length, or ``bins`` is not an integer >= 1.
    """
    t, y = np.asarray(t), np.asarray(y)
    if t.shape != y.shape or t.ndim != 1:
        raise ValueError(f"t and y must be 1-D of one length, got {t.shape} and {y.shape}")
    if isinstance(bins, bool) or int(bins) != bins or bins < 1:
        raise ValueError(f"bins must be an integer >= 1, got {bins!r}")
    n = len(t)
    if n <= 2 * bins:
        return t, y
    width = -(-n // int(bins))
    pad = width * -(-n // width) - n
    runs = np.concatenate([y, np.full(pad, y[-1])]).reshape(-1, width)
    with np.errstate(invalid="ignore"):
        start = np.arange(runs.shape[0]) * width
        keep = np.concatenate(
            [[0, n - 1], start + np.argmin(runs, axis=1), start + np.argmax(runs, axis=1)]
        )
    keep = np.unique(np.minimum(keep, n - 1))
    return t[keep], y[keep]


def _fixed_layout(fig, *, left, bottom, top, gap, right=0.2, wgap=0.0) -> None:
    """Margins and gaps in inches, set directly.

    ``tight_layout`` measures every tick label first and took most of the paper figures'
    time.
    """
    w, h = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    cell_h = (h - top - bottom - gap * (rows - 1)) / rows
    cell_w = (w - left - right - wgap * (cols - 1)) / cols
    fig.subplots_adjust(
        left=left / w,
        right=1 - right / w,
        bottom=bottom / h,
        top=1 - top / h,
        hspace=gap / cell_h,
        wspace=wgap / cell_w,
    )


def _line(ax, t, y, *args, **kwargs):
    """``ax.plot`` of the line's :func:`envelope_decimate` copy."""
    return ax.plot(*envelope_decimate(t, y), *args, **kwargs)


_COMP_Q = (r"$\phi$", r"$\theta$", r"$\psi$")
_COMP_V = ("$v_x$", "$v_y$", "$v_z$", r"$\omega_x$", r"$\omega_y$", r"$\omega_z$")


def _edge_label(roll, k: int) -> str:
    a, b = roll.scenario.edges[k]
    return f"edge {k} ({a}-{b})"


def _per_edge_figure(roll, draw, ylabel: str, title: str, ncol: int):
    """One row per edge; ``draw(ax, k)`` plots edge ``k``."""
    m = roll.scenario.n_edges
    fig, axes = plt.subplots(m, 1, figsize=(7, 1.9 * m + 0.6), sharex=True, squeeze=False)
    for k, a in enumerate(axes[:, 0]):
        draw(a, k)
        a.set_ylabel(ylabel)
        a.set_title(_edge_label(roll, k), fontsize=9, loc="left", y=1.0)
        a.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=ncol)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title)
    _fixed_layout(fig, left=0.85, bottom=0.5, top=0.55, gap=0.45)
    return fig


def plot_distance_errors(roll):
    """Fig. 2: ``e_p,k(t)`` between ``-C_col rho_p`` and ``C_con rho_p`` [m^2].

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).

    Returns
    -------
    matplotlib.figure.Figure
        One row per edge.
    """

    def draw(a, k):
        _line(a, roll.t, roll.e_p[:, k], color="C0", lw=1.4, label=r"$e^p_k$")
        _line(a, roll.t, roll.upper_p[:, k], "r--", lw=1, label=r"$C_{con}\rho^p_k$")
        _line(a, roll.t, roll.lower_p[:, k], "k--", lw=1, label=r"$-C_{col}\rho^p_k$")

    return _per_edge_figure(roll, draw, r"[m$^2$]", "Distance errors and their envelopes", 3)


def plot_orientation_errors(roll):
    """Fig. 3: ``e^q_k,n(t)`` within ``+-rho_q,k`` [rad].

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).

    Returns
    -------
    matplotlib.figure.Figure
        One row per edge, the three components in each.
    """

    def draw(a, k):
        for n in range(3):
            _line(a, roll.t, roll.e_q[:, k, n], lw=1.3, label=_COMP_Q[n])
        _line(a, roll.t, roll.rho_q[:, k], "k--", lw=1, label=r"$\pm\rho^q_k$")
        _line(a, roll.t, -roll.rho_q[:, k], "k--", lw=1)

    return _per_edge_figure(roll, draw, "[rad]", "Orientation errors and their envelopes", 4)


def plot_distances(roll):
    """Fig. 4: neighbour distances with ``d_col``, ``d_des`` and ``d_con`` [m].

    The bounds are drawn when every edge has the same one.

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).

    Returns
    -------
    matplotlib.figure.Figure
        One panel, a line per edge.
    """
    scn = roll.scenario
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for k in range(scn.n_edges):
        _line(ax, roll.t, roll.distance[:, k], lw=1.5, label=_edge_label(roll, k))
    same = np.allclose(scn.d_col, scn.d_col[0]) and np.allclose(scn.d_con, scn.d_con[0])
    if same:
        ax.axhline(scn.d_col[0], color="k", ls="--", lw=1, label=r"$d_{col}$")
        ax.axhline(scn.d_con[0], color="r", ls="--", lw=1, label=r"$d_{con}$")
    if np.allclose(scn.d_des, scn.d_des[0]):
        ax.axhline(scn.d_des[0], color="g", ls=":", lw=1, label=r"$d_{des}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title("Neighbour distances, collision and connectivity bounds", y=1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3, loc="best")
    _fixed_layout(fig, left=0.85, bottom=0.5, top=0.35, gap=0.0)
    return fig


def _agent_rows(n: int):
    """A figure with one row per agent, linear components left and angular right."""
    return plt.subplots(n, 2, figsize=(9, 1.8 * n + 0.6), sharex=True, squeeze=False)


def _finish_agent_rows(fig, axes, title: str):
    for i, row in enumerate(axes):
        for a in row:
            a.set_title(f"agent_{i}", fontsize=9, loc="left", y=1.0)
            a.grid(alpha=0.3)
            if i == 0:
                a.legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(title)
    _fixed_layout(fig, left=0.75, bottom=0.5, top=0.55, gap=0.42, wgap=0.75)
    return fig


def plot_velocity_errors(roll):
    """Fig. 5: ``e^v_i,m(t)`` within ``+-rho^v_i,m`` (linear [m/s] left, angular [rad/s] right).

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).

    Returns
    -------
    matplotlib.figure.Figure
        One row per agent, linear components left and angular right.
    """
    fig, axes = _agent_rows(roll.scenario.n_agents)
    for i, row in enumerate(axes):
        for side, a in enumerate(row):
            for c in range(3 * side, 3 * side + 3):
                line = _line(a, roll.t, roll.e_v[:, i, c], lw=1.2, label=_COMP_V[c])[0]
                _line(a, roll.t, roll.rho_v[:, i, c], "--", lw=0.8, color=line.get_color())
                _line(a, roll.t, -roll.rho_v[:, i, c], "--", lw=0.8, color=line.get_color())
    return _finish_agent_rows(fig, axes, r"Velocity errors within $\pm\rho^v$ (dashed)")


def plot_inputs(roll):
    """Fig. 6: control inputs ``u_i(t)``: forces [N] left, torques [N m] right.

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).

    Returns
    -------
    matplotlib.figure.Figure
        One row per agent, forces left and torques right.
    """
    fig, axes = _agent_rows(roll.scenario.n_agents)
    names = ("$f_x$", "$f_y$", "$f_z$", r"$\tau_x$", r"$\tau_y$", r"$\tau_z$")
    for i, row in enumerate(axes):
        for side, a in enumerate(row):
            for c in range(3 * side, 3 * side + 3):
                _line(a, roll.t, roll.u[:, i, c], lw=1.1, label=names[c])
    return _finish_agent_rows(fig, axes, "Control inputs")


#: The paper figures' file names and drawing functions, in order.
PAPER_FIGURES = dict(
    zip(
        PAPER_FIGURE_NAMES,
        (plot_distance_errors, plot_orientation_errors, plot_distances, plot_velocity_errors)
        + (plot_inputs,),
        strict=True,
    )
)


def save_paper_figure(roll, name: str, out_dir) -> Path:
    """Draw the paper figure ``name`` (a key of :data:`PAPER_FIGURES`) of ``roll`` into ``out_dir``.

    PNG at zlib level 3 (the same pixels as the default 6, in half the encoding time).

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).
    name : str
        The figure's file name, a key of :data:`PAPER_FIGURES`.
    out_dir : str or Path
        An existing folder.

    Returns
    -------
    Path
        ``out_dir / name``.
    """
    fig = PAPER_FIGURES[name](roll)
    path = Path(out_dir) / name
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 3})
    plt.close(fig)
    return path


def paper_figures(roll, out_dir) -> list[Path]:
    """Write Figs. 2-6 of the paper for ``roll`` as PNG files into ``out_dir``.

    In this process; ``ppc-marl paper`` draws them in worker processes,
    :class:`ppc_marl.viz.paper.PaperFigureWorkers`.

    Parameters
    ----------
    roll : Rollout
        The recorded rollout (:class:`~ppc_marl.rollout.simulate.Rollout`).
    out_dir : str or Path
        The folder (created if missing).

    Returns
    -------
    list of Path
        The files written, in the order of :data:`PAPER_FIGURES`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [save_paper_figure(roll, name, out) for name in PAPER_FIGURES]


def _warm_text(plt) -> None:
    """Draw a small figure with the paper figures' fonts and mathtext.

    It loads the font files and builds the mathtext parser, both cached for the process.
    """
    fig, ax = plt.subplots(figsize=(2, 1))
    ax.plot([0, 1], [0, 1], label=r"$e^p_k$ $-C_{col}\rho^p_k$ $\phi$ $\omega_x$")
    ax.set_title("x", fontsize=9, loc="left", y=1.0)
    ax.legend(fontsize=7)
    ax.set_xlabel("t [s]")
    fig.suptitle("x")
    fig.canvas.draw()
    plt.close(fig)


def evaluation_figures(summary: dict, records: dict, map_rows: list, scenario, out_dir) -> list:
    """Figures of ``ppc-marl evaluate``.

    Each policy's normalized errors against their envelopes (first seed,
    ``errors_vs_envelopes.png``), satisfaction bars per scenario
    (``satisfaction_SCENARIO.png``) and the guarantee map (``guarantee_map.png``).

    Parameters
    ----------
    summary : dict
        ``{scenario name: {policy: summary row}}`` (one satisfaction figure per scenario).
    records : dict
        ``{(scenario name, policy): trace}`` (:func:`errors_vs_envelopes_figure`; none
        drawn when empty).
    map_rows : list of dict
        The guarantee map's rows (:func:`~ppc_marl.evaluation.judge.guarantee_map`'s;
        none drawn when empty).
    scenario : Scenario
        The scenario of the traces and the map (its envelopes' ``C_col``, ``C_con``; what
        is proven on it).
    out_dir : str or Path
        An existing folder.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    made = []
    if records:
        made.append(errors_vs_envelopes_figure(records, scenario, out / "errors_vs_envelopes.png"))
    for scn_name, per in summary.items():
        made.append(satisfaction_figure(per, scn_name, out / f"satisfaction_{scn_name}.png"))
    if map_rows:
        made.append(guarantee_map_figure(map_rows, out / "guarantee_map.png", scenario))
    return made


def errors_vs_envelopes_figure(records: dict, scenario, path) -> Path:
    """Each policy's normalized errors against their envelopes, one row per policy.

    Its normalized distance errors ``xi_p`` against ``-C_col`` and ``C_con`` and its
    orientation errors ``max_n |xi_q|`` against 1. Returns ``path``.

    Parameters
    ----------
    records : dict
        ``{(scenario name, policy): trace}`` (traces of
        :func:`~ppc_marl.evaluation.report.evaluate` with ``trace=True``; a None or empty
        trace leaves its row blank).
    scenario : Scenario
        Its first edge's ``C_col`` and ``C_con`` are the distance panels' bounds.
    path : str or Path
        The PNG file to write.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If ``records`` is empty.
    """
    keys = list(records)
    if not keys:
        raise ValueError("errors_vs_envelopes_figure needs at least one trace")
    fig, axes = plt.subplots(
        len(keys), 2, figsize=(10, 2.2 * len(keys) + 0.6), squeeze=False, sharex=True
    )
    for r, key in enumerate(keys):
        rec = records[key]
        ax_p, ax_q = axes[r]
        if rec is None or len(rec["t"]) == 0:
            continue
        for k in range(rec["xi_p"].shape[1]):
            _line(ax_p, rec["t"], rec["xi_p"][:, k], lw=1.1, label=f"edge {k}")
        ax_p.axhline(scenario.c_con[0], color="r", ls="--", lw=0.9)
        ax_p.axhline(-scenario.c_col[0], color="k", ls="--", lw=0.9)
        ax_p.set_ylabel(r"$\xi_p$")
        ax_p.set_title(f"{key[1]} ({key[0]}): distance", fontsize=9, loc="left")
        for k in range(rec["xi_q"].shape[1]):
            _line(ax_q, rec["t"], np.abs(rec["xi_q"][:, k]).max(axis=1), lw=1.1)
        ax_q.axhline(1.0, color="r", ls="--", lw=0.9)
        ax_q.set_ylabel(r"max$_n |\xi_q|$")
        ax_q.set_title("orientation", fontsize=9, loc="left")
        for a in (ax_p, ax_q):
            a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle("Normalized errors against their envelopes (dashed), first seed")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def satisfaction_figure(summaries: dict, scenario_name: str, path) -> Path:
    """``{policy: summary row}`` of one scenario as bars.

    The fraction of episodes in which every envelope held and the fraction ending in the
    steady-state band. Returns ``path``.

    Parameters
    ----------
    summaries : dict
        ``{policy: summary row}`` (:func:`~ppc_marl.evaluation.report.summarize`'s: its
        ``envelopes_held`` and ``final_in_band``).
    scenario_name : str
        The title's scenario.
    path : str or Path
        The PNG file to write.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If ``summaries`` is empty.
    """
    names = list(summaries)
    if not names:
        raise ValueError("satisfaction_figure needs at least one policy's summary")
    fig, ax = plt.subplots(figsize=(1.4 * len(names) + 3, 3.4))
    x = np.arange(len(names))
    held = [summaries[n]["envelopes_held"] for n in names]
    ax.bar(x - 0.2, held, 0.4, label="every envelope held")
    ax.bar(x + 0.2, [summaries[n]["final_in_band"] for n in names], 0.4, label="ends in the band")
    ax.set_xticks(x, names, rotation=20, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("fraction of episodes")
    ax.set_title(f"{scenario_name}: satisfaction")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _proven_periods(scenario, scales) -> dict:
    """What is proven on ``scenario`` per disturbance scale.

    PPC's T_u (above it PPC's sampled velocity loop diverges) and ``ppc_sd``'s sufficient
    T* (0: none proven).
    """
    from ..controllers.sampled_bound import ppc_unstable_period
    from ..controllers.sampling_period import sampling_bound

    t_star = {s: sampling_bound(scenario, "ppc_sd", s).period for s in scales}
    return {"T_u": ppc_unstable_period(scenario).period, "T*": t_star}


def _draw_proven(ax, pol: str, periods, scales, proven) -> None:
    """PPC's T_u and ``ppc_sd``'s T* on a guarantee-map panel whose rows are ``periods``.

    T_u as a dashed line, T* per scale as steps (or the note that none is proven).
    """
    rows = np.log(periods)

    def row_of(t):
        return float(np.interp(np.log(t), rows, np.arange(len(periods))))

    name = pol.lower()
    if name == "ppc":
        tu = proven["T_u"]
        if periods[0] <= tu <= periods[-1]:
            ax.axhline(row_of(tu), color="k", ls="--", lw=1.2)
            ax.text(len(scales) - 0.5, row_of(tu), "T_u: diverges above (proven) ",
                    ha="right", va="bottom", fontsize=7)  # fmt: skip
    elif name == "ppc_sd" or name.startswith("shield("):
        t_star = [proven["T*"][s] for s in scales]
        if max(t_star) > 0.0:
            ys = [row_of(max(t, periods[0])) for t in t_star]
            ax.step(np.arange(len(scales)), ys, where="mid", color="k", lw=1.2)
        else:
            ax.text(len(scales) / 2 - 0.5, -0.45, "T* = 0: no period proven",
                    ha="center", va="bottom", fontsize=7)  # fmt: skip


def guarantee_map_figure(map_rows: list, path, scenario=None) -> Path:
    """One heat map per policy: control period x disturbance scale.

    The violation rate is written in each cell; three to five maps to a row, labels inside
    the picture. With the map's ``scenario``, what is proven is drawn on it: PPC's T_u and
    ``ppc_sd``'s (and the shielded policies') sufficient period T* per scale
    (:func:`ppc_marl.sampling_bound`). Returns ``path``.

    Parameters
    ----------
    map_rows : list of dict
        The guarantee map's rows (:func:`~ppc_marl.evaluation.judge.guarantee_map`'s):
        ``policy``, ``control_period`` [s], ``disturbance_scale``, ``violation_rate``.
    path : str or Path
        The PNG file to write.
    scenario : Scenario, optional
        The map's scenario, to draw what is proven on it (default: nothing drawn).

    Returns
    -------
    Path
        ``path``.
    """
    pols = list(dict.fromkeys(r["policy"] for r in map_rows))
    # 3 to 5 panels to a row, the fewest empty places (then the most columns)
    ncols = min(len(pols), min(range(5, 2, -1), key=lambda c: -len(pols) % c))
    nrows = -(-len(pols) // ncols)
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(3.3 * ncols + 1.0, 3.0 * nrows + 0.6),
        squeeze=False,
        layout="constrained",
    )
    for ax in axes.flat[len(pols) :]:
        fig.delaxes(ax)
    all_scales = sorted({r["disturbance_scale"] for r in map_rows})
    proven = None if scenario is None else _proven_periods(scenario, all_scales)
    for ax, pol in zip(axes.flat, pols, strict=False):  # more axes than policies
        mine = [r for r in map_rows if r["policy"] == pol]
        periods = sorted({r["control_period"] for r in mine})
        scales = sorted({r["disturbance_scale"] for r in mine})
        rate = {(r["control_period"], r["disturbance_scale"]): r["violation_rate"] for r in mine}
        grid = np.array([[rate.get((t, s), np.nan) for s in scales] for t in periods])
        im = ax.imshow(grid, vmin=0, vmax=1, cmap="RdYlGn_r", origin="lower", aspect="auto")
        ax.set_xticks(range(len(scales)), [f"{s:g}" for s in scales])
        ax.set_yticks(range(len(periods)), [f"{t * 1000:g}" for t in periods])
        ax.set_xlabel("disturbance scale")
        ax.set_ylabel("control period [ms]")
        ax.set_title(pol, fontsize=10)
        for i in range(len(periods)):
            for j in range(len(scales)):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8)
        if proven is not None and len(periods) > 1:
            _draw_proven(ax, pol, periods, scales, proven)
    fig.colorbar(im, ax=axes.flat[: len(pols)], label="violation rate", shrink=0.9)
    fig.suptitle("Guarantee map: fraction of episodes that left an envelope")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def learning_curves_figure(curves: dict, path) -> Path:
    """Learning curves: held fraction, mean cost and return.

    Against agent-steps (top row) and wall time (bottom row).

    Parameters
    ----------
    curves : dict
        ``{name: rows of learning_curve.csv}`` (:func:`ppc_marl.evaluation.curves.read_curve`'s
        rows: ``agent_steps``, ``wall_s`` [s], ``held``, ``cost``, ``return``); a name
        without rows is left out.
    path : str or Path
        The PNG file to write.

    Returns
    -------
    Path
        ``path``.
    """
    panels = (("held", "held fraction"), ("cost", "mean cost per episode"), ("return", "return"))
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.4), layout="constrained")
    for name, rows in curves.items():
        if not rows:
            continue
        steps = np.array([r["agent_steps"] for r in rows])
        wall = np.array([r["wall_s"] for r in rows]) / 60.0
        for col, (key, _) in enumerate(panels):
            y = np.array([r[key] for r in rows])
            axes[0, col].plot(steps, y, marker=".", lw=1.2, label=name)
            axes[1, col].plot(wall, y, marker=".", lw=1.2, label=name)
    for col, (key, label) in enumerate(panels):
        for row, xlabel in ((0, "agent-steps"), (1, "wall time [min]")):
            ax = axes[row, col]
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if key == "held":
                ax.set_ylim(-0.03, 1.03)
            if key == "cost":
                ax.set_yscale("symlog", linthresh=0.1)
            if row == 0:
                ax.set_xscale("symlog", linthresh=1e5)
            ax.set_xlim(left=0)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Learning curves (the policy judged on 20 seeded episodes per point)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def episode_errors_figure(report, path, edges=None):
    """The traced episode of an :class:`~ppc_marl.evaluation.report.EvaluationReport`.

    Each chosen edge's distance and orientation errors against their envelopes, its first
    exits and collisions marked (vertical lines).

    ``edges`` default: the edges with a violation, else every edge (at most six, the
    smallest margins first). Returns ``path``.

    Parameters
    ----------
    report : EvaluationReport
        A report with a trace (``evaluate(..., trace=True)``, or
        :meth:`~ppc_marl.evaluation.report.EvaluationReport.worst_episode`); its first
        seed's episode is drawn.
    path : str or Path
        The PNG file to write.
    edges : list of int, optional
        The edges to draw (the first six of them).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If the report has no trace (or an empty one).
    """
    tr = report.trace
    if tr is None or len(tr["t"]) == 0:
        raise ValueError("the report has no trace: evaluate(..., trace=True)")
    seed = report.seeds[0]
    events = report.violations_of(seed)
    if edges is None:
        edges = list(dict.fromkeys(v["edge"] for v in events))
        if not edges:
            worst = np.argsort(np.minimum(tr["margin_p"].min(axis=0), tr["margin_q"].min(axis=0)))
            edges = worst.tolist()
    edges = edges[:6]
    t = tr["t"]
    fig, axes = plt.subplots(len(edges), 2, figsize=(10, 2.3 * len(edges) + 0.8), squeeze=False)
    for r, k in enumerate(edges):
        ax_p, ax_q = axes[r]
        ax_p.plot(t, tr["e_p"][:, k], lw=1.2, color="tab:blue", label=r"$e_p$")
        ax_p.plot(t, tr["upper_p"][:, k], "r--", lw=0.9, label=r"$C_{con}\rho_p$")
        ax_p.plot(t, tr["lower_p"][:, k], "k--", lw=0.9, label=r"$-C_{col}\rho_p$")
        ax_p.set_ylabel(r"$e_p$ [m$^2$]")
        for n, c in enumerate(("tab:blue", "tab:orange", "tab:green")):
            ax_q.plot(t, tr["e_q"][:, k, n], lw=1.1, color=c, label=f"$e_q$ {'φθψ'[n]}")
        ax_q.plot(t, tr["rho_q"][:, k], "r--", lw=0.9)
        ax_q.plot(t, -tr["rho_q"][:, k], "r--", lw=0.9)
        ax_q.set_ylabel(r"$e_q$ [rad]")
        tail, head = tr["pairs"][k]
        ax_p.set_title(f"edge {k} (agents {tail}-{head})", loc="left", fontsize=9)
        mine = [v for v in events if v["edge"] == k]
        for n_ev, v in enumerate(mine):
            ax = ax_q if v["level"] == "q" else ax_p
            label = v["kind"] if v["level"] is None else f"exit ({v['level']})"
            ax.axvline(v["time"], color="m", lw=1.0)
            ax.annotate(
                f"{label} t={v['time']:.3f} s",
                (v["time"], 0.06 + 0.1 * n_ev),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                color="m",
                ha="right",
            )
        for ax in (ax_p, ax_q):
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3)
    axes[0, 1].legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(f"{report.policy} on {report.scenario}, seed {seed}: errors against envelopes")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_team_drift(rolls: dict):
    """The team's vertical drift: the centroid's height and vertical velocity against time.

    For each ``{label: Rollout}``, the centroid's height ``mean_i p_i,z`` [m] (left) and
    vertical velocity ``mean_i v_i,z`` [m/s] (right) against time, with the steady velocity
    over the second half written in the legend.

    Under PPC the team holds gravity with a steady velocity error inside ``rho_v`` (the
    model-free velocity law has no integral action, and absolute position is not part of
    the task), so it sinks at a steady rate instead of hovering. Returns the figure.

    Parameters
    ----------
    rolls : dict
        ``{label: Rollout}`` (:class:`~ppc_marl.rollout.simulate.Rollout`), one line each.

    Returns
    -------
    matplotlib.figure.Figure
        Two panels: height left, vertical velocity right.

    Raises
    ------
    ValueError
        If ``rolls`` is empty.
    """
    if not rolls:
        raise ValueError("plot_team_drift needs at least one rollout")
    fig, (ax_z, ax_v) = plt.subplots(1, 2, figsize=(9, 3.2))
    for label, roll in rolls.items():
        z = roll.p[:, :, 2].mean(axis=1)
        vz = roll.v[:, :, 2].mean(axis=1)
        steady = float(vz[len(vz) // 2 :].mean())
        line = _line(ax_z, roll.t, z, lw=1.4, label=label)[0]
        _line(ax_v, roll.t, vz, lw=1.4, color=line.get_color(), label=f"{label}: {steady:.2f} m/s")
    ax_z.set_ylabel("centroid height [m]")
    ax_v.set_ylabel("centroid vertical velocity [m/s]")
    ax_v.axhline(0.0, color="k", lw=0.8)
    for a in (ax_z, ax_v):
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    ax_v.set_title("steady value: mean over the second half", fontsize=8, loc="left")
    fig.suptitle("PPC holds the formation, not the altitude: the team sinks steadily")
    fig.tight_layout()
    return fig
