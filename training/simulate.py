"""The Monte Carlo summary behind ``consensus-env simulate`` and sweep runs."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env.envs.rollout import simulate_scenario
from consensus_env.plotting import label_axes, save_figure
from consensus_env.scenario.open_problem_fields import has_open_problem_fields
from consensus_env.scenario.spec import Scenario
from consensus_env.sim.dynamics import MAX_SIMULATION_STEPS, SimulationResult, simulate
from consensus_env.theory import k_star_sigma_bar, small_gain_bound
from training.outputs import record_output

__all__ = ["monte_carlo_summary", "plot_disagreement"]


def monte_carlo_summary(
    sc: Scenario,
    gain: float | str | None = None,
    *,
    paths: int = 2000,
    horizon: float = 10.0,
    dt: float = 1e-2,
    seed: int = 0,
    max_steps: int = MAX_SIMULATION_STEPS,
) -> tuple[dict[str, Any], SimulationResult]:
    """Simulate a scenario at a constant gain and summarise the run.

    Parameters
    ----------
    sc : Scenario
        The model (its graph, noise and state dimension; the graph is drawn
        with ``seed`` when the scenario redraws it).
    gain : float, "k_star", "small_gain" or None
        Constant gain; ``None`` and ``"k_star"`` mean the paper's ``k*`` at
        ``sigma_bar``; ``"small_gain"`` the baseline ``1/(2 sigma_bar^2)``.
    paths, horizon, dt, seed, max_steps :
        As for :func:`~consensus_env.sim.dynamics.simulate`.

    Returns
    -------
    summary : dict
        Spectrum, ``sigma_bar``, ``k*``, Theorem 3.2's bound, the gain,
        ``E||delta(T)||^2 / E||delta(0)||^2``, the least-squares slope of its
        log (the m.s. rate), ``E||avg x(T) - avg x(0)||^2``, the diverged
        fraction and the wall time.
    result : SimulationResult
    """
    net = sc.build_network(np.random.default_rng(seed))
    noise = sc.build_noise(net)
    bound = noise.bind(net, sc.state_dim)
    kstar = k_star_sigma_bar(net, bound, sc.state_dim)
    gain = _constant_gain(sc, gain, kstar, float(bound.sigma_bar))
    t0 = time.perf_counter()
    if has_open_problem_fields(sc):  # the scenario's own chain and time step
        res = simulate_scenario(sc, gain, paths=paths, horizon=horizon, seed=seed)
        dt = sc.dt
    else:
        res = simulate(
            net,
            noise,
            gain,
            state_dim=sc.state_dim,
            paths=paths,
            horizon=horizon,
            dt=dt,
            seed=seed,
            max_steps=max_steps,
        )
    wall = time.perf_counter() - t0
    rel = res.msd / res.msd[0]
    ok = np.isfinite(rel) & (rel > 0)
    slope = float(np.polyfit(res.times[ok], np.log(rel[ok]), 1)[0]) if ok.sum() > 2 else np.nan
    spec = net.spectrum()
    summary = {
        "scenario": sc.name,
        "graph": net.name,
        "num_agents": net.num_agents,
        "lambda2": spec.lambda2,
        "lambdaN": spec.lambdaN,
        "sigma_bar": float(bound.sigma_bar),
        "gain": gain,
        "k_star": float(kstar),
        "gain_over_k_star": gain / kstar if kstar else float("nan"),
        "small_gain_bound": float(small_gain_bound(net, bound, sc.state_dim)),
        "paths": paths,
        "horizon": horizon,
        "dt": dt,
        "msd_final_relative": float(rel[-1]),
        "msd_log_slope": slope,
        "drift_ms_final": float(res.drift_ms[-1]),
        "diverged_fraction": float(res.diverged.mean()),
        "wall_seconds": wall,
    }
    return summary, res


def _constant_gain(
    sc: Scenario, gain: float | str | None, kstar: float, sigma_bar: float
) -> float:
    """The gain of :func:`monte_carlo_summary`: ``k* = N / (2 (N-1) sigma_bar^2)`` for
    ``None`` / ``"k_star"``, ``1 / (2 sigma_bar^2)`` for ``"small_gain"``, else ``gain``."""
    from agents.baselines import small_gain_policy

    if gain is None or gain == "k_star":
        if not np.isfinite(kstar):
            raise ValueError(
                f"the default gain k* = N / (2 (N-1) sigma_bar^2) is infinite for sigma_bar = "
                f"{sigma_bar:g} (noise-free scenario {sc.name!r}); give a gain "
                "(--gain) or a sigma > 0"
            )
        return float(kstar)
    if gain == "small_gain":
        return float(small_gain_policy(sc).gain)
    return float(gain)


def plot_disagreement(res: SimulationResult, summary: dict[str, Any], path: Path) -> None:
    """``||delta(t)||^2`` of 20 paths and the Monte Carlo mean with its 95% band."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.subplots()
    t = res.times
    for i in range(min(20, res.paths)):
        ax.semilogy(t, res.disagreement[i], color="0.75", lw=0.6)
    lo = np.maximum(res.msd - 1.96 * res.msd_se, 1e-300)
    ax.fill_between(t, lo, res.msd + 1.96 * res.msd_se, color="C0", alpha=0.3)
    ax.semilogy(t, res.msd, color="C0", lw=2, label="E||delta(t)||^2 (Monte Carlo, 95% CI)")
    title = (
        f"{summary['graph']}, sigma_bar={summary['sigma_bar']:g}, k={summary['gain']:.3g} "
        f"(k*={summary['k_star']:.3g})"
    )
    label_axes(ax, "t", "||delta(t)||^2", title, title_size=9, legend=False)
    ax.legend(fontsize=8)
    record_output(save_figure(fig, path))  # listed in the run folder's run.json
