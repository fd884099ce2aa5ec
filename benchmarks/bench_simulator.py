"""Benchmark of the batched Euler-Maruyama integrator.

Usage::

    python benchmarks/bench_simulator.py            # full run (a few minutes)
    python benchmarks/bench_simulator.py --quick    # smoke run, < 30 s

Writes ``benchmarks/results/simulator.json`` and ``simulator.md`` (or the
``--out`` directory) and prints the same table.

Cases
-----
1. Ring of N = 10 agents (E = 20 directed channels, independent coupling,
   one Brownian motion per channel), sigma = 0.5, k = k* = N / (2 (N-1) sigma^2),
   4096 paths x 1000 Euler-Maruyama steps of h = 1e-3, advanced with
   ``ConsensusSDE.step`` in control intervals of ``--interval`` substeps.
   Anchors, measured in the same process:

   (a) floor: drawing the same 4096 * 1000 * 20 standard normals with a
       numpy ``Generator`` (``standard_normal(out=...)`` into a preallocated
       buffer of one interval, the strict floor; the allocating
       ``ConsensusSDE.draw_normals`` is recorded too);
   (b) torchsde ``sdeint(method="euler")`` on the same SDE, ``noise_type=
       "general"`` (state dimension N, Brownian dimension E, ``g`` returns the
       dense (batch, N, E) diffusion), batch 4096, 1000 steps, CPU, torch's
       default thread count, default Brownian motion;
   (c) sdeint ``itoEuler`` one path at a time (``G`` returns the dense N x E
       matrix); a few paths are timed and the time is extrapolated linearly to
       4096 paths.

   Each timing is repeated; the ratios use the best (minimum) of the repeats,
   and the median is recorded as well.

2. N = 10,000 agents on a random 4-regular graph (E = 40,000 channels),
   64 paths: throughput (path-steps/s, channel-updates/s) and peak memory of
   one interval (tracemalloc peak of numpy allocations, and the
   ``ru_maxrss`` growth), compared with batch * (N + E).

torchsde and sdeint are optional (``pip install -e .[benchmark]``); a missing
package is recorded as "not installed" and its ratio skipped.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import resource
import statistics
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

if str(Path(__file__).resolve().parents[1]) not in sys.path:  # benchmarks._interleave
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._interleave import flag_moved, interleaved_ratio
from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.sim.dynamics import CHUNK_NORMALS, ConsensusSDE, disagreement

SIGMA = 0.5
TARGETS = {
    "ours_over_floor": ("<=", 1.3),
    "torchsde_over_ours": (">=", 4.0),
    "sdeint_over_ours": (">=", 20.0),
    "torch_speedup": (">=", 2.5),
    "torch_over_torch_floor": ("<=", 1.3),
}
LARGE_TARGETS = {"torch_speedup": (">=", 2.5)}
GPU_PATHS = (65_536, 1_048_576)


# ------------------------------------------------------------------ helpers
def timed_interleaved(fns: dict[str, Any], repeats: int) -> dict[str, dict[str, Any]]:
    """Time several functions round-robin (one run of each per round), so that a
    shared machine's changing load hits them alike; same fields as :func:`timed`."""
    runs: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    out: dict[str, Any] = {}
    for _ in range(repeats):
        for name, fn in fns.items():
            gc.collect()
            c0, t0 = time.process_time(), time.perf_counter()
            out[name] = fn()
            runs[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    return {
        k: {
            "best_s": min(v),
            "median_s": statistics.median(v),
            "runs_s": v,
            "cpu_best_s": min(cpu[k]),
            "result": out[k],
        }
        for k, v in runs.items()
    }


def timed(fn, repeats: int) -> dict[str, Any]:
    """Run ``fn`` ``repeats`` times; wall-clock seconds of each run."""
    times = []
    out = None
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return {
        "best_s": min(times),
        "median_s": statistics.median(times),
        "runs_s": times,
        "result": out,
    }


def strip(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k != "result"}


def _status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def maxrss_bytes() -> int:
    """Peak RSS: VmHWM on Linux (resettable), else ru_maxrss."""
    hwm = _status_kb("VmHWM")
    if hwm is not None:
        return hwm
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r) * (1 if sys.platform == "darwin" else 1024)


def rss_now_bytes() -> int:
    return _status_kb("VmRSS") or 0


