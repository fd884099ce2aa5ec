"""The tail every figure of the package shares: labels, legend, layout, file.

Figures are :class:`matplotlib.figure.Figure` objects made by the caller
(never through ``pyplot``, so the user's backend is never switched); this
module only finishes them and imports nothing from matplotlib itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["label_axes", "save_figure"]


def label_axes(
    ax: Any,
    xlabel: str | None = None,
    ylabel: str | None = None,
    title: str | None = None,
    *,
    title_size: float = 8,
    legend: bool = True,
) -> None:
    """Axis labels, a small title (``title_size`` points) and a legend (7 points)."""
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title, fontsize=title_size)
    if legend:
        ax.legend(fontsize=7)


def save_figure(fig: Any, path: str | Path, *, dpi: float | None = None) -> Path:
    """Lay ``fig`` out tightly and write it to ``path`` (``dpi``: the figure's own if None)."""
    path = Path(path)
    fig.tight_layout()
    if dpi is None:
        fig.savefig(path)
    else:
        fig.savefig(path, dpi=dpi)
    return path
