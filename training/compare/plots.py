"""The figures of ``compare`` beyond the evaluation's own: learning curves and per-agent gains.

Figures are made with ``matplotlib.figure.Figure`` (never through ``pyplot``'s
global state, so the user's backend is never switched) and finished by
:mod:`consensus_env.plotting`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from consensus_env.plotting import label_axes, save_figure
from consensus_env.scenario.spec import Scenario
from training.env_factory import is_multi_agent
from training.evaluate import EvaluationReport
from training.learners.selection import read_learning_curve

__all__ = ["compare_plots", "plot_agent_gains", "plot_learning_curves"]


def plot_learning_curves(
    sources: dict[str, Path],
    png: Path,
    title: str,
    *,
    step_scale: dict[str, float] | None = None,
    step_label: str = "environment steps (agent-steps for per-agent envs)",
) -> Path | None:
    """Mean and CVaR95 of the evaluation return against environment steps and wall
    time, one line pair per ``learning_curve.csv`` in ``sources`` (missing or empty
    files are skipped; ``None`` if none is left).  A symmetric-log y axis: returns
    of exploding episodes span many decades.  ``step_scale`` multiplies a source's
    steps (e.g. ``N`` for a central learner of ``N`` gains, whose one env step is
    ``N`` agent-steps), so that every curve shares the x axis ``step_label``."""
    from matplotlib.figure import Figure

    curves = {}
    for label, path in sources.items():
        rows = read_learning_curve(path) if Path(path).exists() else {"timesteps": []}
        if len(rows["timesteps"]):
            curves[label] = rows
    if not curves:
        return None
    fig = Figure(figsize=(9.6, 3.6), dpi=100)
    axes = fig.subplots(1, 2)
    scale = step_scale or {}
    for ax, key, xlabel in (
        (axes[0], "timesteps", step_label),
        (axes[1], "wall_seconds", "wall time (s)"),
    ):
        for label, rows in curves.items():
            x = rows[key] * (scale.get(label, 1.0) if key == "timesteps" else 1.0)
            ax.plot(x, rows["mean"], marker="o", ms=3, label=f"{label} mean")
            ax.plot(x, rows["cvar95"], marker="x", ms=3, label=f"{label} CVaR95")
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=10.0)
        label_axes(ax, ylabel="evaluation return (symlog)")
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, png)


def plot_agent_gains(report: EvaluationReport, sc: Scenario, png: Path) -> Path:
    """Each row's time-averaged gain of every agent (rows of one common gain left
    out) against the exact-optimal per-agent gains (a thick black line)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.subplots()
    agents = np.arange(sc.num_agents)
    markers = iter("s^vDx+*<>ph" * 3)
    for name, ro in report.rollouts.items():
        g = ro.gains.reshape(ro.gains.shape[0], ro.gains.shape[1], -1)
        if g.shape[-1] != sc.num_agents:
            continue
        per_agent = g.mean(axis=(0, 1))
        if np.allclose(per_agent, per_agent[0]):
            continue  # a common gain (k*, the exact-optimal constant)
        if name.startswith("exact-optimal per-agent"):
            ax.plot(agents, per_agent, "-o", lw=2.5, ms=7, color="black", label=name)
            continue
        # A distinct marker per row, the safety-layer rows dotted: a row that
        # coincides with another (a layer that does not bind) stays visible.
        ls = ":" if name.endswith("safety layer") else "--"
        ax.plot(agents, per_agent, ls, marker=next(markers), ms=5, label=name)
    ax.set_yscale("log")
    ylabel = "gain, mean over steps and episodes"
    label_axes(ax, "agent", ylabel, f"{sc.name}: per-agent gains", title_size=9)
    return save_figure(fig, png)


def compare_plots(
    report: EvaluationReport, sc: Scenario, curves: dict[str, Path], out: Path
) -> list[Path]:
    """``learning_curve.png`` (the learners' ``curves``: row label -> ``learning_curve.csv``)
    and, for per-agent scenarios, ``agent_gains.png``."""
    files = []
    kwargs: dict[str, Any] = {}
    if is_multi_agent(sc):
        # CMA-ES and per-agent envs count agent-steps; a central learner env steps.
        kwargs["step_label"] = "agent-steps (env steps x N for a central learner)"
        central = {k: float(sc.num_agents) for k in curves if k.endswith("(central)")}
        if central:
            kwargs["step_scale"] = central
    png = plot_learning_curves(
        curves, out / "learning_curve.png", f"{sc.name}: learning curves", **kwargs
    )
    if png is not None:
        files.append(png)
    if is_multi_agent(sc):
        files.append(plot_agent_gains(report, sc, out / "agent_gains.png"))
    return files
