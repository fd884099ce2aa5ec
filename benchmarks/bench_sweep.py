"""Benchmark of the sweep runner: an 8-run sweep serially in-process against Ray.

The sweep: 8 ``montecarlo`` runs (ring10, ``sigma`` in {0.3, 0.4, 0.5, 0.6} x
gain in {k*, small-gain}, 8000 paths, horizon 10, dt 0.01: a few seconds of
one core each).  Measured, best of ``--repeats`` each:

* ``serial``: :func:`training.sweep.run_sweep` with ``executor="serial"``
  (same jobs, same result files, in this process);
* ``ray``: the same with Ray tasks (``num_cpus=1`` each) on a local instance
  with ``--num-cpus`` CPUs (default 2); ``ray.init`` is timed separately;
* per-task overhead: an 8-run sweep of near-empty Monte Carlo runs (8 paths,
  10 steps) on the same Ray instance, whose wall time is almost all
  scheduling, worker start-up/import, result transfer and driver-side file
  and table writes; and the driver-side cost per result (the same tiny sweep
  run serially).

From these it writes ``benchmarks/results/sweep.json`` and ``sweep.md`` with
the serial/Ray ratio and an Amdahl-style estimate for a cluster.

Usage::

    pip install -e ".[ray]"
    python benchmarks/bench_sweep.py            # about 3 minutes on 2 cores
    python benchmarks/bench_sweep.py --quick    # smaller runs, about 1 minute
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from training.sweep import run_sweep
from training.sweep_spec import parse_sweep

RESULTS = Path(__file__).resolve().parent / "results"


def _spec(paths: int, horizon: float, dt: float, name: str) -> Any:
    return parse_sweep(
        {
            "name": name,
            "defaults": {
                "kind": "montecarlo",
                "scenario": "ring10",
                "paths": paths,
                "horizon": horizon,
                "dt": dt,
                "num_cpus": 1,
            },
            "grid": {"sigma": [0.3, 0.4, 0.5, 0.6], "gain": ["k_star", "small_gain"]},
        }
    )


def _once(spec: Any, executor: str) -> dict[str, float]:
    out = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    try:
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = run_sweep(spec, out, executor=executor, progress=False)
        wall = time.perf_counter() - t0
        if res.failed:
            raise RuntimeError(f"benchmark runs failed: {res.failed}")
        recs = res.records.values()
        return {
            "wall": wall,
            "plot_seconds": res.plot_seconds,
            "job_seconds": sum(r["wall_seconds"] for r in recs),
            "cpu_seconds": sum(r["cpu_seconds"] for r in recs),
            "loadavg_1min": load,
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _summarise(samples: list[dict[str, float]]) -> dict[str, Any]:
    best = min(samples, key=lambda x: x["wall"])
    return {
        "wall_best": best["wall"],
        "wall_median": statistics.median(x["wall"] for x in samples),
        "plot_seconds_best": best["plot_seconds"],
        "job_seconds_sum_best": best["job_seconds"],
        "cpu_seconds_sum_best": best["cpu_seconds"],
        "samples": samples,
    }


def main() -> int:
    """Run the benchmark and write the results files."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--num-cpus", type=int, default=2)
    args = p.parse_args()
    import ray

    load_before = os.getloadavg()
    paths = 1000 if args.quick else 4000
    work = _spec(paths, 10.0, 0.01, "bench8")
    tiny = _spec(8, 0.1, 0.01, "bench8_tiny")
    n = len(work.runs)

    t0 = time.perf_counter()
    ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    init_s = time.perf_counter() - t0
    samples: dict[str, list[dict[str, float]]] = {
        "serial": [],
        "ray": [],
        "tiny_serial": [],
        "tiny_ray": [],
    }
    try:
        # The first sweep on a fresh instance also pays for starting worker processes.
        cold_tiny = _summarise([_once(tiny, "ray")])
        # Serial and Ray repeats interleaved, so that both see the same background load.
        for _ in range(args.repeats):
            samples["tiny_serial"].append(_once(tiny, "serial"))
            samples["tiny_ray"].append(_once(tiny, "ray"))
            samples["serial"].append(_once(work, "serial"))
            samples["ray"].append(_once(work, "ray"))
    finally:
        ray.shutdown()
    serial, on_ray = _summarise(samples["serial"]), _summarise(samples["ray"])
    serial_tiny, warm_tiny = _summarise(samples["tiny_serial"]), _summarise(samples["tiny_ray"])

    cpus = args.num_cpus
    t_task = serial["job_seconds_sum_best"] / n  # one run's compute, serial in-process
    tiny_compute = serial_tiny["job_seconds_sum_best"] / n
    plots = serial["plot_seconds_best"]  # drawn once, at the end of a sweep
    # Driver per result: write the run's files and metrics.json, rewrite the table
    # (near-empty runs done serially, minus their compute and the final plots).
    driver_per_run = max(
        (serial_tiny["wall_best"] - serial_tiny["plot_seconds_best"]) / n - tiny_compute, 0.0
    )
    # Near-empty runs on warm Ray: wall ~ plots + ceil(n/P)*(c + o) + n*d; solve for o.
    overhead_per_task = max(
        (warm_tiny["wall_best"] - warm_tiny["plot_seconds_best"] - n * driver_per_run)
        / math.ceil(n / cpus)
        - tiny_compute,
        0.0,
    )
    ratio = serial["wall_best"] / on_ray["wall_best"]
    ratio_with_init = serial["wall_best"] / (on_ray["wall_best"] + init_s)
    # Contention: CPU time the jobs got per second of their wall time (1 = a whole core).
    share_serial = serial["cpu_seconds_sum_best"] / serial["job_seconds_sum_best"]
    share_ray = on_ray["cpu_seconds_sum_best"] / on_ray["job_seconds_sum_best"]
    ideal = min(cpus, n)

    # Throughput model of the same sweep on P CPUs (tasks independent; the driver
    # stores results while the workers compute, so it only limits throughput):
    #   T(P) = init + plots + max(ceil(n/P) * (t + o), n * d + t + o)
    def model(procs: int, runs: int) -> float:
        per = t_task + overhead_per_task
        return init_s + plots + max(math.ceil(runs / procs) * per, runs * driver_per_run + per)

    def serial_model(runs: int) -> float:
        return plots + runs * (t_task + driver_per_run)

    estimates = [
        {
            "runs": runs,
            "cpus": procs,
            "predicted_seconds": model(procs, runs),
            "speedup_vs_serial": serial_model(runs) / model(procs, runs),
        }
        for runs in (8, 64, 512)
        for procs in (2, 8, 64, 512)
        if procs <= runs
    ]
    predicted_2 = model(cpus, n) - init_s
    result = {
        "machine": {
            "cpus_visible": os.cpu_count(),
            "python": platform.python_version(),
            "ray": ray.__version__,
            "platform": platform.platform(),
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
        },
        "sweep": {"runs": n, "paths": paths, "horizon": 10.0, "dt": 0.01, "ray_cpus": cpus},
        "serial": serial,
        "ray": on_ray,
        "ray_init_seconds": init_s,
        "tiny_serial": serial_tiny,
        "tiny_ray_cold": cold_tiny,
        "tiny_ray_warm": warm_tiny,
        "per_run_compute_seconds": t_task,
        "driver_seconds_per_run": driver_per_run,
        "plot_seconds": plots,
        "idle_machine_ratio_estimate": ratio * share_serial / share_ray,
        "ray_overhead_seconds_per_task": overhead_per_task,
        "ratio_serial_over_ray": ratio,
        "ratio_serial_over_ray_incl_init": ratio_with_init,
        "cpu_share_per_job_serial": share_serial,
        "cpu_share_per_job_ray": share_ray,
        "ideal_ratio": ideal,
        "model_prediction_ray_seconds": predicted_2,
        "cluster_estimates": estimates,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "sweep_quick" if args.quick else "sweep"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2))
    (RESULTS / f"{stem}.md").write_text(_markdown(result))
    print(_markdown(result))
    return 0


