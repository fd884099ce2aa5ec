"""Oracles of the tools themselves: the simulator against the exact EM recursion,
the EM recursion against the continuous moments, and the moment engine's
speed and accuracy against Monte Carlo (:func:`benchmark_moment_engine`)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from consensus_env.exact import dense as mom
from consensus_env.model.network import Network
from consensus_env.sim.dynamics import simulate
from consensus_env.verify.cases import Case
from consensus_env.verify.judge import Adder

__all__ = ["benchmark_moment_engine", "check_engine"]


def check_engine(case: Case, gain: float, add: Adder, quick: bool, seed: int) -> list[Any]:
    """Simulator vs the exact EM recursion (same h) and EM vs the continuous moments."""
    net, n = case.network, case.state_dim
    bound = case.noise.bind(net, n)
    x0 = case.x0(seed)
    h, horizon = 0.01, 2.0
    steps = round(horizon / h)
    paths = 2000 if quick else 20000
    sim = simulate(
        net,
        bound,
        gain,
        state_dim=n,
        x0=x0,
        paths=paths,
        horizon=horizon,
        dt=h,
        record_every=steps // 4,
        seed=seed,
    )
    em = mom.em_second_moment(net, bound, gain, state_dim=n, x0=x0, h=h, steps=steps)
    where = f"{case.name}, k={gain:.3g}"
    add(
        "simulator: E||delta(T)||^2 = EM recursion at the same h",
        "simulator oracle",
        where,
        "equal",
        em.msd[-1],
        sim.msd[-1],
        sim.msd_se[-1],
        f"Monte Carlo, {paths} paths",
    )
    drift = ((sim.average - sim.average[:, :1]) ** 2).sum(axis=-1)[:, -1]
    add(
        "simulator: E||avg(T)-avg(0)||^2 = EM recursion at the same h",
        "simulator oracle",
        where,
        "equal",
        em.drift_ms[-1],
        float(drift.mean()),
        float(drift.std(ddof=1) / np.sqrt(paths)),
        f"Monte Carlo, {paths} paths",
    )
    fine = mom.em_second_moment(net, bound, gain, state_dim=n, x0=x0, h=h / 50, steps=50 * steps)
    cont = mom.expected_disagreement(net, bound, [horizon], gain, state_dim=n, x0=x0)[0]
    add(
        "engine: EM recursion (h/50) -> continuous moments (relative gap < 1%)",
        "engine",
        where,
        "equal",
        cont,
        fine.msd[-1],
        0.0,
        "EM recursion h = 2e-4",
        rtol=1e-2,
    )
    return [sim, em]


def benchmark_moment_engine(
    network: Network,
    noise: Any,
    gain: float,
    *,
    horizon: float = 5.0,
    dt: float = 1e-2,
    target_rel: float = 1e-2,
    max_paths: int = 200_000,
    seed: int = 0,
) -> dict[str, float]:
    """Time the exact engine for ``E||delta(T)||^2`` against Monte Carlo to ``target_rel``.

    The engine's value is cross-checked against a second exact route (dense
    ``scipy.linalg.expm`` of the generator when dense, the matrix-free
    operator otherwise); ``engine_rel_gap`` is their relative difference
    (the accuracy claim, ~1e-8 or better).  Monte Carlo uses a pilot of
    2000 paths to size the run for a relative standard error
    ``target_rel`` (capped at ``max_paths``; the EM bias at ``dt`` is
    reported separately via the exact EM recursion).
    """
    n = 1
    x0 = np.random.default_rng(seed).standard_normal((network.num_agents, n))
    eng = mom.MomentEngine(network, noise, n)
    km = eng.gains(gain)
    t = time.perf_counter()
    value = float(eng.msd(km, [horizon], x0)[0])
    t_engine = time.perf_counter() - t
    if eng.dense:
        ref = eng.msd_expm(km, horizon, x0)
        # The independent matrix-free route (structured noise action).
        ref2 = float(eng.msd_matrix_free(km, [horizon], x0)[0])
        if abs(ref2 - value) > abs(ref - value):
            ref = ref2
    else:
        # Three-level Richardson extrapolation of the exact EM recursion (error O(h^3)).
        lv = [eng.em_moments(km, x0, horizon / m, m).msd[-1] for m in (1000, 2000, 4000)]
        r1 = [2 * lv[1] - lv[0], 2 * lv[2] - lv[1]]
        ref = float((4 * r1[1] - r1[0]) / 3)
    pilot = simulate(
        network,
        noise,
        gain,
        x0=x0,
        paths=2000,
        horizon=horizon,
        dt=dt,
        record_every=round(horizon / dt),
        seed=seed,
    )
    rel_sd = float(pilot.disagreement[:, -1].std(ddof=1) / pilot.disagreement[:, -1].mean())
    paths = int(min(max_paths, max(2000, math.ceil((rel_sd / target_rel) ** 2))))
    t = time.perf_counter()
    sim = simulate(
        network,
        noise,
        gain,
        x0=x0,
        paths=paths,
        horizon=horizon,
        dt=dt,
        record_every=round(horizon / dt),
        seed=seed + 1,
        chunk_paths=8192,
    )
    t_mc = time.perf_counter() - t
    em = mom.em_second_moment(network, noise, gain, x0=x0, h=dt, steps=round(horizon / dt))
    return {
        "N": network.num_agents,
        "engine_value": value,
        "engine_seconds": t_engine,
        "engine_rel_gap": abs(value - ref) / abs(ref),
        "mc_value": float(sim.msd[-1]),
        "mc_rel_se": float(sim.msd_se[-1] / sim.msd[-1]),
        "mc_paths": paths,
        "mc_seconds": t_mc,
        "em_bias_rel": float(abs(em.msd[-1] - value) / value),
    }
