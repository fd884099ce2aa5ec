"""Headless rendering shared by the environments (matplotlib Agg)."""

from __future__ import annotations

import numpy as np

from consensus_env.network import Network

__all__ = ["render_frame"]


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
    gains : ndarray, shape (T,) or (T, N), optional
        Gains chosen so far (a third panel when given).
    title : str
        Figure title.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
    """
    import networkx as nx
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = 3 if gains is not None and len(gains) else 2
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
    if panels == 3:
        ax = fig.add_subplot(1, panels, 3)
        g = np.asarray(gains)
        ax.step(times[1 : len(g) + 1], g.reshape(len(g), -1), where="pre", lw=0.8)
        ax.set_xlabel("t")
        ax.set_title("gain")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    return rgb
