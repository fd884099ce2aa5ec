"""Checks of the open-problem models (:mod:`consensus_env.open_problems`).

One recipe per model, each judged by :func:`~consensus_env.verify.judge.judge`:

* discrete time (Bernoulli fading, dithered log quantiser): the exact moment
  recursion against Monte Carlo of the integrator, the threshold against the
  two-agent and circulant closed forms, the ``h -> 0`` limit against
  Corollary 4.1 and the continuous-time rate optimum; curve ``eps_c`` against
  ``p`` and ``rho``;
* random link failures (i.i.d., Gilbert-Elliott): exact moments against Monte
  Carlo, the SDE threshold against Corollary 4.1 for every ``p`` (a theorem of
  :mod:`~consensus_env.open_problems.link_failure`); curve rate and threshold
  against ``p``;
* leader tracking: exact tracking error against Monte Carlo, the star closed
  form, the ramp's steady state;
* measurement delay: augmented moments against Monte Carlo, the noise-free
  Levin-May limit, the Wang-Elia trade-off (gain limit and best rate fall
  with ``tau``); curve against ``tau``.

:func:`check_open_problems` returns the curves; :func:`write_open_problem_plots`
draws them and :func:`write_open_problem_curves` stores them as JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env import theory as th
from consensus_env.exact import dense as mom
from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.open_problems.delay import DelayedConsensus, delay_tradeoff, noise_free_limit
from consensus_env.open_problems.discrete import (
    DiscreteConsensus,
    circulant_threshold,
    continuous_limit,
    two_agent_threshold,
)
from consensus_env.open_problems.laws import BernoulliFading, DitheredLogQuantizer
from consensus_env.open_problems.leader import LeaderTracking
from consensus_env.open_problems.link_failure import LinkFailures
from consensus_env.plotting import label_axes, save_figure
from consensus_env.verify.judge import Adder

__all__ = [
    "check_delay",
    "check_discrete",
    "check_leader",
    "check_link_failures",
    "check_open_problems",
    "write_open_problem_curves",
    "write_open_problem_plots",
]

SIGMA = 0.5


def _mc(add: Adder, claim: str, case: str, exact: float, mean: Any, se: Any, paths: int) -> None:
    """Equality of an exact moment and the last Monte Carlo ``mean`` (``se``) of a run."""
    method = f"Monte Carlo, {paths} paths"
    add(claim, "open problem", case, "equal", exact, mean[-1], se[-1], method)


def _closed_form(add: Adder, claim: str, case: str, closed: float, exact: float) -> None:
    """Equality of a closed-form threshold and the exact one (spectral radius)."""
    method = "spectral radius of the moment map"
    add(claim, "closed form", case, "equal", closed, exact, 0.0, method)


_CIRCULANT = "discrete time: circulant closed form of eps_c"


def check_discrete(add: Adder, quick: bool, seed: int) -> dict[str, Any]:
    """Discrete-time martingale-difference noise (fading, quantisation)."""
    paths = 3000 if quick else 20000
    ring6 = make_network("ring", num_agents=6)
    for law in (BernoulliFading(0.6), DitheredLogQuantizer(0.4)):
        dc = DiscreteConsensus(ring6, law)
        eps = 0.7 * dc.threshold()
        run = dc.simulate(eps, 20, paths=paths, record_every=20, seed=seed)
        exact = dc.second_moment(eps, 20)[-1]
        claim = "discrete time: exact moment recursion = Monte Carlo of the integrator"
        where = f"ring(6), {law!r}, eps = 0.7 eps_c, t = 20"
        _mc(add, claim, where, exact, run.msd, run.msd_se, paths)
    two = make_network("complete", num_agents=2)
    for p in (0.3, 0.8):
        for coupling in ("independent", "symmetric"):
            law = BernoulliFading(p)
            _closed_form(
                add,
                "discrete time: two-agent fading eps_c = 2/(1+p) (indep.), 1 (symmetric)",
                f"two agents, p = {p}, {coupling}",
                two_agent_threshold(law, coupling),
                DiscreteConsensus(two, law, coupling=coupling).threshold(),
            )
    curves = _discrete_curves(add, quick)
    curves["continuous_limit"] = _discrete_continuous_limit(add)
    return curves


def _threshold_row(dc: DiscreteConsensus, key: str, value: float) -> dict[str, float]:
    """``eps_c``, the rate-optimal step and its rate per step of ``dc``, at ``key = value``."""
    ec = dc.threshold()
    eo, ro = dc.optimal_step(ec)
    return {key: float(value), "eps_c": ec, "eps_opt": eo, "rate_per_step": ro}


def _discrete_curves(add: Adder, quick: bool) -> dict[str, Any]:
    """``eps_c`` against the fading ``p`` and the quantiser's ``rho`` on ring(10), with
    the circulant closed form at a few points."""
    ring10 = make_network("ring", num_agents=10)
    grid_p = (0.2, 0.5, 0.8, 1.0) if quick else tuple(np.round(np.linspace(0.1, 1.0, 10), 3))
    grid_rho = (0.2, 0.5, 0.8) if quick else tuple(np.round(np.linspace(0.1, 0.9, 9), 3))
    curve_p, curve_pu, curve_rho = [], [], []
    for p in grid_p:
        for variant, curve in (("received", curve_p), ("unbiased", curve_pu)):
            law = BernoulliFading(float(p), variant)
            curve.append(_threshold_row(DiscreteConsensus(ring10, law), "p", p))
            if variant == "received" and p in (0.5, 1.0):
                closed = circulant_threshold(ring10, law)
                _closed_form(add, _CIRCULANT, f"ring(10), {law!r}", closed, curve[-1]["eps_c"])
    for rho in grid_rho:
        law = DitheredLogQuantizer(float(rho))
        curve_rho.append(_threshold_row(DiscreteConsensus(ring10, law), "rho", rho))
        if rho == grid_rho[1]:
            closed = circulant_threshold(ring10, law)
            _closed_form(add, _CIRCULANT, f"ring(10), {law!r}", closed, curve_rho[-1]["eps_c"])
    return {"fading_received": curve_p, "fading_unbiased": curve_pu, "quantizer": curve_rho}


def _discrete_continuous_limit(add: Adder) -> list[dict[str, float]]:
    """The EM chain's threshold and rate-optimal gain as ``h -> 0`` (ring(5)), against
    Cor. 4.1 and the exact continuous-time rate optimum."""
    ring5 = make_network("ring", num_agents=5)
    hs = (1e-1, 1e-2, 1e-3)
    lim = continuous_limit(ring5, SIGMA, hs)
    noise = HomogeneousNoise(SIGMA)
    kc_ct = 5 / (4 * SIGMA**2)
    k_rate = mom.optimal_constant_gain(ring5, noise, objective="rate").gain
    k_star = th.k_star(ring5, noise)
    add(
        "discrete time -> continuous: k_c(h) -> N/((N-1) sigma^2) (gap < 1% at h = 1e-3)",
        "Cor. 4.1",
        "ring(5), sigma = 0.5",
        "equal",
        kc_ct,
        lim[-1]["k_threshold"],
        0.0,
        "EM chain, h = 1e-3",
        rtol=1e-2,
    )
    add(
        "discrete time -> continuous: rate-optimal k(h) -> continuous rate optimum (gap < 2%)",
        "moments",
        "ring(5), sigma = 0.5",
        "equal",
        float(k_rate),
        lim[-1]["k_rate_optimal"],
        0.0,
        "EM chain, h = 1e-3",
        rtol=2e-2,
    )
    for row in lim:
        row.update({"k_c_continuous": kc_ct, "k_rate_continuous": float(k_rate), "k_star": k_star})
    return lim


def check_link_failures(add: Adder, quick: bool, seed: int) -> dict[str, Any]:
    """Random link failures, i.i.d. and Gilbert-Elliott."""
    paths = 3000 if quick else 20000
    ring = make_network("ring", num_agents=5)
    noise = HomogeneousNoise(SIGMA)
    for recover, label in ((None, "i.i.d."), (0.25, "Gilbert-Elliott, recover 0.25")):
        lf = LinkFailures(ring, noise, 0.6, recover=recover, dt=0.2, substeps=10)
        run = lf.simulate(2.0, 10, paths=paths, seed=seed)
        exact = lf.second_moment(2.0, 10)[-1]
        claim = "link failures: exact moments = Monte Carlo of the integrator"
        where = f"ring(5), p = 0.6, {label}, k = 2, t = 2"
        _mc(add, claim, where, exact, run.msd, run.msd_se, paths)
    kc = 5 / (4 * SIGMA**2)
    for p in (0.3, 0.8):
        for recover in (None, 0.2):
            lf = LinkFailures(ring, noise, p, recover=recover)
            add(
                "link failures: SDE gain threshold = N/((N-1) sigma^2) for every p",
                "proved in link_failure",
                f"ring(5), p = {p}, {'i.i.d.' if recover is None else 'Markov r = 0.2'}",
                "equal",
                kc,
                lf.threshold(exact=True, rtol=1e-6),
                0.0,
                "spectral radius, exact interval operators",
                rtol=1e-5,
            )
    grid = (0.2, 0.5, 0.8, 1.0) if quick else tuple(np.round(np.linspace(0.1, 1.0, 10), 3))
    k_star = th.k_star(ring, noise)
    curve = []
    for p in grid:
        iid = LinkFailures(ring, noise, float(p))
        row = {
            "p": float(p),
            "rate_iid": iid.rate(k_star, exact=True),
            "k_c_em": iid.threshold(rtol=1e-5),
            "k_c_sde": kc,
        }
        if p < 1.0:
            # Gilbert-Elliott links with lag-one correlation 1 - f - r = 0.5
            markov = LinkFailures(ring, noise, float(p), recover=0.5 * float(p))
            row["rate_markov"] = markov.rate(k_star, exact=True)
        curve.append(row)
    rates = [r["rate_iid"] for r in curve]
    add(
        "link failures: the m.s. rate at k* increases with p",
        "open problem",
        "ring(5), i.i.d.",
        "bool",
        True,
        bool(np.all(np.diff(rates) > 0)),
        0.0,
        "exact rates on the p grid",
    )
    return {"link_failure": curve}


def check_leader(add: Adder, quick: bool, seed: int) -> dict[str, Any]:
    """Leader tracking with a constant and a ramp leader."""
    paths = 3000 if quick else 20000
    ring = make_network("ring", num_agents=6)
    for v in (0.0, 0.8):
        lt = LeaderTracking(ring, HomogeneousNoise(SIGMA), leader=2, velocity=v)
        run = lt.simulate(1.5, horizon=3.0, dt=0.02, paths=paths, record_every=150, seed=seed)
        exact = lt.em_error(1.5, 0.02, 150)[-1]
        claim = "leader tracking: exact tracking-error moments = Monte Carlo of the integrator"
        where = f"ring(6), leader 2, v = {v}, k = 1.5, t = 3"
        _mc(add, claim, where, exact, run.mse, run.mse_se, paths)
    star = make_network("star", num_agents=6)
    for coupling in ("independent", "symmetric"):
        add(
            "leader tracking: star led by its centre has k_c = 2/sigma^2",
            "closed form",
            f"star(6), {coupling}",
            "equal",
            2 / SIGMA**2,
            LeaderTracking(star, HomogeneousNoise(SIGMA, coupling), 0).threshold(),
            0.0,
            "spectral abscissa",
        )
    lt = LeaderTracking(ring, HomogeneousNoise(SIGMA), leader=0, velocity=0.5)
    add(
        "leader tracking: ramp steady state = long-run exact moment",
        "open problem",
        "ring(6), v = 0.5, k = 1",
        "equal",
        lt.steady_state_error(1.0),
        float(lt.error(1.0, [300.0])[0]),
        0.0,
        "stationary solution vs matrix exponential",
        rtol=1e-5,
    )
    return {
        "leader": [
            {"graph": "ring(6)", "k_c": lt.threshold(), "k_c_consensus": 6 / (5 * SIGMA**2)}
        ]
    }


def check_delay(add: Adder, quick: bool, seed: int) -> dict[str, Any]:
    """Measurement delay of ``tau`` integrator steps."""
    paths = 3000 if quick else 20000
    ring = make_network("ring", num_agents=5)
    noise = HomogeneousNoise(SIGMA)
    dc = DelayedConsensus(ring, noise, 3, h=0.05)
    run = dc.simulate(1.0, 60, paths=paths, record_every=60, seed=seed)
    claim = "delay: exact augmented-state moments = Monte Carlo of the integrator"
    where = "ring(5), tau = 3, h = 0.05, k = 1, t = 60 steps"
    _mc(add, claim, where, dc.second_moment(1.0, 60)[-1], run.msd, run.msd_se, paths)
    for tau in (1, 3):
        add(
            "delay: noise-free gain limit = Levin-May 2 cos(tau pi/(2 tau+1)) / (h lambda_N)",
            "Levin & May 1976",
            f"ring(5), tau = {tau}, h = 0.05, sigma = 0",
            "equal",
            noise_free_limit(ring, tau, 0.05),
            DelayedConsensus(ring, HomogeneousNoise(0.0), tau, h=0.05).threshold(),
            0.0,
            "spectral radius of the augmented moment map",
            rtol=1e-5,
        )
    taus = (0, 2, 4, 8) if quick else (0, 1, 2, 3, 4, 6, 8, 10, 12)
    rows = delay_tradeoff(ring, noise, taus, h=0.05)
    kc = [r["k_threshold"] for r in rows]
    rate = [r["rate"] for r in rows]
    add(
        "delay (Wang-Elia trade-off): the m.s. gain limit falls as tau grows",
        "Wang & Elia",
        "ring(5), h = 0.05",
        "bool",
        True,
        bool(np.all(np.diff(kc) < 0)),
        0.0,
        "exact thresholds on the tau grid",
    )
    add(
        "delay (Wang-Elia trade-off): the best m.s. rate falls as tau grows",
        "Wang & Elia",
        "ring(5), h = 0.05",
        "bool",
        True,
        bool(np.all(np.diff(rate) < 0)),
        0.0,
        "exact optimal rates on the tau grid",
    )
    return {"delay": rows}


def check_open_problems(add: Adder, quick: bool, seed: int) -> dict[str, Any]:
    """Every open-problem recipe; returns the curves by name."""
    curves: dict[str, Any] = {}
    for recipe in (check_discrete, check_link_failures, check_leader, check_delay):
        curves.update(recipe(add, quick, seed))
    return curves


def write_open_problem_curves(out_dir: Path, curves: dict[str, Any]) -> Path:
    """``open_problems.json``: the threshold and rate curves."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        return v

    data = {k: [{a: clean(b) for a, b in r.items()} for r in rows] for k, rows in curves.items()}
    path = Path(out_dir) / "open_problems.json"
    path.write_text(json.dumps(data, indent=1))
    return path


