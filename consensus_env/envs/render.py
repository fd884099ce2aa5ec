"""Headless rendering shared by the environments (matplotlib Agg)."""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.model.network import Network

__all__ = ["HumanWindow", "history_frame", "render_frame"]


def history_frame(network: Network, history: tuple[Any, Any, Any], title: str) -> np.ndarray:
    """:func:`render_frame` of one episode's recorded ``(times, states, gains)`` lists
    (``gains`` empty before the first step)."""
    times, states, gains = history
    return render_frame(
        network,
        np.asarray(times),
        np.stack(states),
        np.stack(gains) if len(gains) else None,
        title=title,
    )


def render_frame(
    network: Network,
    times: np.ndarray,
    states: np.ndarray,
    gains: np.ndarray | None = None,
    title: str = "",
) -> np.ndarray:
    """Draw agent states over time and the graph; return an RGB array.

    Parameters
    ----------
    network : Network
        The graph (drawn with nodes coloured by the current first state component).
    times : ndarray, shape (T,)
        Times of the recorded states.
    states : ndarray, shape (T, N, n)
        Agent states; the first component is plotted.
    gains : ndarray, shape (T - 1,) or (T - 1, N), optional
        Gains chosen so far, drawn in the third panel.  The panel is always
        there (empty before the first step), so every frame of an episode has
        the same size -- video writers (Gymnasium's ``RecordVideo``, SB3's
        ``VecVideoRecorder``) need that.
    title : str
        Figure title.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
    """
    import networkx as nx
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # A bare Figure on an Agg canvas: no pyplot state, no backend switch (which
    # would close the user's own pyplot windows).
    panels = 3
    fig = Figure(figsize=(4.0 * panels, 3.2), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, panels, 1)
    states = np.asarray(states)
    ax.plot(times, states[:, :, 0], lw=0.8)
    ax.set_xlabel("t")
    ax.set_ylabel("x_i (component 1)")
    ax.set_title("agent states")
    ax = fig.add_subplot(1, panels, 2)
    graph = network.to_networkx()
    pos = nx.spring_layout(graph, seed=0) if network.num_agents <= 200 else None
    if pos is not None:
        nx.draw_networkx(
            graph,
            pos=pos,
            ax=ax,
            node_size=120,
            with_labels=network.num_agents <= 20,
            font_size=7,
            node_color=states[-1, :, 0],
            cmap="viridis",
        )
    ax.set_title(f"graph (N={network.num_agents})")
    ax.axis("off")
    ax = fig.add_subplot(1, panels, 3)
    if gains is not None and len(gains):
        g = np.asarray(gains)
        ax.step(times[1 : len(g) + 1], g.reshape(len(g), -1), where="pre", lw=0.8)
    ax.set_xlabel("t")
    ax.set_title("gain")
    if title:
        fig.suptitle(title, fontsize=9)
    # A fixed layout (not tight_layout, which depends on tick labels) keeps
    # the panels in place from frame to frame; the canvas size is fixed by
    # figsize and dpi alone.
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.16, top=0.82, wspace=0.3)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()


class HumanWindow:
    """A matplotlib window showing the latest frame (``render_mode="human"``).

    Under a non-interactive backend (Agg, the headless default) the figure is
    drawn off screen and nothing is shown; no call blocks or sleeps.
    """

    def __init__(self, title: str = "") -> None:
        import matplotlib.pyplot as plt

        self._plt = plt
        self._fig = plt.figure(num=title or None)
        self._ax = self._fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self._ax.axis("off")
        self._image: Any = None

    def show(self, frame: np.ndarray) -> None:
        """Draw ``frame`` (uint8, shape (H, W, 3)) in the window."""
        if self._image is None:
            self._image = self._ax.imshow(frame)
            h, w = frame.shape[:2]
            self._fig.set_size_inches(w / self._fig.dpi, h / self._fig.dpi)
            self._plt.show(block=False)
        else:
            self._image.set_data(frame)
        self._fig.canvas.draw_idle()
        self._fig.canvas.flush_events()

    def close(self) -> None:
        """Close the window."""
        self._plt.close(self._fig)
