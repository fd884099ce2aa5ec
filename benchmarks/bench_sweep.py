"""Benchmark of the sweep engines on the same 8 runs: Ray Tune against bare Ray tasks.

The sweep: 8 ``montecarlo`` runs (ring10, ``sigma`` in {0.3, 0.4, 0.5, 0.6} x
gain in {k*, small-gain}, ``--paths`` paths, horizon 10, dt 0.01: about a
second or two of one core each).  Three engines run it, interleaved, best of
``--repeats`` each, on one local Ray instance of ``--num-cpus`` CPUs:

* ``serial``: :func:`training.sweeps.run.run_sweep` with ``executor="serial"``
  (same jobs and result files, in this process) -- the anchor;
* ``ray_tasks``: the engine the sweep had before Ray Tune, reproduced here:
  one ``ray.remote`` task per run (:func:`training.sweeps.jobs.execute_run`,
  ``num_cpus=1``), ``ray.wait`` for each result, the driver writing the run's
  files and ``metrics.json``, the tables at the end;
* ``tune``: :func:`training.sweeps.run.run_sweep` on Ray Tune (a ``Tuner`` with
  one trial per run).

Per-trial overhead: the same engines on near-empty runs (8 paths, 10 steps),
with 2 and with 16 runs, so that the fixed cost of a sweep (Tune: setting up
the experiment, writing its state) and the cost per run separate:
``wall(n) = fixed + ceil(n / P) (c + o)``, ``c`` the in-process compute of
one such run.

Writes ``benchmarks/results/sweep.json`` and ``sweep.md``.

Usage::

    pip install -e ".[ray]"
    python benchmarks/bench_sweep.py            # a few minutes on 2 cores
    python benchmarks/bench_sweep.py --quick    # smaller runs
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

from training.sweeps.jobs import execute_run
from training.sweeps.records import store_run
from training.sweeps.run import aggregate, plot_metrics, run_sweep
from training.sweeps.spec import SweepSpec, parse_sweep

RESULTS = Path(__file__).resolve().parent / "results"
ENGINES = ("serial", "ray_tasks", "tune")
#: Sizes of the near-empty sweeps whose difference gives the cost per run.
TINY = (2, 16)


def _spec(paths: int, horizon: float, dt: float, runs: int, name: str) -> SweepSpec:
    # 8 runs: sigma in {0.3, 0.4, 0.5, 0.6}; more runs take more sigmas.
    sigmas = [round(0.3 + 0.1 * i, 2) for i in range(max(1, runs // 2))]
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
            "grid": {"sigma": sigmas, "gain": ["k_star", "small_gain"]},
        }
    )


def _ray_tasks_sweep(spec: SweepSpec, out: Path) -> dict[str, Any]:
    """The pre-Tune engine: bare Ray tasks, results stored by the driver."""
    import ray

    out.mkdir(parents=True, exist_ok=True)
    task = ray.remote(execute_run)
    futures = {
        task.options(num_cpus=run.num_cpus, num_gpus=run.num_gpus, max_retries=0).remote(
            run.run_id, run.kind, run.params
        ): run
        for run in spec.runs
    }
    waiting, records = list(futures), {}
    while waiting:
        done, waiting = ray.wait(waiting, num_returns=1)
        run = futures[done[0]]
        records[run.run_id] = store_run(out, run, ray.get(done[0]), 1)
        aggregate([records[r.run_id] for r in spec.runs if r.run_id in records], out)
    t0 = time.perf_counter()
    plot_metrics([records[r.run_id] for r in spec.runs], out)
    return {"records": records, "plot_seconds": time.perf_counter() - t0}


def _once(spec: SweepSpec, engine: str) -> dict[str, float]:
    out = Path(tempfile.mkdtemp(prefix="bench-sweep-")) / "out"
    try:
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        if engine == "ray_tasks":
            res = _ray_tasks_sweep(spec, out)
            recs, plots = list(res["records"].values()), res["plot_seconds"]
        else:
            executor = "serial" if engine == "serial" else "ray"
            sweep = run_sweep(spec, out, executor=executor, progress=False)
            recs, plots = list(sweep.records.values()), sweep.plot_seconds
        wall = time.perf_counter() - t0
        if len(recs) != len(spec.runs) or any(r["status"] != "ok" for r in recs):
            raise RuntimeError(f"benchmark runs failed under {engine}")
        return {
            "wall": wall,
            "plot_seconds": plots,
            "job_seconds": sum(r["wall_seconds"] for r in recs),
            "cpu_seconds": sum(r["cpu_seconds"] for r in recs),
            "loadavg_1min": load,
        }
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)


def _best(samples: list[dict[str, float]]) -> dict[str, Any]:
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
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--num-cpus", type=int, default=2)
    p.add_argument("--paths", type=int, default=None, help="default 2000 (quick: 1000)")
    args = p.parse_args()
    import ray

    load_before = os.getloadavg()
    paths = args.paths or (1000 if args.quick else 2000)
    work = _spec(paths, 10.0, 0.01, 8, "bench8")
    tiny = {n: _spec(8, 0.1, 0.01, n, f"bench{n}_tiny") for n in TINY}
    n, cpus = len(work.runs), args.num_cpus

    t0 = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    init_s = time.perf_counter() - t0
    samples: dict[str, list[dict[str, float]]] = {}
    try:
        # Warm-up: start the worker processes once for each engine (cold-start cost).
        cold = {e: _once(tiny[TINY[0]], e)["wall"] for e in ENGINES[1:]}
        for _ in range(args.repeats):  # engines interleaved: they share the background load
            for engine in ENGINES:
                for k in TINY:
                    samples.setdefault(f"tiny{k}_{engine}", []).append(_once(tiny[k], engine))
                samples.setdefault(engine, []).append(_once(work, engine))
    finally:
        ray.shutdown()
    best = {k: _best(v) for k, v in samples.items()}

    per_run: dict[str, dict[str, float]] = {}
    for engine in ENGINES:
        small, large = (best[f"tiny{k}_{engine}"] for k in TINY)
        procs = 1 if engine == "serial" else cpus
        # Compute of one near-empty run, as measured in process (the anchor).
        c = best[f"tiny{TINY[1]}_serial"]["job_seconds_sum_best"] / TINY[1]
        r_small, r_large = (math.ceil(k / procs) for k in TINY)
        wall_small = small["wall_best"] - small["plot_seconds_best"]
        wall_large = large["wall_best"] - large["plot_seconds_best"]
        o = (wall_large - wall_small) / (r_large - r_small) - c
        per_run[engine] = {
            "overhead_seconds_per_run": o,
            "fixed_seconds_per_sweep": wall_small - r_small * (c + o),
            "tiny_walls": [small["wall_best"], large["wall_best"]],
        }
    serial = best["serial"]["wall_best"]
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
        "ray_init_seconds": init_s,
        "cold_tiny8_wall": cold,
        "best": best,
        "per_run": per_run,
        "speedup_vs_serial": {e: serial / best[e]["wall_best"] for e in ENGINES},
        "compute_seconds_per_run": best["serial"]["job_seconds_sum_best"] / n,
        "cpu_share_per_job": {
            e: best[e]["cpu_seconds_sum_best"] / best[e]["job_seconds_sum_best"] for e in ENGINES
        },
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "sweep_quick" if args.quick else "sweep"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2))
    (RESULTS / f"{stem}.md").write_text(_markdown(result))
    print(_markdown(result))
    return 0


def _walls(per_run: dict[str, dict[str, Any]]) -> str:
    return "; ".join(
        f"{e} " + " / ".join(f"{w:.2f}" for w in per_run[e]["tiny_walls"]) + " s" for e in ENGINES
    )


def _markdown(r: dict[str, Any]) -> str:
    s, b, pr, sp = r["sweep"], r["best"], r["per_run"], r["speedup_vs_serial"]
    share = r["cpu_share_per_job"]
    label = {
        "serial": "serial, in process (anchor)",
        "ray_tasks": "bare Ray tasks (the engine before Ray Tune)",
        "tune": "Ray Tune (`Tuner`, one trial per run)",
    }
    rows = "\n".join(
        f"| {label[e]} | {b[e]['wall_best']:.2f} | {sp[e]:.2f}x | "
        f"{pr[e]['overhead_seconds_per_run']:.3f} | {pr[e]['fixed_seconds_per_sweep']:.2f} | "
        f"{share[e]:.2f} |"
        for e in ENGINES
    )
    cold = r["cold_tiny8_wall"]
    return f"""# Sweep engines: Ray Tune against bare Ray tasks ({s["ray_cpus"]} CPUs)

