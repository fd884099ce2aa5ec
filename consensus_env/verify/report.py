"""The report writer: the result of a run, its Markdown and JSON reports and its plots."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from consensus_env import theory as th
from consensus_env.exact import dense as mom
from consensus_env.model.network import make_network
from consensus_env.plotting import label_axes, save_figure
from consensus_env.verify.cases import Case
from consensus_env.verify.judge import LOOSE_RATIO, Check

__all__ = ["VerificationReport", "write_plots", "write_reports"]


@dataclass
class VerificationReport:
    """Result of :func:`run_verification`.

    Attributes
    ----------
    checks : list of Check
        Every row.
    out_dir : Path
        Where ``report.md``, ``report.json`` and the plots were written.
    files : list of Path
        The files written.
    elapsed : float
        Wall time in seconds.
    quick : bool
        Quick (CI) or full mode.
    """

    checks: list[Check]
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    elapsed: float = 0.0
    quick: bool = True
    seed: int = 0
    benchmarks: list[dict[str, Any]] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        """Number of checks per verdict."""
        out = {"holds": 0, "holds but loose": 0, "fails": 0}
        for c in self.checks:
            out[c.verdict] += 1
        return out

    @property
    def failed(self) -> list[Check]:
        """Checks whose verdict is ``fails``."""
        return [c for c in self.checks if c.verdict == "fails"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary."""

        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return str(v)
            return v

        return {
            "mode": "quick" if self.quick else "full",
            "seed": self.seed,
            "elapsed_s": self.elapsed,
            "counts": self.counts(),
            "benchmarks": self.benchmarks,
            "checks": [
                {k: clean(v) for k, v in {**asdict(c), "verdict_text": c.verdict_text}.items()}
                for c in self.checks
            ],
        }


def write_plots(out_dir: Path, cases: list[Case], sims: dict, seed: int) -> list[Path]:
    """The report's PNG plots; each is drawn on a figure of its own and saved
    (matplotlib's global backend and pyplot state are never touched).

    Parameters
    ----------
    cases : list of Case
        The mean-square cases (the ``ring(10)`` homogeneous one is plotted).
    sims : dict
        Case name -> ``(case, gain, (SimulationResult, EMMoments))`` of the
        simulator oracles.
    """
    from matplotlib.figure import Figure

    files: list[Path] = []
    # 1. E||delta(t)||^2 against the theorem bounds (+ Monte Carlo).
    for cname, (case, gain, (sim, _em)) in sims.items():
        bound = case.noise.bind(case.network, case.state_dim)
        x0, d0 = case.x0(seed), case.delta0_sq(seed)
        t = np.linspace(0, sim.times[-1] * 2, 80)
        exact = mom.expected_disagreement(
            case.network, bound, t, gain, state_dim=case.state_dim, x0=x0
        )
        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
        ax.semilogy(t, exact, "k-", label="exact E||delta(t)||^2 (moment ODE)")
        ax.errorbar(
            sim.times,
            sim.msd,
            yerr=2 * sim.msd_se,
            fmt="o",
            ms=4,
            label="Monte Carlo (+-2 s.e.), EM dt=0.01",
        )
        if bound.coupling == "independent":
            t41 = th.theorem_4_1(case.network, bound, gain, case.state_dim, d0)
            ax.semilogy(t, t41.upper(t, d0), "r--", label="Thm 4.1 upper e^{-lmin(Psi_K) t}")
            ax.semilogy(t, t41.lower(t, d0), "b--", label="Thm 4.1 lower e^{-lmax(Psi_K) t}")
            t31 = th.theorem_3_1(case.network, bound, gain, case.state_dim, d0)
            if t31.condition.holds:
                ax.semilogy(t, t31.ms_bound(t, d0), "m:", label="Thm 3.1 e^{-2 lmin(Psi^f) t}")
        label_axes(ax, "t", "E||delta(t)||^2", f"{cname}\nk = {gain:.3g}")
        files.append(save_figure(fig, out_dir / f"msd_{len(files)}.png", dpi=110))
    # 2. Exact m.s. rate against k, with the Psi_K bounds and k*.
    case = next(c for c in cases if c.name.startswith("ring(10), homogeneous"))
    bound = case.noise.bind(case.network, 1)
    kc = mom.ms_gain_threshold(case.network, bound)
    ks = np.linspace(0.02, 0.999, 40) * kc
    rates = [mom.ms_decay_rate(case.network, bound, k).rate for k in ks]
    lo = [th.theorem_4_1(case.network, bound, k).lambda_min for k in ks]
    hi = [th.theorem_4_1(case.network, bound, k).lambda_max for k in ks]
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.plot(ks, rates, "k-", label="exact m.s. rate (-spectral abscissa)")
    ax.plot(ks, lo, "r--", label="lambda_min(Psi_K) (Thm 4.1)")
    ax.plot(ks, hi, "b--", label="lambda_max(Psi_K) (Thm 4.1)")
    ax.axvline(th.k_star(case.network, bound), color="g", ls=":", label="k* (paper)")
    best = mom.optimal_constant_gain(case.network, bound, objective="rate")
    ax.axvline(best.gain, color="k", ls=":", label="exact optimum")
    ax.set_ylim(bottom=0, top=max(rates) * 1.6)
    label_axes(ax, "k", "decay rate of E||delta||^2", case.name)
    files.append(save_figure(fig, out_dir / "rate_vs_gain.png", dpi=110))
    # 3. Two-agent symmetric exponent vs gain: exact, Cor 4.2 band.
    net2 = make_network("path", num_agents=2)
    s = 2.5
    ks = np.linspace(-1.0, 1.0, 81)
    exact = [th.two_agent_exact(s, s, k, "symmetric").lyapunov_exponent for k in ks]
    paper = [-(k + k**2 * s**2 / 2) * 2 for k in ks]
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.plot(ks, exact, "k-", label="exact exponent (GBM), symmetric w")
    ax.plot(ks, paper, "r--", label="Cor 4.2: -(k + k^2 s^2/2) l_2 (= l_N)")
    ax.axhline(0, color="grey", lw=0.5)
    label_axes(ax, "k", "lim log||delta||/t", f"{net2.name}, sigma = {s}")
    files.append(save_figure(fig, out_dir / "two_agent_exponent.png", dpi=110))
    return files


