"""The GPU path, measured against the CPU in the same run.

Rows (ring of 10 agents, sigma = 0.5, k = k*, ``h = 1e-3``):

* simulator: ``ConsensusSDE(backend="torch", dtype=float32)`` on ``--device``
  against ``ConsensusSDE(backend="numpy")`` (float64, CPU), path-steps per
  second at each batch size (``10^4, 10^5, 10^6`` paths; the numpy side is
  timed up to ``--cpu-max-paths`` and its rate at larger batches is taken as
  that of the largest timed one, so ratios there are labelled extrapolated);
* vector env: :class:`~consensus_env.envs.vector.GainTuningVectorEnv` on the
  torch back end (``device``) against numpy, env steps per second;
* TorchRL env: :class:`~consensus_env.envs.torchrl_env.NoisyConsensusTorchRLEnv`
  with the torch integrator against numpy (the env's tensors live on the CPU,
  as TorchRL's wrapper of it declares), env frames per second of ``rollout``;
* MAPPO: :func:`training.learners.mappo.train_mappo` frames per second of a short run
  (the learner runs on the CPU).

Every ratio is ``CPU time / device time`` from the two timed alternately in
this process (median of ``--rounds`` rounds).  ``--tiny`` shrinks every size
so that the script runs on a CPU-only machine in seconds (``--device`` then
defaults to ``cpu``: the "GPU" column is the torch back end on the CPU); the
test suite runs it that way.  Writes ``<out>/gpu.json`` and ``<out>/gpu.md``.

Usage::

    python benchmarks/bench_gpu.py                 # CUDA, 1e4..1e6 paths
    python benchmarks/bench_gpu.py --tiny --out /tmp/gpu   # smoke run, any machine
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmark this checkout, not another install
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks._interleave import load_average  # noqa: E402
from consensus_env import HomogeneousNoise, make_network  # noqa: E402
from consensus_env.sim.dynamics import ConsensusSDE  # noqa: E402

SIGMA = 0.5
H = 1e-3


def _sync(device: str) -> Any:
    import torch

    return torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)


def _alternate(fns: dict[str, Any], rounds: int) -> dict[str, float]:
    """Median seconds of each callable, timed in turn round after round."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()  # warm-up (allocation, kernel compilation, caches)
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def simulator_rows(
    sizes: list[int], steps: int, device: str, rounds: int, cpu_max: int
) -> list[dict[str, Any]]:
    import torch

    net = make_network("ring", num_agents=10)
    k = 10 / (2 * 9 * SIGMA**2)
    gpu = ConsensusSDE(
        net, HomogeneousNoise(SIGMA), backend="torch", dtype=torch.float32, device=device
    )
    cpu = ConsensusSDE(net, HomogeneousNoise(SIGMA))
    sync = _sync(device)
    rows, cpu_rate = [], None
    for paths in sizes:
        x0 = np.random.default_rng(0).standard_normal((paths, 10, 1))
        xt = torch.as_tensor(x0, dtype=torch.float32, device=device)

        def run_gpu(xt: Any = xt) -> None:
            gen = gpu.generators(0)[0]
            gpu.step(xt, steps * H, steps, gen, gain=k)
            sync()

        fns = {"device": run_gpu}
        if paths <= cpu_max:

            def run_cpu(x0: np.ndarray = x0) -> None:
                cpu.step(x0, steps * H, steps, cpu.generators(0)[0], gain=k)

            fns["cpu"] = run_cpu
        t = _alternate(fns, rounds)
        dev_rate = paths * steps / t["device"]
        extrapolated = "cpu" not in t
        if not extrapolated:
            cpu_rate = paths * steps / t["cpu"]
        rows.append(
            {
                "paths": paths,
                "device_path_steps_per_s": dev_rate,
                "cpu_path_steps_per_s": cpu_rate,
                "speedup": None if cpu_rate is None else dev_rate / cpu_rate,
                "cpu_extrapolated": extrapolated,
            }
        )
    return rows


def vector_rows(sizes: list[int], steps: int, device: str, rounds: int) -> list[dict[str, Any]]:
    from consensus_env.envs.vector import GainTuningVectorEnv

    sync = _sync(device)
    rows = []
    for b in sizes:
        envs = {
            "device": GainTuningVectorEnv(b, "ring10", backend="torch", device=device),
            "cpu": GainTuningVectorEnv(b, "ring10", backend="numpy"),
        }
        act = np.zeros((b, 1), np.float32)
        for env in envs.values():
            env.reset(seed=0)

        def runner(env: Any, act: np.ndarray = act) -> Any:
            def run() -> None:
                for _ in range(steps):
                    env.step(act)
                sync()

            return run

        t = _alternate({k: runner(e) for k, e in envs.items()}, rounds)
        rows.append(
            {
                "num_envs": b,
                "device_steps_per_s": b * steps / t["device"],
                "cpu_steps_per_s": b * steps / t["cpu"],
                "speedup": t["cpu"] / t["device"],
            }
        )
        for env in envs.values():
            env.close()
    return rows


