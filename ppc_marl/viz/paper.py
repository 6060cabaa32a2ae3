"""The paper run's figures (Figs. 2-6) drawn in worker processes (``ppc-marl paper``).

They are drawn while the caller simulates and writes the CSV.

:class:`PaperFigureWorkers` starts its processes at once (``python -m ppc_marl.viz.paper``:
a fresh interpreter, nothing inherited from numba's threads, the caller's ``__main__`` not
run again), and each imports matplotlib and lays out the fonts and the mathtext of the
labels while the caller is still simulating; :meth:`~PaperFigureWorkers.submit` hands them
a pickled copy of the rollout's drawn arrays and returns at once,
:meth:`~PaperFigureWorkers.result` waits for the PNG files. The figures are those of
:func:`ppc_marl.viz.plotting.paper_figures`, pixel for pixel.

A worker costs its own interpreter, numpy and matplotlib (about 0.8 s of CPU here), which
pays only on idle cores: :func:`auto_workers` gives 2 when a core is free besides the
caller's, else 0 (draw in this process).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

__all__ = ["PAPER_FIGURE_NAMES", "PaperFigureWorkers", "auto_workers", "paper_view"]

#: The paper figures' file names, in order (their drawing functions:
#: :data:`ppc_marl.viz.plotting.PAPER_FIGURES`).
PAPER_FIGURE_NAMES = (
    "fig2_distance_errors.png",
    "fig3_orientation_errors.png",
    "fig4_distances.png",
    "fig5_velocity_errors.png",
    "fig6_inputs.png",
)

#: The figures each of two workers draws: about the same drawing time each (the agent
#: figures, 5 and 6, have twice the axes of the others).
_GROUPS = ((3, 2), (4, 0, 1))

#: The rollout's arrays the figures read.
_DRAWN = ("t", "e_p", "upper_p", "lower_p", "e_q", "rho_q", "distance", "e_v", "rho_v", "u")


def paper_view(roll) -> SimpleNamespace:
    """What the paper figures read of ``roll``, without the compiled records.

    So that unpickling it imports neither numba nor the simulator.

    Parameters
    ----------
    roll : Rollout
        A rollout of :func:`~ppc_marl.rollout.simulate.simulate`.

    Returns
    -------
    types.SimpleNamespace
        The drawn arrays (``t``, ``e_p``, ``upper_p``, ``lower_p``, ``e_q``, ``rho_q``,
        ``distance``, ``e_v``, ``rho_v``, ``u``) and ``scenario``: its sizes, edges and
        distance bounds (``d_col``, ``d_con``, ``d_des``).
    """
    scn = roll.scenario
    scenario = SimpleNamespace(
        n_agents=scn.n_agents,
        n_edges=scn.n_edges,
        edges=[tuple(int(i) for i in e) for e in scn.edges],
        d_col=scn.d_col,
        d_con=scn.d_con,
        d_des=scn.d_des,
    )
    return SimpleNamespace(scenario=scenario, **{k: getattr(roll, k) for k in _DRAWN})


def auto_workers() -> int:
    """How many figure workers pay here: 2 when a core is idle besides the caller's, else 0.

    Returns
    -------
    int
        2 on a machine of two cores or more whose 1-minute load average is below
        ``cores - 1``; 0 otherwise, or where the load average is unavailable.
    """
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except OSError:
        return 0
    return 2 if cores >= 2 and load < cores - 1 else 0


def _worker_main() -> int:
    """A worker: import matplotlib and warm its text layout, then draw.

    It reads ``(view, names, out)`` pickled on stdin, draws those figures and prints
    their paths.
    """
    import matplotlib.pyplot as plt

    from . import plotting

    plotting._warm_text(plt)
    view, names, out = pickle.load(sys.stdin.buffer)
    for name in names:
        print(plotting.save_paper_figure(view, name, Path(out)), flush=True)
    return 0


class PaperFigureWorkers:
    """Worker processes that draw the paper figures of one rollout (see the module).

    Parameters
    ----------
    workers : int
        0 (draw in this process, in :meth:`result`), 1 or 2 processes (the figures split
        in two groups of about the same drawing time).

    Raises
    ------
    ValueError
        If ``workers`` is not 0, 1 or 2.
    """

    def __init__(self, workers: int = 2) -> None:
        if isinstance(workers, bool) or workers not in (0, 1, 2):
            raise ValueError(f"workers must be 0, 1 or 2, got {workers!r}")
        groups = _GROUPS if workers == 2 else (sum(_GROUPS, ()),)
        self._groups = [tuple(PAPER_FIGURE_NAMES[i] for i in g) for g in groups]
        cmd = [sys.executable, "-m", __name__]
        self._procs = [
            subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            for _ in range(workers)
        ]
        self._job = None

    def submit(self, roll, out_dir) -> None:
        """Start drawing Figs. 2-6 of ``roll`` into ``out_dir`` (created); returns at once.

        With workers the figures are drawn in them; without, in :meth:`result`.

        Parameters
        ----------
        roll : Rollout
            The rollout drawn (workers get its :func:`paper_view`).
        out_dir : str or Path
            The folder of the PNG files (made if missing).
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self._job = (roll, out)
        if not self._procs:
            return
        view = paper_view(roll)
        for proc, names in zip(self._procs, self._groups, strict=True):
            pickle.dump((view, names, str(out)), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.close()

    def result(self) -> list[Path]:
        """Wait for the figures; their paths in the order of :data:`PAPER_FIGURE_NAMES`.

        Returns
        -------
        list of Path
            The five PNG files.

        Raises
        ------
        RuntimeError
            Before :meth:`submit`, or if a worker fails.
        """
        if self._job is None:
            raise RuntimeError("submit() a rollout first")
        if not self._procs:
            from .plotting import paper_figures

            return paper_figures(*self._job)
        done = {}
        for proc in self._procs:
            lines = proc.stdout.read().decode().split()
            if proc.wait() != 0:
                raise RuntimeError(f"a paper figure worker failed (exit status {proc.returncode})")
            done.update((Path(p).name, Path(p)) for p in lines)
        self._procs = []
        return [done[name] for name in PAPER_FIGURE_NAMES]

    def close(self) -> None:
        """Stop the workers still running (a drawing not yet waited for is abandoned)."""
        for proc in self._procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            for f in (proc.stdin, proc.stdout):
                if f is not None and not f.closed:
                    f.close()
        self._procs = []

    def __enter__(self) -> PaperFigureWorkers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


if __name__ == "__main__":
    sys.exit(_worker_main())