def _fmt(v: float) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:.5g}"


def write_reports(report: VerificationReport) -> None:
    """Write ``report.md`` and ``report.json`` of ``report`` to its folder."""
    out = report.out_dir
    lines = _header_lines(report) + _claim_lines(report.checks)
    lines += _table_lines(report.checks) + _benchmark_lines(report.benchmarks)
    lines += ["", "## Plots", ""]
    lines += [f"![{p.stem}]({p.name})" for p in report.files]
    md = out / "report.md"
    md.write_text("\n".join(lines) + "\n")
    js = out / "report.json"
    js.write_text(json.dumps(report.to_dict(), indent=1))
    report.files.extend([md, js])


def _header_lines(report: VerificationReport) -> list[str]:
    """Title, the verdict counts and how a verdict is reached."""
    counts = report.counts()
    return [
        f"# Verification report ({'quick' if report.quick else 'full'} mode, seed {report.seed})",
        "",
        f"{len(report.checks)} checks: {counts['holds']} hold, {counts['holds but loose']} hold "
        f"but are loose (ratio > {LOOSE_RATIO}), {counts['fails']} fail. "
        f"Elapsed {report.elapsed:.1f} s.",
        "",
        "Verdicts are computed by `consensus_env.verify.judge` from the numbers: an upper bound "
        "holds when measured <= predicted (+ 3 s.e. for Monte Carlo), a lower bound when "
        "measured >= predicted, an equality within 3 s.e. (or 1e-6 relative for exact values); "
        "ratio = predicted/measured for upper bounds, measured/predicted otherwise "
        "(sign-aware for exponents).",
        "",
    ]


def _claim_lines(checks: list[Check]) -> list[str]:
    """The summary by claim, every failed check and the loose bounds' ratio ranges."""
    lines = [
        "## Summary by claim",
        "",
        "| claim | holds | loose | fails | worst case |",
        "|---|---|---|---|---|",
    ]
    by_claim: dict[str, list[Check]] = {}
    for c in checks:
        by_claim.setdefault(c.claim, []).append(c)
    for claim, cs in by_claim.items():
        n_h = sum(c.verdict == "holds" for c in cs)
        n_l = sum(c.verdict == "holds but loose" for c in cs)
        n_f = sum(c.verdict == "fails" for c in cs)
        bad = [c for c in cs if c.verdict == "fails"] or [
            c for c in cs if c.verdict == "holds but loose"
        ]
        worst = f"{bad[0].case}: {bad[0].verdict_text}" if bad else ""
        lines.append(f"| {claim} | {n_h} | {n_l} | {n_f} | {worst} |")
    lines += ["", "## Every failed check", ""]
    fails = [c for c in checks if c.verdict == "fails"]
    lines += [
        f"- {c.claim} -- {c.case}: predicted {_fmt(c.predicted)}, measured {_fmt(c.measured)}"
        + (f" ± {_fmt(c.se)}" if c.se else "")
        for c in fails
    ] or ["none"]
    lines += ["", "## Loose bounds (ratio range per claim)", ""]
    for claim, cs in by_claim.items():
        loose = [c for c in cs if c.verdict == "holds but loose"]
        if loose:
            rs = [c.ratio for c in loose]
            cases = "; ".join(sorted({c.case.split(",")[0] for c in loose}))
            lines.append(
                f"- {claim}: {len(loose)} of {len(cs)} checks, ratio {min(rs):.3g} to "
                f"{max(rs):.3g} (graphs: {cases})"
            )
    return lines


def _table_lines(checks: list[Check]) -> list[str]:
    """The table of all checks."""
    lines = [
        "",
        "## All checks",
        "",
        "| claim | case | predicted | measured ± s.e. | verdict | method | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in checks:
        se = f" ± {_fmt(c.se)}" if c.se else ""
        lines.append(
            f"| {c.claim} | {c.case} | {_fmt(c.predicted)} | {_fmt(c.measured)}{se} | "
            f"{c.verdict_text} | {c.method} | {c.note} |"
        )
    return lines


def _benchmark_lines(benchmarks: list[dict[str, Any]]) -> list[str]:
    """The exact engine against Monte Carlo, one row per network."""
    lines = [
        "",
        "## Benchmark: exact engine vs Monte Carlo for E||delta(T)||^2 (T = 5, k = 0.5)",
        "",
        "| network | engine s | engine rel. gap to 2nd exact route | MC paths for 1% | MC s "
        "| MC rel. s.e. | EM bias at dt=0.01 |",
        "|---|---|---|---|---|---|---|",
    ]
    for b in benchmarks:
        lines.append(
            f"| {b['network']} | {b['engine_seconds']:.3g} | {b['engine_rel_gap']:.2g} | "
            f"{b['mc_paths']} | {b['mc_seconds']:.3g} | {b['mc_rel_se']:.2g} | "
            f"{b['em_bias_rel']:.2g} |"
        )
    return lines