def torchrl_rows(sizes: list[int], steps: int, rounds: int) -> list[dict[str, Any]] | str:
    try:
        from consensus_env.envs.torchrl_env import NoisyConsensusTorchRLEnv
    except ImportError as exc:
        return f"not installed ({exc})"
    rows = []
    for b in sizes:
        envs = {
            "device": NoisyConsensusTorchRLEnv("hetero_ring10", b, seed=0, backend="torch"),
            "cpu": NoisyConsensusTorchRLEnv("hetero_ring10", b, seed=0, backend="numpy"),
        }
        t = _alternate({k: (lambda e=e: e.rollout(steps)) for k, e in envs.items()}, rounds)
        rows.append(
            {
                "num_envs": b,
                "device_frames_per_s": b * steps / t["device"],
                "cpu_frames_per_s": b * steps / t["cpu"],
                "speedup": t["cpu"] / t["device"],
            }
        )
    return rows


def mappo_row(frames: int, num_envs: int) -> dict[str, Any] | str:
    try:
        from training.learners.mappo import mappo_config, train_mappo
    except ImportError as exc:
        return f"not installed ({exc})"
    with tempfile.TemporaryDirectory() as tmp:
        cfg = mappo_config(
            total_frames=frames,
            num_envs=num_envs,
            frames_per_batch=num_envs * 10,
            minibatch_size=num_envs * 5,
            num_epochs=1,
            eval_every=0,
            out_dir=Path(tmp) / "mappo",
        )
        t0 = time.perf_counter()
        res = train_mappo(cfg)
        wall = time.perf_counter() - t0
    return {"frames": res.frames, "wall_s": wall, "frames_per_s": res.frames / wall}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tiny", action="store_true", help="tiny sizes: a smoke run on any machine")
    p.add_argument("--device", default=None, help="torch device (default: cuda, or cpu)")
    p.add_argument("--rounds", type=int, default=None)
    p.add_argument("--cpu-max-paths", type=int, default=100_000)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args(argv)
    import torch

    device = args.device or ("cuda" if torch.cuda.is_available() and not args.tiny else "cpu")
    if device == "cpu":
        torch.set_num_threads(1)  # the CPU column is single-threaded numpy; shared cores
    tiny = args.tiny
    rounds = args.rounds or (3 if tiny else 5)
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "device": device,
        "device_name": torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu",
        "tiny": tiny,
        "load_average_start": load_average(),
    }
    sim_sizes = [64, 256] if tiny else [10_000, 100_000, 1_000_000]
    vec_sizes = [8, 32] if tiny else [10_000, 100_000]
    rl_sizes = [4] if tiny else [1_000, 10_000]
    out: dict[str, Any] = {"machine": info}
    out["simulator"] = simulator_rows(
        sim_sizes, 10 if tiny else 100, device, rounds, args.cpu_max_paths
    )
    out["vector_env"] = vector_rows(vec_sizes, 2 if tiny else 10, device, rounds)
    out["torchrl_env"] = torchrl_rows(rl_sizes, 2 if tiny else 10, rounds)
    out["mappo"] = mappo_row(80 if tiny else 20_000, 4 if tiny else 40)
    info["load_average_end"] = load_average()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu.json").write_text(json.dumps(out, indent=2) + "\n")
    md = render(out)
    (args.out / "gpu.md").write_text(md)
    print(md)
    return out


def render(r: dict[str, Any]) -> str:
    m = r["machine"]
    lines = [
        "# GPU path against the CPU",
        "",
        f"Device `{m['device']}` ({m['device_name']}), torch {m['torch']}, {m['platform']}"
        + ("; tiny sizes (smoke run)" if m["tiny"] else "")
        + f"; load average {m['load_average_start']} -> {m['load_average_end']}.",
        "",
        "| simulator paths | device path-steps/s | CPU numpy path-steps/s | device / CPU |",
        "|---:|---:|---:|---:|",
    ]
    for row in r["simulator"]:
        cpu = row["cpu_path_steps_per_s"]
        ratio = "" if row["speedup"] is None else f"{row['speedup']:.2f}"
        lines.append(
            f"| {row['paths']} | {row['device_path_steps_per_s']:.3g} | "
            f"{'' if cpu is None else f'{cpu:.3g}'}"
            + (" (extrapolated)" if row["cpu_extrapolated"] else "")
            + f" | {ratio} |"
        )
    lines += ["", "| vector env envs | device steps/s | CPU numpy steps/s | device / CPU |"]
    lines.append("|---:|---:|---:|---:|")
    for row in r["vector_env"]:
        lines.append(
            f"| {row['num_envs']} | {row['device_steps_per_s']:.3g} | "
            f"{row['cpu_steps_per_s']:.3g} | {row['speedup']:.2f} |"
        )
    lines.append("")
    if isinstance(r["torchrl_env"], str):
        lines.append(f"TorchRL env: {r['torchrl_env']}")
    else:
        lines += ["| TorchRL env envs | torch frames/s | numpy frames/s | torch / numpy |"]
        lines.append("|---:|---:|---:|---:|")
        for row in r["torchrl_env"]:
            lines.append(
                f"| {row['num_envs']} | {row['device_frames_per_s']:.3g} | "
                f"{row['cpu_frames_per_s']:.3g} | {row['speedup']:.2f} |"
            )
    lines.append("")
    mp = r["mappo"]
    lines.append(
        f"MAPPO: {mp}"
        if isinstance(mp, str)
        else f"MAPPO (CPU learner): {mp['frames']} frames in {mp['wall_s']:.1f} s, "
        f"{mp['frames_per_s']:.0f} frames/s."
    )
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
