"""The ``consensus-env`` command line.

Subcommands
-----------
simulate
    Monte Carlo of the closed loop on a scenario (default: ring of 10
    agents, sigma = 0.5, k = k*); prints a summary and writes a PNG plot of
    the disagreement against time plus ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["build_parser", "main"]


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, found {text!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite positive number, found {text!r}")
    return v


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="Monte Carlo of the closed loop; summary + disagreement plot",
        description="Monte Carlo of the noisy consensus SDE on a scenario. The default is "
        "the paper's setting: ring of 10 agents, homogeneous sigma = 0.5, k = k*.",
    )
    p.add_argument("--scenario", default="ring10", help="preset name or YAML/JSON file")
    p.add_argument("--sigma", type=float, default=None, help="override the scenario's sigma")
    p.add_argument(
        "--gain", type=float, default=None, help="constant gain k (default: k* of the scenario)"
    )
    p.add_argument("--paths", type=_positive_int, default=2000)
    p.add_argument("--horizon", type=_positive_float, default=10.0)
    p.add_argument("--dt", type=_positive_float, default=1e-2, help="Euler-Maruyama step")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/simulate"))
    p.set_defaults(func=_cmd_simulate)


def _load_scenario(spec: str, **overrides):
    from consensus_env.scenarios import Scenario, get_scenario

    if Path(spec).suffix.lower() in (".yaml", ".yml", ".json"):
        sc = Scenario.from_file(spec)
        return sc.replace(**overrides) if overrides else sc
    return get_scenario(spec, **overrides)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from consensus_env.theory import k_star_sigma_bar, small_gain_bound
    from rich.console import Console
    from rich.table import Table

    from consensus_env.dynamics import simulate

    console = Console()
    overrides = {} if args.sigma is None else {"sigma": args.sigma}
    sc = _load_scenario(args.scenario, **overrides)
    net = sc.build_network(np.random.default_rng(args.seed))
    noise = sc.build_noise(net)
    bound = noise.bind(net, sc.state_dim)
    n_agents = net.num_agents
    kstar = k_star_sigma_bar(net, bound, sc.state_dim)
    gain = kstar if args.gain is None else args.gain
    t0 = time.perf_counter()
    res = simulate(
        net,
        noise,
        gain,
        state_dim=sc.state_dim,
        paths=args.paths,
        horizon=args.horizon,
        dt=args.dt,
        seed=args.seed,
    )
    wall = time.perf_counter() - t0
    msd = res.msd
    rel = msd / msd[0]
    ok = np.isfinite(rel) & (rel > 0)
    slope = float(np.polyfit(res.times[ok], np.log(rel[ok]), 1)[0]) if ok.sum() > 2 else np.nan
    spec = net.spectrum()
    summary = {
        "scenario": sc.name,
        "graph": net.name,
        "num_agents": n_agents,
        "lambda2": spec.lambda2,
        "lambdaN": spec.lambdaN,
        "sigma_bar": bound.sigma_bar,
        "gain": gain,
        "k_star": kstar,
        "small_gain_bound": small_gain_bound(net, bound, sc.state_dim),
        "paths": args.paths,
        "horizon": args.horizon,
        "dt": args.dt,
        "msd_final_relative": float(rel[-1]),
        "msd_log_slope": slope,
        "drift_ms_final": float(res.drift_ms[-1]),
        "diverged_fraction": float(res.diverged.mean()),
        "wall_seconds": wall,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    _plot_simulation(res, summary, args.out / "disagreement.png")
    table = Table(title=f"simulate: {sc.name} ({net.name})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, val in summary.items():
        table.add_row(key, f"{val:.6g}" if isinstance(val, float) else str(val))
    console.print(table)
    console.print(f"wrote {args.out / 'summary.json'} and {args.out / 'disagreement.png'}")
    return 0


def _plot_simulation(res, summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    t = res.times
    for i in range(min(20, res.paths)):
        ax.semilogy(t, res.disagreement[i], color="0.75", lw=0.6)
    lo = np.maximum(res.msd - 1.96 * res.msd_se, 1e-300)
    ax.fill_between(t, lo, res.msd + 1.96 * res.msd_se, color="C0", alpha=0.3)
    ax.semilogy(t, res.msd, color="C0", lw=2, label="E||delta(t)||^2 (Monte Carlo, 95% CI)")
    ax.set_xlabel("t")
    ax.set_ylabel("||delta(t)||^2")
    ax.set_title(
        f"{summary['graph']}, sigma_bar={summary['sigma_bar']:g}, k={summary['gain']:.3g} "
        f"(k*={summary['k_star']:.3g})",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="consensus-env",
        description="Multi-agent consensus with relative-state-dependent measurement noise.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``consensus-env`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"consensus-env {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
