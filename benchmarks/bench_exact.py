"""Exact baselines at scale: optimal constant and per-agent gains at N = 1,000.

Usage::

    python benchmarks/bench_exact.py              # N = 1,000 (about a minute)
    python benchmarks/bench_exact.py --quick      # N = 200, smoke run
    python benchmarks/bench_exact.py --operators  # the dense engine on ring10 (< 1 min)

``--operators`` times the dense :class:`consensus_env.exact.dense.MomentEngine`
on the default scenario (ring of 10, sigma = 0.5): ``stability(k)`` at fresh
gains against one ``np.linalg.eigvals`` of the 81 x 81 ``P`` generator,
interleaved in the same process (median of 7 rounds, with the spread; target
ratio <= 1/3), and ``agents.baselines.exact_optimal_schedule`` of ring10
(median of 5 in one process, each on a fresh engine; target <= 1 s); writes
``benchmarks/results/exact_operators.{json,md}`` and flags a ratio that moved
from the previous file's by more than its spread.

Random 4-regular graph (seed 0), heterogeneous per-channel intensities
``sigma_e ~ U(0.2, 0.8)`` (seed 0, independent coupling), i.i.d. standard
normal initial states; cost ``J = h sum_{t<S} E||delta_t||^2 + E||delta_S||^2``
of the Euler-Maruyama chain with ``h = 0.1`` over ``S = 30`` steps, computed
exactly by :class:`consensus_env.exact.sparse.SparseEMMoments` (sparse
recursion, adjoint gradient).  Rows: one cost, one cost and gradient, the
exact-optimal common gain, the exact-optimal per-agent gains and a 3-segment
open-loop schedule (wall time, evaluations, cost), and the dense engine's
limit for comparison.  Writes
``benchmarks/results/exact_large.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmark this checkout, not another install
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks._interleave import flag_moved, interleaved_ratio, load_average  # noqa: E402
from consensus_env.constants import DENSE_MOMENT_LIMIT  # noqa: E402
from consensus_env.exact.sparse import SparseEMMoments  # noqa: E402
from consensus_env.model.network import make_network  # noqa: E402
from consensus_env.model.noise import ChannelNoise  # noqa: E402

TARGET_S = 60.0


def run(n_agents: int, steps: int, h: float) -> dict[str, Any]:
    net = make_network("random_regular", num_agents=n_agents, degree=4, seed=0)
    sig = np.random.default_rng(0).uniform(0.2, 0.8, net.num_channels)
    big = SparseEMMoments(net, ChannelNoise(sig), h)
    kw = {"terminal_weight": 1.0}
    t0 = time.perf_counter()
    j1, _ = big.cost(1.0, steps, gradient=False, **kw)
    t_cost = time.perf_counter() - t0
    t0 = time.perf_counter()
    big.cost(1.0, steps, **kw)
    t_grad = time.perf_counter() - t0
    const = big.optimal_constant_gain(steps, **kw)
    agents = big.optimal_agent_gains(steps, **kw)  # its own common-gain search first
    total = agents.seconds
    sched = big.optimal_schedule(steps, 3, **kw)
    msd_const, _ = big.moments(const.gain, steps)
    msd_agents, _ = big.moments(agents.gain, steps)
    return {
        "N": n_agents,
        "channels": net.num_channels,
        "sigma_range": [float(sig.min()), float(sig.max())],
        "h": h,
        "steps": steps,
        "cost_at_k1": j1,
        "cost_s": t_cost,
        "cost_and_gradient_s": t_grad,
        "constant": {
            "gain": const.gain,
            "cost": const.value,
            "evaluations": const.evaluations,
            "seconds": const.seconds,
        },
        "per_agent": {
            "cost": agents.value,
            "evaluations": agents.evaluations,
            "seconds": agents.seconds,
            "success": agents.success,
            "gain_min": float(agents.gain.min()),
            "gain_max": float(agents.gain.max()),
            "gain_corr_with_mean_incoming_sigma2": float(
                np.corrcoef(
                    agents.gain,
                    np.bincount(net.receivers, sig**2, n_agents) / np.bincount(net.receivers),
                )[0, 1]
            ),
        },
        "schedule": {
            "segments": 3,
            "gain": [float(v) for v in sched.gain],
            "cost": sched.value,
            "evaluations": sched.evaluations,
            "seconds": sched.seconds,
        },
        "total_s": total,
        "target_s": TARGET_S,
        "msd_final_constant": float(msd_const[-1]),
        "msd_final_agents": float(msd_agents[-1]),
        "dense_engine_limit": (
            f"(N n)^2 <= DENSE_MOMENT_LIMIT = {DENSE_MOMENT_LIMIT}; here {n_agents**2}"
        ),
    }


def render(r: dict[str, Any], machine: dict[str, Any], quick: bool) -> str:
    c, a = r["constant"], r["per_agent"]
    ok = r["total_s"] <= r["target_s"]
    lines = [
        "# Exact baselines at scale",
        "",
        f"Command: `python benchmarks/bench_exact.py{' --quick' if quick else ''}`; "
        f"{machine['platform']}, {machine['cpu_count']} CPUs, Python {machine['python']}, "
        f"numpy {machine['numpy']}; load average at start "
        f"{', '.join(f'{v:.1f}' for v in machine['load_average_1_5_15'])} (1/5/15 min).",
        "",
        f"Random 4-regular graph, N = {r['N']} ({r['channels']} channels), sigma_e ~ "
        f"U(0.2, 0.8) per channel (independent coupling), EM chain h = {r['h']}, "
        f"S = {r['steps']} steps; J = h sum_t E||delta_t||^2 + E||delta_S||^2, exact "
        "(sparse recursion, adjoint gradient). The dense engine stops at "
        f"{r['dense_engine_limit']}.",
        "",
        "| what | seconds | evaluations | exact cost J |",
        "|---|---:|---:|---:|",
        f"| one cost (k = 1) | {r['cost_s']:.2f} | 1 | {r['cost_at_k1']:.4f} |",
        f"| one cost and gradient (k = 1) | {r['cost_and_gradient_s']:.2f} | 1 | |",
        f"| exact-optimal common gain k* = {c['gain']:.4f} | {c['seconds']:.1f} | "
        f"{c['evaluations']} | {c['cost']:.4f} |",
        f"| exact-optimal per-agent gains (common-gain search, then L-BFGS-B from it) | "
        f"{a['seconds']:.1f} | "
        f"{a['evaluations']} | {a['cost']:.4f} |",
        f"| exact-optimal open-loop schedule, {r['schedule']['segments']} segments "
        f"(k = {', '.join(f'{v:.3f}' for v in r['schedule']['gain'])}; includes its own "
        f"common-gain search) | {r['schedule']['seconds']:.1f} | "
        f"{r['schedule']['evaluations']} | {r['schedule']['cost']:.4f} |",
        "",
        f"Per-agent gains span [{a['gain_min']:.3f}, {a['gain_max']:.3f}]; correlation with "
        f"the agent's mean incoming sigma^2: {a['gain_corr_with_mean_incoming_sigma2']:.2f}. "
        f"Improvement over the best common gain: "
        f"{100 * (1 - a['cost'] / c['cost']):.2f}%; E||delta_S||^2 "
        f"{r['msd_final_constant']:.4f} -> {r['msd_final_agents']:.4f}.",
        "",
        f"Per-agent optimisation, common-gain search included: {r['total_s']:.1f} s (target < "
        f"{r['target_s']:.0f} s at N = 1,000): "
        + ("MET" if ok and r["N"] >= 1000 else ("NOT MET" if r["N"] >= 1000 else "quick run")),
        "",
    ]
    return "\n".join(lines)


def run_operators(rounds: int = 7) -> dict[str, Any]:
    """The ``--operators`` section (see the module docstring)."""
    from agents import baselines
    from consensus_env.exact.dense import MomentEngine
    from consensus_env.model.noise import HomogeneousNoise
    from consensus_env.scenario.spec import get_scenario

    net = make_network("ring", num_agents=10)
    eng = MomentEngine(net, HomogeneousNoise(0.5), 1)
    gen = eng.generator(eng.gains(1.0), "dd")
    rng = np.random.default_rng(0)
    k_c = 10.0 / (9 * 0.25)

    def stability() -> None:  # a fresh gain each call: nothing cached per gain
        eng.stability(eng.gains(k_c * rng.uniform(0.05, 1.5)))

    ratio = interleaved_ratio(
        stability, lambda: np.linalg.eigvals(gen), number_a=200, number_b=50, rounds=rounds
    )
    sc = get_scenario("ring10")
    times = []
    for _ in range(5):
        baselines._ENGINES.clear()
        t0 = time.perf_counter()
        pol = baselines.exact_optimal_schedule(sc)
        times.append(time.perf_counter() - t0)
    return {
        "generator_shape": list(gen.shape),
        "stability_vs_eigvals": ratio,
        "stability_target_ratio": 1.0 / 3.0,
        "schedule_s": {
            "median": float(np.median(times)),
            "min": float(np.min(times)),
            "max": float(np.max(times)),
            "runs": times,
        },
        "schedule_target_s": 1.0,
        "schedule_exact_return": float(pol.exact_value),
        "load_average_end": load_average(),
    }


def render_operators(r: dict[str, Any], machine: dict[str, Any], moved: bool) -> str:
    st, sc = r["stability_vs_eigvals"], r["schedule_s"]
    ok_st = st["ratio"] <= r["stability_target_ratio"]
    ok_sc = sc["median"] <= r["schedule_target_s"]
    return "\n".join(
        [
            "# Dense exact engine on ring10",
            "",
            f"Command: `python benchmarks/bench_exact.py --operators`; {machine['platform']}, "
            f"{machine['cpu_count']} CPUs, numpy {machine['numpy']}; load average "
            f"{', '.join(f'{v:.1f}' for v in machine['load_average_1_5_15'])} at start, "
            f"{', '.join(f'{v:.1f}' for v in r['load_average_end'])} at the end.",
            "",
            "| what | value | target | |",
            "|---|---:|---:|---|",
            f"| `stability(k)` / `eigvals` of the {r['generator_shape'][0]}x"
            f"{r['generator_shape'][1]} generator (median of {st['rounds']} interleaved "
            f"rounds; range {st['ratio_min']:.3f}-{st['ratio_max']:.3f}) | {st['ratio']:.3f} "
            f"({st['a_s'] * 1e6:.0f} us / {st['b_s'] * 1e6:.0f} us) | <= 0.333 | "
            + ("MET" if ok_st else "NOT MET")
            + (" (FLAGGED: moved beyond its spread since the last run)" if moved else "")
            + " |",
            f"| exact-optimal schedule of ring10 (median of 5; range {sc['min']:.2f}-"
            f"{sc['max']:.2f} s) | {sc['median']:.2f} s | <= 1 s | "
            + ("MET" if ok_sc else "NOT MET")
            + " |",
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--operators", action="store_true", help="the dense engine on ring10")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args(argv)
    machine = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "load_average_1_5_15": list(os.getloadavg()),
    }
    if args.operators:
        path = args.out / "exact_operators.json"
        old = json.loads(path.read_text())["result"] if path.exists() else None
        r = run_operators()
        moved = flag_moved(r["stability_vs_eigvals"], old["stability_vs_eigvals"] if old else None)
        r["flagged_moved"] = moved
        md = render_operators(r, machine, moved)
        args.out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"machine": machine, "result": r}, indent=2) + "\n")
        (args.out / "exact_operators.md").write_text(md)
        print(md)
        return 0
    r = run(200 if args.quick else 1000, 30, 0.1)
    md = render(r, machine, args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "exact_large_quick" if args.quick else "exact_large"
    (args.out / f"{stem}.json").write_text(
        json.dumps({"machine": machine, "result": r}, indent=2, default=float) + "\n"
    )
    (args.out / f"{stem}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