def _markdown(r: dict[str, Any]) -> str:
    s = r["sweep"]
    n = s["runs"]
    rows = "\n".join(
        f"| {e['runs']} | {e['cpus']} | {e['predicted_seconds']:.1f} | "
        f"{e['speedup_vs_serial']:.1f}x |"
        for e in r["cluster_estimates"]
    )
    fixed = r["ray_init_seconds"] + r["plot_seconds"]
    per = r["per_run_compute_seconds"] + r["ray_overhead_seconds_per_task"]
    serial_part = fixed / (fixed + n * per)
    driver_cap = per / r["driver_seconds_per_run"] if r["driver_seconds_per_run"] else math.inf
    return f"""# Sweep: serial in-process vs Ray ({s["ray_cpus"]} CPUs)

{n} `montecarlo` runs (ring10, sigma in {{0.3, 0.4, 0.5, 0.6}} x gain in
{{k*, small-gain}}, {s["paths"]} paths, horizon {s["horizon"]}, dt {s["dt"]}), written by
`benchmarks/bench_sweep.py`. Machine: {r["machine"]["cpus_visible"]} CPUs visible,
Python {r["machine"]["python"]}, Ray {r["machine"]["ray"]}. Serial and Ray sweeps
interleaved, best of {len(r["serial"]["samples"])} each. Load average (1 min)
{r["machine"]["loadavg_before"][0]:.2f} before, {r["machine"]["loadavg_after"][0]:.2f} after:
other processes on this shared machine competed for the same 2 cores. CPU time a
job got per second of wall time: {r["cpu_share_per_job_serial"]:.2f} serial,
{r["cpu_share_per_job_ray"]:.2f} on Ray (1.00 = a whole core to itself).

| | wall (s) |
|---|---:|
| serial, in process (`executor="serial"`) | {r["serial"]["wall_best"]:.2f} |
| Ray, {s["ray_cpus"]} CPUs, instance already up | {r["ray"]["wall_best"]:.2f} |
| `ray.init` (local, no dashboard) | {r["ray_init_seconds"]:.2f} |
| **ratio serial / Ray** | **{r["ratio_serial_over_ray"]:.2f}x** (ideal {r["ideal_ratio"]}x) |
| ratio including `ray.init` | {r["ratio_serial_over_ray_incl_init"]:.2f}x |
| ratio x CPU shares (rough idle-machine estimate) | {r["idle_machine_ratio_estimate"]:.2f}x |

Per-run quantities:

* compute of one run (job time in process): {r["per_run_compute_seconds"]:.2f} s;
* Ray overhead per task (near-empty runs on a warm instance, less their compute
  and the driver's work: scheduling, argument and result transfer):
  {r["ray_overhead_seconds_per_task"]:.3f} s; the first sweep on a cold instance took
  {r["tiny_ray_cold"]["wall_best"]:.2f} s for {n} near-empty runs (worker processes
  start and import numpy, scipy, matplotlib and consensus_env once each);
* driver per result (write the run's files and `metrics.json`, rewrite
  `results.csv`/`results.md`): {r["driver_seconds_per_run"]:.3f} s;
* plots at the end (one PNG per metric): {r["plot_seconds"]:.2f} s.

## Scaling estimate for a cluster

Runs are independent tasks. What does not parallelise is `ray.init` (or joining
a cluster) and the plots at the end; the driver stores each result while the
workers go on computing, so it only caps the throughput at one result per
``d``. With ``n`` runs of compute ``t``, per-task overhead ``o`` and driver cost
``d`` on ``P`` CPUs:

    T(P) ≈ init + plots + max(ceil(n / P)·(t + o), n·d + t + o)

It predicts {r["model_prediction_ray_seconds"]:.2f} s for this sweep on {s["ray_cpus"]} CPUs
without `ray.init` (measured {r["ray"]["wall_best"]:.2f} s; the difference is the
contention above). The fixed part is {100 * serial_part:.0f}% of T(1)
of this 8-run sweep (Amdahl bound {1 / serial_part:.0f}x); the driver stops keeping
up beyond about (t + o)/d = {driver_cap:.0f} CPUs busy with runs this short.
Longer runs (`train_eval`: tens of seconds to minutes) push both limits up in
proportion. Predicted (same per-run costs; a cluster adds the network transfer
of each run's files, KB to a few MB here):

| runs | CPUs | predicted wall (s) | speed-up vs serial |
|---:|---:|---:|---:|
{rows}

Caveats: `results.csv`/`results.md` are rewritten after every result, O(n) per
result (O(n²) in all; negligible below a few thousand runs); cluster nodes
need this package installed (or a Ray runtime environment that provides it).
"""


if __name__ == "__main__":
    raise SystemExit(main())
