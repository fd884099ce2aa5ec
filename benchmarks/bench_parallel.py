"""Agent-steps per second of NoisyConsensus-v0 and of the shared-policy VecEnv.

For N = 10 and N = 100 agents (ring, homogeneous sigma = 0.5, per-agent gains,
10 Euler-Maruyama substeps per control interval, 50-step episodes with
resets included) and P = 1, 16, 256 parallel episodes:

* ``parallel``: P independent ``NoisyConsensusParallelEnv`` objects stepped in
  a Python loop with dict actions (what a user does without batching);
* ``vecenv``: one ``SharedPolicyVecEnv(num_envs=P)`` -- one integrator call
  per step for all P * N agent rows, array actions.

An agent-step is one agent's observation/action/reward transition, so one
env step of P episodes is P * N agent-steps.  Random actions are drawn once
up front; policy inference is not timed.  Usage::

    python benchmarks/bench_parallel.py            # ~1 s per cell
    python benchmarks/bench_parallel.py --quick    # ~0.25 s per cell

Writes ``benchmarks/results/bench_parallel.{json,md}`` and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from consensus_env.envs.parallel import NoisyConsensusParallelEnv
from consensus_env.envs.shared_policy import SharedPolicyVecEnv
from consensus_env.scenario.spec import Scenario, get_scenario

RESULTS = Path(__file__).resolve().parent / "results"


def scenario(n_agents: int) -> Scenario:
    return get_scenario("ring10", graph_params={"num_agents": n_agents}, action_mode="gain")


def bench_parallel(n_agents: int, p: int, budget: float) -> tuple[float, int]:
    sc = scenario(n_agents)
    envs = [NoisyConsensusParallelEnv(sc) for _ in range(p)]
    rng = np.random.default_rng(0)
    for k, e in enumerate(envs):
        e.reset(seed=k)
    acts = [{a: rng.uniform(-1, 1, 1).astype(np.float32) for a in e.possible_agents} for e in envs]

    def one() -> None:
        for e, act in zip(envs, acts, strict=True):
            if not e.agents:
                e.reset()
            e.step(act)

    return timed(one, p * n_agents, budget)


def bench_vecenv(n_agents: int, p: int, budget: float) -> tuple[float, int]:
    venv = SharedPolicyVecEnv(scenario(n_agents), num_envs=p, seed=0)
    venv.reset()
    act = np.random.default_rng(0).uniform(-1, 1, (venv.num_envs, 1)).astype(np.float32)
    return timed(lambda: venv.step(act), p * n_agents, budget)


def timed(
    step: Callable[[], object], agent_steps_per_call: int, budget: float
) -> tuple[float, int]:
    step()
    step()  # warm-up
    calls, t0 = 0, time.perf_counter()
    while True:
        step()
        calls += 1
        el = time.perf_counter() - t0
        if el >= budget and calls >= 3:
            return calls * agent_steps_per_call / el, calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter timing budget per cell")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    budget = 0.25 if args.quick else 1.0
    rows = []
    for n_agents in (10, 100):
        for p in (1, 16, 256):
            for kind, fn in (("parallel", bench_parallel), ("vecenv", bench_vecenv)):
                rate, calls = fn(n_agents, p, budget)
                rows.append(
                    {
                        "N": n_agents,
                        "P": p,
                        "kind": kind,
                        "agent_steps_per_s": rate,
                        "calls": calls,
                    }
                )
                print(
                    f"N={n_agents:4d} P={p:4d} {kind:9s} {rate:14,.0f} agent-steps/s", flush=True
                )
    meta = {
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "quick": args.quick,
        "scenario": "ring N, sigma=0.5, substeps=10, 50-step episodes, per-agent gains",
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_parallel.json").write_text(
        json.dumps({"meta": meta, "rows": rows}, indent=2)
    )
    lines = [
        "# NoisyConsensus-v0 throughput (agent-steps/s)",
        "",
        f"{meta['scenario']}; {meta['cpus']} CPUs, Python {meta['python']}, "
        f"numpy {meta['numpy']}{', --quick' if args.quick else ''}.",
        "",
        "| N | parallel envs P | ParallelEnv loop | SharedPolicyVecEnv | speed-up |",
        "|---:|---:|---:|---:|---:|",
    ]
    for n_agents in (10, 100):
        for p in (1, 16, 256):
            r = {
                x["kind"]: x["agent_steps_per_s"]
                for x in rows
                if x["N"] == n_agents and x["P"] == p
            }
            lines.append(
                f"| {n_agents} | {p} | {r['parallel']:,.0f} | {r['vecenv']:,.0f} | "
                f"{r['vecenv'] / r['parallel']:.1f}x |"
            )
    text = "\n".join(lines) + "\n"
    (args.out / "bench_parallel.md").write_text(text)
    print()
    print(text)


if __name__ == "__main__":
    main()