{s["runs"]} `montecarlo` runs (ring10, sigma in {{0.3, 0.4, 0.5, 0.6}} x gain in
{{k*, small-gain}}, {s["paths"]} paths, horizon {s["horizon"]}, dt {s["dt"]}; one run computes
for {r["compute_seconds_per_run"]:.2f} s in process), written by `benchmarks/bench_sweep.py`.
Machine: {r["machine"]["cpus_visible"]} CPUs visible, Python {r["machine"]["python"]},
Ray {r["machine"]["ray"]}. Engines interleaved, best of {len(b["serial"]["samples"])} each, on
one local Ray instance (`ray.init`: {r["ray_init_seconds"]:.1f} s, not counted). Load
average (1 min) {r["machine"]["loadavg_before"][0]:.2f} before,
{r["machine"]["loadavg_after"][0]:.2f} after: other processes shared the 2 cores.

| engine | wall (s) | vs serial | overhead per run (s) | fixed per sweep (s) | CPU share |
|---|---:|---:|---:|---:|---:|
{rows}

Overheads come from near-empty runs (8 paths, 10 steps), {TINY[0]} and {TINY[1]} of
them (best walls: {_walls(pr)}):
`wall(n) = fixed + ceil(n / P) (c + o)` with `c` the in-process compute of one
such run, solved for the per-run overhead `o` (per round of `P` parallel
runs) and the fixed cost; the serial engine's `o` is the driver's work per
result (write the files and `metrics.json`), Ray's and Tune's add
scheduling, transfer and the slower compute of a contended worker, and
Tune's fixed cost is its experiment (placement groups, trial bookkeeping,
experiment state and per-trial logs on disk, the controller loop). A
negative value is noise of the loaded machine. The first sweep of each
engine on a fresh instance (worker processes start and import numpy, scipy,
torch and this package) took {cold["ray_tasks"]:.1f} s (tasks) and
{cold["tune"]:.1f} s (Tune) for {TINY[0]} near-empty runs.
CPU share per job: CPU seconds a job got per second of its wall time (1.00 = a
whole core to itself).

Runs this short (about a second each) are the worst case for Tune's fixed
cost; a `train_eval` run (tens of seconds to minutes) makes it negligible,
and what Tune adds -- `Tuner.restore`, `FailureConfig`, search algorithms,
cluster-aware placement -- is what the sweep now relies on.
"""


if __name__ == "__main__":
    raise SystemExit(main())
