"""``run_verification``: every check of the catalogue, then the reports and plots."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from consensus_env.exact import dense as mom
from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.verify.almost_sure import check_almost_sure
from consensus_env.verify.cases import SIGMA, Case, Catalogue, catalogue, homogeneous_name
from consensus_env.verify.judge import Adder, CheckList
from consensus_env.verify.mean_square import (
    check_kstar,
    check_ms_thresholds,
    check_nonlinear_ms_bound,
    check_rates_and_errors,
)
from consensus_env.verify.open_problems import (
    check_open_problems,
    write_open_problem_curves,
    write_open_problem_plots,
)
from consensus_env.verify.oracles import benchmark_moment_engine, check_engine
from consensus_env.verify.report import VerificationReport, write_plots, write_reports

__all__ = ["ENGINE_CASES", "run_verification"]


#: The cases of the simulator and engine oracles (quick, full).
ENGINE_CASES = {
    True: (homogeneous_name("ring(6)"), "ring(6), matrix Sigma (n=2), independent"),
    False: (
        homogeneous_name("ring(6)"),
        homogeneous_name("ring(10)"),
        "star(5), matrix Sigma (n=2), independent",
        homogeneous_name("ring(6)", "symmetric"),
    ),
}


def run_verification(out_dir: Path, quick: bool, seed: int = 0) -> VerificationReport:
    """Run every check, write ``report.md``, ``report.json`` and PNG plots to ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        Output folder (created).
    quick : bool
        CI mode (a few small cases, short Monte Carlo; under two minutes on two
        cores) or the full grid.
    seed : int
        Seeds initial states, random graphs, heterogeneous intensities and
        Monte Carlo.

    Returns
    -------
    VerificationReport
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checks = CheckList()
    add = checks.add
    cat = catalogue(quick, seed)
    ms_cases = cat.group("mean_square")
    _check_mean_square(cat, add, quick, seed)
    _check_almost_sure(cat, add, quick, seed)
    # The open problems: discrete time, link failures, leader tracking, delay.
    curves = check_open_problems(add, quick, seed)
    # Simulator and engine oracles.
    sims = {}
    for name in ENGINE_CASES[quick]:
        case = cat[name]
        bound = case.noise.bind(case.network, case.state_dim)
        kc = _ms_threshold(case) if (bound.coupling == "independent") else 1.0
        sims[case.name] = (case, 0.5 * kc, check_engine(case, 0.5 * kc, add, quick, seed))
    files = write_plots(out_dir, ms_cases, sims, seed)
    files += write_open_problem_plots(out_dir, curves)
    benches = _benchmarks(cat, quick, seed)
    report = VerificationReport(
        list(checks), out_dir, files, time.perf_counter() - t0, quick, seed, benches
    )
    write_reports(report)
    report.files.append(write_open_problem_curves(out_dir, curves))
    return report


def _ms_threshold(case: Case) -> float:
    """The exact m.s. gain threshold ``k_c`` of ``case``."""
    bound = case.noise.bind(case.network, case.state_dim)
    return mom.ms_gain_threshold(case.network, bound, state_dim=case.state_dim)


def _check_mean_square(cat: Catalogue, add: Adder, quick: bool, seed: int) -> None:
    """Thresholds, rates and errors at fractions of ``k_c``, ``k*``; the nonlinear case."""
    for case in cat.group("mean_square"):
        check_ms_thresholds(case, add)
        kc = _ms_threshold(case)
        fracs = (0.25, 0.5, 0.9) if quick else (0.1, 0.25, 0.5, 0.75, 0.9, 0.99)
        for f in fracs:
            check_rates_and_errors(case, f * kc, f"k={f:g} k_c", add, seed)
        check_kstar(case, add)
    # A nonlinear intensity (Thm 3.1 / 3.2 only), by Monte Carlo.
    for case in cat.group("nonlinear"):
        check_nonlinear_ms_bound(case, add, quick, seed)


def _check_almost_sure(cat: Catalogue, add: Adder, quick: bool, seed: int) -> None:
    """The almost-sure claims: symmetric cases, then independent ones around ``k_c``."""
    for case in cat.group("symmetric"):
        s = case.noise.bind(case.network, 1).sigma_bar
        gains = [(0.5, "k=0.5")]
        if s > 2:
            gains.append((-2.4 / s**2, "k=-2.4/sigma^2 (k sigma^2/2 < -1)"))
        check_almost_sure(case, gains, add, quick, seed)
    for case in cat.group("independent_as"):
        bound = case.noise.bind(case.network, case.state_dim)
        kc = _ms_threshold(case)
        gains = [(0.5 * kc, "k=0.5 k_c"), (1.3 * kc, "k=1.3 k_c (m.s. unstable)")]
        if case.network.num_agents == 2 and case.state_dim == 1:
            s2 = float(bound.sigma @ bound.sigma)
            gains.append((-4.4 / s2, "k=-4.4/s^2 (two-agent a.s. region)"))
        check_almost_sure(case, gains, add, quick, seed)


def _benchmarks(cat: Catalogue, quick: bool, seed: int) -> list[dict[str, Any]]:
    """The exact engine against Monte Carlo on ring(10) (and ring(40), ring(100) in full)."""
    nets = cat.networks
    benches = [benchmark_moment_engine(nets["ring(10)"], HomogeneousNoise(SIGMA), 0.5, seed=seed)]
    if not quick:
        big = make_network("ring", num_agents=100)
        mid = make_network("ring", num_agents=40)
        benches.append(benchmark_moment_engine(mid, HomogeneousNoise(SIGMA), 0.5, seed=seed))
        benches.append(benchmark_moment_engine(big, HomogeneousNoise(SIGMA), 0.5, seed=seed))
    for b, name in zip(benches, ("ring(10)", "ring(40)", "ring(100)"), strict=False):
        b["network"] = name
    return benches
