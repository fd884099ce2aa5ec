"""Cost of the closed-loop certificate's projection against one env step, same run.

For ``ring10`` (a common gain, central env) and ``hetero_ring10`` (per-agent
gains, central env ``action_mode="gain"``), at a batch of ``B`` episodes:

* **env step**: ``GainTuningVectorEnv(B, scenario).step`` with a fixed action
  (one control interval: ``substeps`` Euler-Maruyama steps), per episode;
* **projection, typical**: :meth:`agents.certificate.ClosedLoopCertificate.project`
  of gains near the certified centre (every row inside: one batched
  Cholesky test), per episode;
* **projection, worst case**: gains uniform over the action box (every row
  outside: the test plus the ray bisection), per episode;
* **build**: constructing the certificate (once per layer).

Timings are the best of ``--repeats`` rounds after a warm-up, the env step
and the projections interleaved in each round so that load changes hit both.
Writes ``benchmarks/results/bench_safety.{json,md}`` and prints the table.

Usage::

    python benchmarks/bench_safety.py [--batch 1000] [--repeats 7] [--out benchmarks/results]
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

from agents.certificate import ClosedLoopCertificate  # noqa: E402
from consensus_env.envs.vector import GainTuningVectorEnv  # noqa: E402
from consensus_env.scenario.spec import get_scenario  # noqa: E402


def _time(fn: Any, *args: Any) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def run(batch: int, repeats: int) -> dict[str, Any]:
    """Measure every row; times in microseconds per (episode, step)."""
    rows = []
    for name in ("ring10", "hetero_ring10"):
        sc = get_scenario(name)
        t0 = time.perf_counter()
        cert = ClosedLoopCertificate.for_scenario(sc)
        build = time.perf_counter() - t0
        n_agents = sc.num_agents
        env = GainTuningVectorEnv(batch, sc)
        env.reset(seed=list(range(batch)))
        act = np.zeros(env.action_space.shape, dtype=np.float32)
        rng = np.random.default_rng(0)
        lo, hi = sc.gain_range
        if sc.action_mode == "gain":
            near = np.clip(cert.centre + rng.uniform(-0.01, 0.01, (batch, n_agents)), lo, hi)
            far = rng.uniform(lo, hi, (batch, n_agents))
        else:
            mid = 0.5 * (cert.interval.low + cert.interval.high)
            near = np.full((batch, 1), mid)
            far = rng.uniform(lo, hi, (batch, 1))
        assert cert.contains(near).all()
        steps, typical, worst = [], [], []
        cert.project(far)  # warm-up
        for _ in range(repeats):
            steps.append(_time(env.step, act))
            typical.append(_time(cert.project, near))
            worst.append(_time(cert.project, far))
        env.close()
        us = 1e6 / batch
        rows.append(
            {
                "scenario": name,
                "gains": "per-agent" if sc.action_mode == "gain" else "common",
                "batch": batch,
                "env_step_us": min(steps) * us,
                "project_typical_us": min(typical) * us,
                "project_worst_us": min(worst) * us,
                "outside_worst": float(np.mean(~cert.contains(far))),
                "build_s": build,
                "certified_interval": [cert.interval.low, cert.interval.high],
                "alpha": cert.rate,
            }
        )
    return {
        "rows": rows,
        "load_average": list(os.getloadavg()),
        "machine": platform.platform(),
        "cpu_count": os.cpu_count(),
        "repeats": repeats,
    }


def _markdown(res: dict[str, Any]) -> str:
    lines = [
        "# Safety projection against one env step (µs per episode and step)",
        "",
        f"Load average {res['load_average'][0]:.2f}; best of {res['repeats']} rounds.",
        "",
        "| scenario | gains | batch | env step | projection, inside | projection, worst "
        "(all outside) | ratio worst / env | build (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| {r['scenario']} | {r['gains']} | {r['batch']} | {r['env_step_us']:.2f} | "
            f"{r['project_typical_us']:.2f} | {r['project_worst_us']:.2f} | "
            f"{r['project_worst_us'] / r['env_step_us']:.1f} | {r['build_s']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.repeats < 1:
        ap.error("--batch and --repeats must be >= 1")
    res = run(args.batch, args.repeats)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_safety.json").write_text(json.dumps(res, indent=2) + "\n")
    md = _markdown(res)
    (args.out / "bench_safety.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