def reset_peak_rss() -> None:
    """Reset VmHWM to the current RSS (Linux ``clear_refs`` 5); no-op elsewhere."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def trim_heap() -> None:
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def blas_info() -> dict[str, Any]:
    info: dict[str, Any] = {}
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        info["name"] = blas.get("name")
        info["version"] = blas.get("version")
        info["config"] = blas.get("openblas configuration")
    except Exception as exc:  # pragma: no cover - depends on numpy build
        info["error"] = repr(exc)
    try:
        from threadpoolctl import threadpool_info

        info["threadpools"] = [
            {"api": p.get("internal_api"), "num_threads": p.get("num_threads")}
            for p in threadpool_info()
        ]
    except ImportError:
        info["threadpools"] = "threadpoolctl not installed"
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_CORETYPE"):
        info[var] = os.environ.get(var)
    return info


def machine_info() -> dict[str, Any]:
    import scipy

    info = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else None,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "load_average_1_5_15": list(os.getloadavg()),
        "blas": blas_info(),
    }
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


# ------------------------------------------------------------- torch paths
def torch_info(threads: int | None) -> dict[str, Any]:
    """torch version, thread count used, CUDA availability."""
    try:
        import torch
    except ImportError as exc:
        return {"status": "not installed", "error": str(exc)}
    if threads:
        torch.set_num_threads(threads)
    info = {
        "status": "ok",
        "version": torch.__version__,
        "threads": torch.get_num_threads(),
        "cuda": torch.cuda.is_available(),
    }
    if info["cuda"]:
        info["cuda_device"] = torch.cuda.get_device_name(0)
    return info


def torch_run(
    net,
    k: float,
    x0: np.ndarray,
    steps: int,
    interval: int,
    h: float,
    repeats: int,
    device: str,
    reference: Any = None,
) -> dict[str, Any]:
    """``ConsensusSDE(backend="torch", dtype=float32)`` stepping, and torch's RNG floor.

    The floor draws the same normals the same way (one ``(paths, C)`` block per
    substep from a ``torch.Generator`` into a preallocated buffer).
    """
    import torch

    sde = ConsensusSDE(
        net, HomogeneousNoise(SIGMA), backend="torch", dtype=torch.float32, device=device
    )
    paths, c = x0.shape[0], sde.num_brownian
    xt = torch.as_tensor(x0, dtype=torch.float32, device=device)
    n_int = steps // interval
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)

    def run() -> Any:
        gen = sde.generators(0)[0]
        x = xt
        for _ in range(n_int):
            x = sde.step(x, interval * h, interval, gen, gain=k).state
        sync()
        return x

    buf = torch.empty((paths, c), dtype=torch.float32, device=device)

    def floor() -> None:
        gen = sde.generators(0)[0]
        for _ in range(steps):
            buf.normal_(generator=gen)
        sync()

    run()
    floor()
    # torch against its floor: short runs, so more rounds (round-robin, best kept)
    t_pair = timed_interleaved({"torch": run, "floor": floor}, max(7, 2 * repeats + 1))
    t_run, t_floor = t_pair["torch"], t_pair["floor"]
    t_all = {}
    if reference is not None:  # the numpy run, timed round-robin with the torch runs
        t_all = timed_interleaved({"torch": run, "reference": reference}, repeats)
    x = t_run["result"].double().cpu().numpy()
    dis = (disagreement(x) ** 2).sum(axis=(1, 2))
    out = {"torch": strip(t_run), "torch_floor": strip(t_floor), "device": device}
    out["torch_msd_T"] = float(dis.mean())
    out["torch_msd_T_se"] = float(dis.std(ddof=1) / np.sqrt(dis.size))
    out["torch_path_steps_per_s"] = paths * steps / t_run["best_s"]
    out["torch_over_torch_floor"] = t_run["best_s"] / t_floor["best_s"]
    # the same from process CPU time (single-threaded: time not lost to other jobs)
    out["torch_over_torch_floor_cpu"] = t_run["cpu_best_s"] / t_floor["cpu_best_s"]
    if reference is not None:
        out["reference_interleaved"] = strip(t_all["reference"])
        out["speedup_interleaved"] = t_all["reference"]["best_s"] / t_all["torch"]["best_s"]
    return out


def gpu_case(numpy_path_steps_per_s: float, h: float, repeats: int) -> dict[str, Any]:
    """Ring N = 10 on CUDA at 65,536 and 1,048,576 paths; 'not measured' without a GPU."""
    try:
        import torch
    except ImportError as exc:
        return {"status": "not measured", "reason": f"torch not installed ({exc})"}
    if not torch.cuda.is_available():
        return {
            "status": "not measured",
            "reason": "no CUDA device (torch.cuda.is_available() is False, torch "
            f"{torch.__version__})",
        }
    net = make_network("ring", num_agents=10)
    k = 10 / (2 * 9 * SIGMA**2)
    rows = []
    for paths in GPU_PATHS:
        steps, interval = 200, 100
        x0 = np.random.default_rng(12345).standard_normal((paths, 10, 1))
        r = torch_run(net, k, x0, steps, interval, h, repeats, "cuda")
        r.update(paths=paths, steps=steps)
        r["speedup_vs_cpu_numpy"] = r["torch_path_steps_per_s"] / numpy_path_steps_per_s
        rows.append(r)
    return {"status": "ok", "device": torch.cuda.get_device_name(0), "rows": rows}


# ---------------------------------------------------------------- ring case
def ring_case(
    paths: int,
    steps: int,
    h: float,
    interval: int,
    repeats: int,
    sdeint_paths: int,
    seed: int = 0,
    with_torch: bool = True,
) -> dict[str, Any]:
    n_agents = 10
    net = make_network("ring", num_agents=n_agents)
    noise = HomogeneousNoise(SIGMA)
    sde = ConsensusSDE(net, noise)
    e, c = net.num_channels, sde.num_brownian
    k = n_agents / (2 * (n_agents - 1) * SIGMA**2)
    if steps % interval:
        raise ValueError("steps must be a multiple of interval")
    n_int = steps // interval
    x0 = np.random.default_rng(12345).standard_normal((paths, n_agents, 1))
    res: dict[str, Any] = {
        "network": "ring",
        "N": n_agents,
        "channels": e,
        "brownian": c,
        "paths": paths,
        "steps": steps,
        "h": h,
        "interval_substeps": interval,
        "gain": k,
        "sigma": SIGMA,
        "normals": paths * steps * c,
        "repeats": repeats,
    }

    # (a) floor: the same normals, one interval buffer, no allocation.
    buf = np.empty((interval, paths, c))

    def floor() -> None:
        rng = np.random.default_rng(seed)
        for _ in range(n_int):
            rng.standard_normal(out=buf)

    def floor_alloc() -> None:
        rng = np.random.default_rng(seed)
        for _ in range(n_int):
            sde.draw_normals(rng, paths, interval)

    # ours: draw + integrate, interval by interval (ConsensusSDE.step).
    def ours() -> np.ndarray:
        rng = np.random.default_rng(seed)
        x = x0
        for _ in range(n_int):
            x = sde.step(x, interval * h, interval, rng, gain=k).state
        return x

    # integrate only, on pre-drawn normals of one interval reused (diagnostic).
    z1 = sde.draw_normals(np.random.default_rng(seed), paths, interval)

    def integrate_only() -> None:
        x = x0
        for _ in range(n_int):
            x = sde.integrate(x, interval * h, z1, gain=k).state

    floor()  # warm-up (page faults of buf, code paths)
    t_floor = timed(floor, repeats)
    t_floor_alloc = timed(floor_alloc, repeats)
    ours()
    t_ours = timed(ours, repeats)
    t_int = timed(integrate_only, repeats)
    x_ours = t_ours["result"]
    res["floor"] = strip(t_floor)
    res["floor_draw_normals"] = strip(t_floor_alloc)
    res["ours"] = strip(t_ours)
    res["integrate_only"] = strip(t_int)
    dis = (disagreement(x_ours) ** 2).sum(axis=(1, 2))
    res["ours_msd_T"] = float(dis.mean())
    res["ours_msd_T_se"] = float(dis.std(ddof=1) / np.sqrt(dis.size))
    res["ours_path_steps_per_s"] = paths * steps / t_ours["best_s"]

    # torch back end, float32, CPU
    res["torch_backend"] = (
        torch_run(net, k, x0, steps, interval, h, repeats, "cpu", reference=ours)
        if with_torch
        else None
    )
    # (b) torchsde
    res["torchsde"] = torchsde_anchor(net, k, x0, steps, h, repeats)
    # (c) sdeint per path
    res["sdeint"] = sdeint_anchor(net, k, x0, steps, h, sdeint_paths, paths, repeats)
    # the same anchors interleaved with ours (median of rounds, with the spread)
    res["interleaved"] = interleaved_anchors(
        net, k, x0, steps, h, sdeint_paths, ours, floor, max(5, 2 * repeats + 1)
    )

    ours_best = t_ours["best_s"]
    ratios: dict[str, Any] = {
        "ours_over_floor": ours_best / t_floor["best_s"],
        "ours_over_floor_draw_normals": ours_best / t_floor_alloc["best_s"],
    }
    ratios["torchsde_over_ours"] = (
        res["torchsde"]["best_s"] / ours_best if "best_s" in res["torchsde"] else None
    )
    tb = res["torch_backend"]
    # numpy / torch from the round-robin timing (same load on both)
    ratios["torch_speedup"] = tb["speedup_interleaved"] if tb else None
    ratios["torch_over_torch_floor"] = tb["torch_over_torch_floor"] if tb else None
    ratios["sdeint_over_ours"] = (
        res["sdeint"]["extrapolated_best_s"] / ours_best
        if "extrapolated_best_s" in res["sdeint"]
        else None
    )
    res["ratios"] = ratios
    return res


def dense_operators(net, k: float) -> tuple[np.ndarray, np.ndarray]:
    """``D`` (N x E) with ``rel = x @ D`` and ``M`` (N x E) the diffusion pattern."""
    n, e = net.num_agents, net.num_channels
    ar = np.arange(e)
    d = np.zeros((n, e))
    np.add.at(d, (net.senders, ar), 1.0)
    np.add.at(d, (net.receivers, ar), -1.0)
    m = np.zeros((n, e))
    m[net.receivers, ar] = k * SIGMA * net.weights
    return d, m


def torchsde_anchor(
    net, k: float, x0: np.ndarray, steps: int, h: float, repeats: int
) -> dict[str, Any]:
    try:
        import torch
        import torchsde
    except ImportError as exc:
        return {"status": "not installed", "error": str(exc)}
    d_np, m_np = dense_operators(net, k)
    lap = torch.as_tensor(net.laplacian(sparse=False), dtype=torch.float64)
    d_t = torch.as_tensor(d_np)
    m_t = torch.as_tensor(m_np)

    class RingSDE(torch.nn.Module):
        noise_type = "general"
        sde_type = "ito"

        def f(self, t, y):  # (B, N)
            return -k * (y @ lap)  # L symmetric

        def g(self, t, y):  # (B, N, E): row i, column e = k sigma a_e (y_j - y_i), i = rcv(e)
            rel = y @ d_t  # (B, E)
            return rel.unsqueeze(1) * m_t

    model = RingSDE()
    y0 = torch.as_tensor(x0[:, :, 0].copy())
    ts = torch.tensor([0.0, steps * h], dtype=torch.float64)

    def run() -> Any:
        torch.manual_seed(0)
        with torch.no_grad():
            return torchsde.sdeint(model, y0, ts, method="euler", dt=h)[-1]

    with torch.no_grad():  # warm-up
        torchsde.sdeint(model, y0, ts / 10, method="euler", dt=h)
    t = timed(run, repeats)
    yT = t["result"].numpy()
    dis_t = ((yT - yT.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    out = strip(t)
    out.update(
        {
            "status": "ok",
            "version": torchsde.__version__,
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "msd_T": float(dis_t.mean()),
            "msd_T_se": float(dis_t.std(ddof=1) / np.sqrt(dis_t.size)),
            "note": "default BrownianInterval, dense (batch, N, E) diffusion, no_grad",
        }
    )
    return out


def interleaved_anchors(
    net: Any,
    k: float,
    x0: np.ndarray,
    steps: int,
    h: float,
    n_paths: int,
    ours: Any,
    floor: Any,
    rounds: int,
) -> dict[str, Any]:
    """The floor and sdeint anchor ratios timed interleaved with ours in this process
    (A B A B ..., median of ``rounds`` with the spread; :mod:`benchmarks._interleave`).

    ``sdeint`` runs ``n_paths`` paths per round, scaled by ``paths / n_paths``
    (its cost is linear in the paths: one Python loop per path).
    """
    out: dict[str, Any] = {
        "ours_over_floor": interleaved_ratio(ours, floor, number_a=1, number_b=1, rounds=rounds)
    }
    try:
        import sdeint
    except ImportError as exc:
        out["sdeint_over_ours"] = {"status": f"not installed ({exc})"}
        return out
    d_np, m_np = dense_operators(net, k)
    lap = net.laplacian(sparse=False)
    tspan = np.linspace(0.0, steps * h, steps + 1)

    def f(y: np.ndarray, t: float) -> np.ndarray:
        return -k * (lap @ y)

    def g(y: np.ndarray, t: float) -> np.ndarray:
        return m_np * (y @ d_np)[None, :]

    def run_sdeint() -> None:
        gen = np.random.default_rng(0)
        for p in range(n_paths):
            sdeint.itoEuler(f, g, x0[p, :, 0].copy(), tspan, generator=gen)

    r = interleaved_ratio(run_sdeint, ours, number_a=1, number_b=1, rounds=rounds)
    scale = x0.shape[0] / n_paths  # per-path cost, extrapolated to the batch
    for key in ("ratio", "ratio_min", "ratio_max", "spread"):
        r[key] *= scale
    r["ratio_iqr"] = [v * scale for v in r["ratio_iqr"]]
    r["scale"] = scale
    out["sdeint_over_ours"] = r
    return out


def sdeint_anchor(
    net, k: float, x0: np.ndarray, steps: int, h: float, n_paths: int, paths: int, repeats: int
) -> dict[str, Any]:
    try:
        import sdeint
    except ImportError as exc:
        return {"status": "not installed", "error": str(exc)}
    d_np, m_np = dense_operators(net, k)
    lap = net.laplacian(sparse=False)
    tspan = np.linspace(0.0, steps * h, steps + 1)

    def f(y, t):
        return -k * (lap @ y)

    def g(y, t):
        return m_np * (y @ d_np)[None, :]

    def run() -> np.ndarray:
        gen = np.random.default_rng(0)
        return np.array(
            [
                sdeint.itoEuler(f, g, x0[p, :, 0].copy(), tspan, generator=gen)[-1]
                for p in range(n_paths)
            ]
        )

    sdeint.itoEuler(f, g, x0[0, :, 0].copy(), tspan[:11])  # warm-up
    t = timed(run, repeats)
    out = strip(t)
    scale = paths / n_paths
    out.update(
        {
            "status": "ok",
            "version": getattr(sdeint, "__version__", "unknown"),
            "paths_timed": n_paths,
            "per_path_best_s": t["best_s"] / n_paths,
            "extrapolated_paths": paths,
            "extrapolated_best_s": t["best_s"] * scale,
            "extrapolated_median_s": t["median_s"] * scale,
            "note": f"{n_paths} paths timed one at a time, extrapolated linearly to {paths}",
        }
    )
    return out


# ------------------------------------------------------------- large case
def large_case(
    paths: int,
    intervals: int,
    interval: int,
    h: float,
    repeats: int,
    seed: int = 0,
    with_torch: bool = True,
) -> dict[str, Any]:
    n_agents = 10_000
    t0 = time.perf_counter()
    net = make_network("random_regular", num_agents=n_agents, degree=4, seed=0)
    t_build = time.perf_counter() - t0
    sde = ConsensusSDE(net, HomogeneousNoise(SIGMA))
    e, c = net.num_channels, sde.num_brownian
    lam = net.max_degree
    k = 0.5 / lam  # a moderate gain: the benchmark is about cost, not the optimum
    x0 = np.random.default_rng(1).standard_normal((paths, n_agents, 1))
    steps = intervals * interval

    def run() -> np.ndarray:
        rng = np.random.default_rng(seed)
        x = x0
        for _ in range(intervals):
            x = sde.step(x, interval * h, interval, rng, gain=k).state
        return x

    run()
    t = timed(run, repeats)
    best = t["best_s"]
    res: dict[str, Any] = {
        "network": "random_regular(d=4, seed=0)",
        "N": n_agents,
        "channels": e,
        "brownian": c,
        "paths": paths,
        "steps": steps,
        "interval_substeps": interval,
        "h": h,
        "gain": k,
        "build_network_s": t_build,
        "timing": strip(t),
        "path_steps_per_s": paths * steps / best,
        "channel_updates_per_s": paths * steps * e / best,
        "agent_updates_per_s": paths * steps * n_agents / best,
    }

    if with_torch:
        tr = torch_run(net, k, x0, steps, interval, h, repeats, "cpu", reference=run)
        res["torch_backend"] = tr
        res["torch_speedup"] = tr["speedup_interleaved"]
    # Memory of one interval (draw + integrate), each in a fresh process so
    # that the tracemalloc peak and the ru_maxrss growth are its own.
    mem = [memory_child(paths, sub, h, seed) for sub in sorted({1, interval})]
    res["memory"] = mem
    return res


def memory_probe(paths: int, sub: int, h: float, seed: int) -> dict[str, Any]:
    """One interval of ``sub`` substeps on the N = 10,000 graph; run in a child."""
    n_agents = 10_000
    net = make_network("random_regular", num_agents=n_agents, degree=4, seed=0)
    sde = ConsensusSDE(net, HomogeneousNoise(SIGMA))
    e, c = net.num_channels, sde.num_brownian
    k = 0.5 / net.max_degree
    x0 = np.random.default_rng(1).standard_normal((paths, n_agents, 1))
    rng = np.random.default_rng(seed)
    sde.step(x0[:2], sub * h, sub, rng, gain=k)  # warm code paths on a tiny batch
    gc.collect()
    trim_heap()  # return what building the graph freed, so the step's growth shows
    reset_peak_rss()
    rss0 = max(maxrss_bytes(), rss_now_bytes())
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    out = sde.step(x0, sub * h, sub, rng, gain=k)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = maxrss_bytes()
    del out
    elems = paths * (n_agents + e)
    # step() draws the interval's normals in chunks of CHUNK_NORMALS substep rows;
    # that chunk buffer (allocated inside the traced call) is all it holds of them.
    chunk = max(1, min(sub, CHUNK_NORMALS // (paths * c)))
    normals_bytes = chunk * paths * c * 8
    return {
        "substeps_per_interval": sub,
        "tracemalloc_peak_bytes": peak - base,
        "maxrss_growth_bytes": rss1 - rss0,
        "normals_buffer_bytes": normals_bytes,
        "batch_times_N_plus_E": elems,
        "peak_bytes_per_element": (peak - base) / elems,
        "peak_minus_normals_bytes_per_element": (peak - base - normals_bytes) / elems,
        "maxrss_growth_bytes_per_element": (rss1 - rss0) / elems,
        "state_bytes": paths * n_agents * 8,
    }


def memory_child(paths: int, sub: int, h: float, seed: int) -> dict[str, Any]:
    import subprocess

    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--memory-probe",
        json.dumps([paths, sub, h, seed]),
    ]
    out = subprocess.run(
        cmd,
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------- reporting
def fmt_s(d: dict[str, Any], key: str = "best_s") -> str:
    return f"{d[key]:.3f}" if key in d else "n/a"


def render(results: dict[str, Any]) -> str:
    r, big, m = results["ring"], results["large"], results["machine"]
    rat = r["ratios"]
    lines = []
    lines.append("# Simulator benchmark\n")
    lines.append(f"Command: `{results['command']}`  ")
    mode = "quick" if results["quick"] else "full"
    lines.append(
        f"Mode: {mode}; timings are best and median of "
        f"{r['repeats']} repeats (after a warm-up); wall clock, single process.\n"
    )
    lines.append("## Machine\n")
    b = m["blas"]
    lines.append(
        f"- CPU: {m.get('cpu_model', m['processor'])}, cpu_count={m['cpu_count']}, "
        f"affinity={m['affinity_cpus']}, load average at start (1/5/15 min) "
        f"{', '.join(f'{v:.1f}' for v in m.get('load_average_1_5_15', []))}"
    )
    lines.append(
        f"- Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, "
        f"BLAS {b.get('name')} {b.get('version')}"
    )
    lines.append(
        f"- BLAS threads: {b.get('threadpools')}; OPENBLAS_NUM_THREADS="
        f"{b.get('OPENBLAS_NUM_THREADS')}, OMP_NUM_THREADS={b.get('OMP_NUM_THREADS')}, "
        f"OPENBLAS_CORETYPE={b.get('OPENBLAS_CORETYPE')}"
    )
    ts = r["torchsde"]
    ti = results.get("torch", {})
    if ti.get("status") == "ok":
        lines.append(
            f"- torch back end: torch {ti['version']}, {ti['threads']} intra-op thread(s) "
            f"(--torch-threads), CUDA available: {ti['cuda']}"
        )
    if ts.get("status") == "ok":
        lines.append(
            f"- torch {ts['torch']} ({ts['torch_threads']} threads), "
            f"torchsde {ts['version']}; sdeint {r['sdeint'].get('version', 'n/a')}"
        )
    lines.append("")
    lines.append(
        f"## Ring N={r['N']} ({r['channels']} channels), {r['paths']} paths x "
        f"{r['steps']} steps, h={r['h']:g}, k=k*={r['gain']:.4f}, sigma={r['sigma']}, "
        f"intervals of {r['interval_substeps']} substeps\n"
    )
    lines.append("| run | best s | median s | ratio | target |")
    lines.append("|---|---:|---:|---:|---|")

    def row(name, d, ratio, target, key_b="best_s", key_m="median_s"):
        if key_b not in d:
            lines.append(f"| {name} | {d.get('status', 'n/a')} | | | {target} |")
            return
        rs = f"{ratio:.2f}" if ratio is not None else ""
        lines.append(f"| {name} | {d[key_b]:.3f} | {d[key_m]:.3f} | {rs} | {target} |")

    row("ours: ConsensusSDE.step (draw + integrate)", r["ours"], 1.0, "")
    row(
        "(a) floor: Generator.standard_normal, same normals, preallocated",
        r["floor"],
        rat["ours_over_floor"],
        "ours/floor <= 1.3",
    )
    row(
        "(a') floor with allocation: ConsensusSDE.draw_normals",
        r["floor_draw_normals"],
        rat["ours_over_floor_draw_normals"],
        "(ours / this)",
    )
    row("integrate only (normals pre-drawn)", r["integrate_only"], None, "")
    tb = r.get("torch_backend")
    if tb:
        row(
            "torch back end, float32, CPU (ConsensusSDE.step, torch.Generator)",
            tb["torch"],
            rat["torch_speedup"],
            "ours/torch >= 2.5",
        )
        row(
            "(a'') torch floor: Tensor.normal_, same normals, preallocated",
            tb["torch_floor"],
            rat["torch_over_torch_floor"],
            "torch/floor <= 1.3",
        )
    row(
        "(b) torchsde sdeint euler, general noise",
        ts,
        rat["torchsde_over_ours"],
        "torchsde/ours >= 4",
    )
    sd = r["sdeint"]
    name = (
        f"(c) sdeint itoEuler per path, {sd.get('paths_timed')} paths x "
        f"{r['paths'] // max(1, sd.get('paths_timed', 1))} (extrapolated)"
    )
    row(
        name,
        sd,
        rat["sdeint_over_ours"],
        "sdeint/ours >= 20",
        "extrapolated_best_s",
        "extrapolated_median_s",
    )
    lines.append("")
    inter = r.get("interleaved", {})
    if inter:
        lines.append(
            "Interleaved in this process (A B A B ..., median of the rounds, range in "
            "brackets; a ratio that moved beyond its spread since the last run is flagged):"
        )
        lines.append("")
        for key, label in (
            ("ours_over_floor", "ours / floor"),
            ("sdeint_over_ours", "sdeint / ours (per path, scaled to the batch)"),
        ):
            v = inter.get(key, {})
            if "ratio" not in v:
                lines.append(f"* {label}: {v.get('status', 'n/a')}")
                continue
            flag = (
                " -- FLAGGED: moved beyond its spread"
                if key in r.get("interleaved_flagged", [])
                else ""
            )
            lines.append(
                f"* {label}: {v['ratio']:.3g} ({v['ratio_min']:.3g}-{v['ratio_max']:.3g}, "
                f"{v['rounds']} rounds){flag}"
            )
        lines.append("")
    lines.append(
        "Ratios are computed from the best times; the ratio column of the torch row is "
        "numpy time / torch time, both timed round-robin in the same rounds (numpy best "
        + (f"{tb['reference_interleaved']['best_s']:.3f} s there" if tb else "n/a")
        + "), of the torch floor row torch time / torch floor"
        + (
            f" (timed round-robin in {len(tb['torch']['runs_s'])} rounds; from process CPU "
            f"time instead of wall time: {tb['torch_over_torch_floor_cpu']:.2f})"
            if tb and "torch_over_torch_floor_cpu" in tb
            else ""
        )
        + ". "
    )
    lines.append(
        f"Ours: {r['ours_path_steps_per_s']:.3g} path-steps/s. "
        f"Sanity E||delta(T)||^2 (+- 1 s.e.): ours {r['ours_msd_T']:.4f} +- "
        f"{r['ours_msd_T_se']:.4f}"
        + (f", torchsde {ts['msd_T']:.4f} +- {ts['msd_T_se']:.4f}" if "msd_T" in ts else "")
        + (f", torch back end {tb['torch_msd_T']:.4f} +- {tb['torch_msd_T_se']:.4f}" if tb else "")
        + ".\n"
    )
    verdict = []
    for key, (op, tgt) in TARGETS.items():
        v = rat.get(key)
        if v is None:
            verdict.append(f"- {key}: skipped")
        else:
            ok = v <= tgt if op == "<=" else v >= tgt
            verdict.append(f"- {key} = {v:.2f} (target {op} {tgt}): {'MET' if ok else 'NOT MET'}")
    lines.extend(verdict)
    lines.append("")
    lines.append(
        f"## N={big['N']} random 4-regular ({big['channels']} channels), "
        f"{big['paths']} paths, {big['steps']} steps in intervals of "
        f"{big['interval_substeps']}\n"
    )
    tb = big["timing"]
    lines.append(f"- time: best {tb['best_s']:.3f} s, median {tb['median_s']:.3f} s")
    lines.append(
        f"- throughput: {big['path_steps_per_s']:.4g} path-steps/s, "
        f"{big['channel_updates_per_s']:.4g} channel-updates/s, "
        f"{big['agent_updates_per_s']:.4g} agent-updates/s"
    )
    tbig = big.get("torch_backend")
    if tbig:
        tt = tbig["torch"]
        ok = big["torch_speedup"] >= LARGE_TARGETS["torch_speedup"][1]
        lines.append(
            f"- torch back end, float32, CPU: best {tt['best_s']:.3f} s, median "
            f"{tt['median_s']:.3f} s, {tbig['torch_path_steps_per_s']:.4g} path-steps/s; "
            f"speedup {big['torch_speedup']:.2f}x over numpy float64 (timed round-robin with "
            f"it: numpy best {tbig['reference_interleaved']['best_s']:.3f} s; target >= 2.5): "
            f"{'MET' if ok else 'NOT MET'}; torch/torch floor "
            f"{tbig['torch_over_torch_floor']:.2f}"
        )
    lines.append("")
    lines.append(
        "| substeps/interval | tracemalloc peak MB | maxrss growth MB | normals MB "
        "| tracemalloc bytes per batch(N+E) | same, excluding normals "
        "| maxrss bytes per batch(N+E) |"
    )
    lines.append("|---:|---:|---:|---:|---:|---:|---:|")
    for mm in big["memory"]:
        lines.append(
            f"| {mm['substeps_per_interval']} | {mm['tracemalloc_peak_bytes'] / 1e6:.1f} "
            f"| {mm['maxrss_growth_bytes'] / 1e6:.1f} | "
            f"{mm['normals_buffer_bytes'] / 1e6:.1f} | "
            f"{mm['peak_bytes_per_element']:.1f} | "
            f"{mm['peak_minus_normals_bytes_per_element']:.1f} | "
            f"{mm['maxrss_growth_bytes_per_element']:.1f} |"
        )
    lines.append("")
    lines.append(
        "batch(N+E) = " + f"{big['paths']}*({big['N']}+{big['channels']}) = "
        f"{big['memory'][0]['batch_times_N_plus_E']}; float64 is 8 bytes per element. "
        "maxrss growth is the rise of the peak RSS (VmHWM, reset just before the "
        "interval) over the RSS before it; each row is measured in a fresh process."
    )
    lines.append("")
    lines.extend(render_gpu(results.get("gpu", {"status": "not measured", "reason": "not run"})))
    return "\n".join(lines) + "\n"


def render_gpu(g: dict[str, Any]) -> list[str]:
    """The GPU section: written by the script whether or not a GPU was there."""
    lines = ["## GPU (torch back end, float32, ring N=10)\n"]
    if g.get("status") != "ok":
        lines.append(f"Not measured: {g.get('reason', 'no GPU')}.")
        return lines
    lines.append(f"Device: {g['device']}.\n")
    lines.append("| paths | steps | best s | path-steps/s | torch/floor | speedup vs CPU numpy |")
    lines.append("|---:|---:|---:|---:|---:|---:|")
    for r in g["rows"]:
        lines.append(
            f"| {r['paths']} | {r['steps']} | {r['torch']['best_s']:.3f} | "
            f"{r['torch_path_steps_per_s']:.4g} | {r['torch_over_torch_floor']:.2f} | "
            f"{r['speedup_vs_cpu_numpy']:.1f}x |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="small smoke run (< 30 s)")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    p.add_argument("--interval", type=int, default=100, help="substeps per ring interval")
    p.add_argument("--h", type=float, default=1e-3)
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch intra-op threads for the torch rows (default 1: on a small shared "
        "machine two OpenMP threads thrash; 0 keeps torch's default)",
    )
    p.add_argument("--no-torch", action="store_true", help="skip the torch back-end rows")
    p.add_argument("--memory-probe", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.memory_probe:
        print(json.dumps(memory_probe(*json.loads(args.memory_probe))))
        return 0

    if args.quick:
        ring_kw = dict(paths=1024, steps=200, interval=100, repeats=2, sdeint_paths=2)
        big_kw = dict(paths=64, intervals=2, interval=5, repeats=1)
    else:
        ring_kw = dict(paths=4096, steps=1000, interval=args.interval, repeats=3, sdeint_paths=16)
        big_kw = dict(paths=64, intervals=10, interval=10, repeats=3)

    t_start = time.perf_counter()
    results: dict[str, Any] = {
        "command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
        "quick": args.quick,
        "machine": machine_info(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    with_torch = not args.no_torch
    results["torch"] = torch_info(args.torch_threads) if with_torch else {"status": "skipped"}
    with_torch = with_torch and results["torch"]["status"] == "ok"
    # The large case first, so that its maxrss growth is not hidden under the
    # ring case's buffers.
    results["large"] = large_case(h=1e-3, with_torch=with_torch, **big_kw)
    results["ring"] = ring_case(h=args.h, with_torch=with_torch, **ring_kw)
    results["gpu"] = gpu_case(
        results["ring"]["ours_path_steps_per_s"], args.h, 2 if args.quick else 3
    )
    results["total_s"] = time.perf_counter() - t_start
    stem = "simulator_quick" if args.quick else "simulator"
    old_path = args.out / f"{stem}.json"
    old = json.loads(old_path.read_text()).get("ring", {}) if old_path.exists() else {}
    results["ring"]["interleaved_flagged"] = [
        key
        for key, val in results["ring"]["interleaved"].items()
        if "ratio" in val and flag_moved(val, old.get("interleaved", {}).get(key))
    ]

    md = render(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    (args.out / f"{stem}.md").write_text(md)
    print(md)
    print(f"wrote {args.out / (stem + '.json')} and {stem}.md in {results['total_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