def write_open_problem_plots(out_dir: Path, curves: dict[str, Any]) -> list[Path]:
    """Threshold curves against ``p``, ``rho`` and ``tau`` (own figures, Agg canvas)."""
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    files = []
    fig = Figure(figsize=(9, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    for key, label in (("fading_received", "c = theta"), ("fading_unbiased", "c = theta / p")):
        rows = curves[key]
        ax1.plot([r["p"] for r in rows], [r["eps_c"] for r in rows], "o-", label=f"eps_c, {label}")
        ax1.plot(
            [r["p"] for r in rows], [r["eps_opt"] for r in rows], "x--", label=f"eps_opt, {label}"
        )
    label_axes(
        ax1,
        "reception probability p",
        "step size eps",
        "ring(10), Bernoulli fading: exact m.s. threshold",
    )
    rows = curves["quantizer"]
    ax2.plot([r["rho"] for r in rows], [r["eps_c"] for r in rows], "o-", label="eps_c")
    ax2.plot([r["rho"] for r in rows], [r["eps_opt"] for r in rows], "x--", label="eps_opt")
    label_axes(ax2, "quantiser density rho", title="ring(10), dithered log quantiser")
    files.append(save_figure(fig, out_dir / "open_discrete_threshold.png", dpi=110))

    fig = Figure(figsize=(9, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    rows = curves["link_failure"]
    ps = [r["p"] for r in rows]
    ax1.plot(ps, [r["rate_iid"] for r in rows], "o-", label="i.i.d.")
    mk = [r for r in rows if "rate_markov" in r]
    ax1.plot(
        [r["p"] for r in mk],
        [r["rate_markov"] for r in mk],
        "s--",
        label="Gilbert-Elliott (correlation 0.5)",
    )
    label_axes(
        ax1,
        "link-up probability p",
        "exact m.s. rate at k*",
        "ring(5), sigma = 0.5: random link failures",
    )
    ax2.plot(ps, [r["k_c_em"] for r in rows], "o-", label="EM chain (h = 0.01)")
    ax2.plot(ps, [r["k_c_sde"] for r in rows], "k:", label="SDE: N/((N-1) sigma^2)")
    label_axes(ax2, "link-up probability p", "m.s. gain threshold")
    files.append(save_figure(fig, out_dir / "open_link_failure.png", dpi=110))

    fig = Figure(figsize=(9, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    rows = curves["delay"]
    taus = [r["tau"] for r in rows]
    ax1.plot(taus, [r["k_threshold"] for r in rows], "o-", label="k_c (noise sigma = 0.5)")
    ax1.plot(taus, [r["k_noise_free"] for r in rows], "k:", label="noise-free (Levin-May)")
    ax1.plot(taus, [r["k_rate_optimal"] for r in rows], "x--", label="rate-optimal k")
    label_axes(ax1, "delay tau (steps of h = 0.05)", "gain", "ring(5): gain limit against delay")
    ax2.plot(taus, [r["rate"] for r in rows], "o-")
    label_axes(
        ax2,
        "delay tau",
        "best exact m.s. rate",
        "Wang-Elia: robustness against speed",
        legend=False,
    )
    files.append(save_figure(fig, out_dir / "open_delay_tradeoff.png", dpi=110))
    return files
