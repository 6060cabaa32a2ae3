"""Frames of the team: bodies as spheres, their body axes, edges coloured by envelope margin."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["FrameRenderer", "has_display"]


def has_display() -> bool:
    """Whether a window can be opened (an X11 or Wayland display is set).

    Returns
    -------
    bool
        ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set and not empty.
    """
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _margin_colour(margin: float) -> tuple[float, float, float]:
    """Red at (or past) the bound, through yellow, to green at zero error."""
    m = float(np.clip(margin, 0.0, 1.0))
    return (min(1.0, 2.0 * (1.0 - m)), min(1.0, 2.0 * m), 0.1)


class FrameRenderer:
    """Draw frames with matplotlib (Agg for ``rgb_array``, a window for ``human``).

    Parameters
    ----------
    size : (int, int)
        (width, height) of a frame in pixels.
    human : bool
        Open a window (needs a display) instead of drawing off-screen; without a
        display it warns and draws nothing.
    """

    def __init__(self, size=(480, 480), human: bool = False):
        import matplotlib

        if human and not has_display():
            import warnings

            # as matplotlib does without a display: draw off-screen, say so once
            warnings.warn(
                "render_mode='human' needs a display and neither DISPLAY nor WAYLAND_DISPLAY "
                "is set: frames are drawn off-screen instead (render() returns None)",
                stacklevel=3,
            )
            human = False
            self.headless_human = True
        else:
            self.headless_human = False
        if human:
            import matplotlib.pyplot as plt

            plt.ion()
            self.fig = plt.figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
            FigureCanvasAgg(self.fig)
        self.human = human
        self.ax = self.fig.add_subplot(projection="3d")
        self._matplotlib = matplotlib

    def draw(
        self, p, rot, edges, margins, radius, title: str = "", highlight=()
    ) -> np.ndarray | None:
        """Draw one frame of the team.

        Parameters
        ----------
        p : (N, 3) array [m]
            Positions.
        rot : (N, 3, 3) array
            Body-to-inertial rotation matrices (the body axes drawn in red, green, blue).
        edges : (M, 2) int array
            The tree's edges.
        margins : (M,) array
            Each edge's normalized margin: its colour goes from green (1, zero error)
            through yellow to red (0, on the bound).
        radius : (N,) array [m]
            Body radii.
        title : str
            Drawn above the frame.
        highlight : collection of int
            Edges drawn thick with a black outline (e.g. one that left its envelope).

        Returns
        -------
        ndarray of uint8, shape (height, width, 3) or None
            The frame off-screen; None in a window, or for ``human`` without a display.
        """
        if self.headless_human:
            return None
        ax = self.ax
        ax.cla()
        n = len(p)
        span = float(np.ptp(p, axis=0).max() / 2 + radius.max() + 0.5)
        c = p.mean(axis=0)
        for k, (a, b) in enumerate(edges):
            seg = p[[a, b]]
            if k in highlight:
                ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="k", lw=7.0)
            lw = 4.5 if k in highlight else 2.5
            ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=_margin_colour(margins[k]), lw=lw)
        size_pts = (radius / span * 0.5 * self.fig.get_size_inches()[0] * 72) ** 2
        ax.scatter(
            p[:, 0], p[:, 1], p[:, 2], s=size_pts, c="tab:blue", alpha=0.35, depthshade=False
        )
        axis_len = 0.8 * radius
        for i in range(n):
            for j, col in enumerate(("r", "g", "b")):
                d = rot[i][:, j] * axis_len[i]
                ax.plot(
                    [p[i, 0], p[i, 0] + d[0]],
                    [p[i, 1], p[i, 1] + d[1]],
                    [p[i, 2], p[i, 2] + d[2]],
                    color=col,
                    lw=1.2,
                )
        ax.set_xlim(c[0] - span, c[0] + span)
        ax.set_ylim(c[1] - span, c[1] + span)
        ax.set_zlim(c[2] - span, c[2] + span)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(title, fontsize=9)
        if self.human:
            self.fig.canvas.draw_idle()
            self.fig.canvas.flush_events()
            return None
        self.fig.canvas.draw()
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[..., :3]).copy()

    def close(self) -> None:
        """Close the window (``human``) and drop the figure."""
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.fig = None
