"""Throughput of GainTuning-v0 against named anchors.

* single-env ``step`` time of ``consensus_env/GainTuning-v0`` against
  ``CartPole-v1`` (both through ``gym.make`` with its default wrappers, same run);
* native vector env throughput at 1, 64, 256 and 1024 envs against
  ``gymnasium.vector.SyncVectorEnv`` of the single env;
* SB3 PPO training steps/s through :class:`ConsensusVecEnv` against
  ``make_vec_env`` (``DummyVecEnv``) of the single env.

* the single step and the native vector env at 1,024 envs on each integrator
  back end (``numpy``; ``numba``, the compiled kernels, with the env's fused
  one-episode reset/step; ``torch``, float64 on the CPU), and the numba back
  end's import, first-reset (compile) and first-step time in fresh processes,
  with an empty compile cache (compiling) and a warm one.

Targets: native vector >= 20x SyncVectorEnv at 256 envs; single step <= 5x
CartPole's; native vector at 1,024 envs on torch >= 2x numpy.  Writes
``benchmarks/results/bench_gym.{json,md}`` and prints the ratios.  ``--quick``
shortens every measurement (a smoke run, noisier).

* ``--anchors`` (also part of the full run): the default ``gym.make`` step
  (no ``backend``: the fused numba step where it serves) against
  ``CartPole-v1``, and ``NoisyConsensus`` ``ParallelEnv.step`` with 10 agents
  against ``CartPole-v1`` and against PettingZoo MPE's ``simple_spread_v3``
  ``parallel_env`` step with ``N = 10`` (package ``mpe2``; "not installed"
  when absent), each ratio timed interleaved in this process (A B A B ...,
  median of 7 rounds with the spread, :mod:`benchmarks._interleave`), and the
  default env's cold start (import, make, first reset and step in a fresh
  process, with an empty and a warm numba cache).  Targets: default step
  <= 3x CartPole, ParallelEnv step <= 10x CartPole, cold start <= 2 s.
  Writes ``benchmarks/results/bench_gym_anchors.{json,md}``; a ratio that
  moved from the previous file's by more than its spread is flagged.

Usage::

    python benchmarks/bench_gym.py [--quick] [--anchors] [--out benchmarks/results]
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

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import consensus_env  # noqa: E402
from benchmarks._interleave import flag_moved, interleaved_ratio, load_average  # noqa: E402
from consensus_env.envs.registration import GAIN_TUNING_ID as ENV_ID  # noqa: E402
from consensus_env.envs.vector import GainTuningVectorEnv  # noqa: E402

SCENARIO = "ring10"


def _best_of(fn: Any, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls (the least disturbed on a shared machine)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def single_step_us(env_id: str, steps: int, repeats: int, **kwargs: Any) -> float:
    """Mean microseconds per ``step`` (resets excluded from the count, included in time)."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    action = env.action_space.sample() if env_id != ENV_ID else np.zeros(1, np.float32)
    if env_id == "CartPole-v1":
        action = 1

    def run() -> None:
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()

    run()  # warm-up
    return _best_of(run, repeats) / steps * 1e6


_FIRST_STEP = """
import time
t0 = time.perf_counter()
import gymnasium as gym, numpy as np
import consensus_env
t1 = time.perf_counter()
env = gym.make("consensus_env/GainTuning-v0", scenario="ring10", backend="numba")
t2 = time.perf_counter()
env.reset(seed=0)
t3 = time.perf_counter()
env.step(np.zeros(1, np.float32))
t4 = time.perf_counter()
env.step(np.zeros(1, np.float32))
t5 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
"""


def numba_first_step() -> dict[str, Any]:
    """Import, make + reset, and first step (s) of the numba back end in fresh processes."""
    import subprocess
    import tempfile

    try:
        import numba  # noqa: F401
    except ImportError as exc:
        return {"status": "not installed", "error": str(exc)}
    out: dict[str, Any] = {"status": "ok"}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
        for label in ("cold_cache", "warm_cache"):
            res = subprocess.run(
                [sys.executable, "-c", _FIRST_STEP], env=env, capture_output=True, text=True
            )
            if res.returncode:
                return {"status": "error", "error": res.stderr[-2000:]}
            imp, make, reset, first, second = (float(v) for v in res.stdout.split()[-5:])
            out[label] = {
                "import_s": imp,
                "make_s": make,
                "reset_s": reset,  # the first call of the kernels: compiles or loads them
                "make_and_reset_s": make + reset,
                "first_step_s": first,
                "second_step_s": second,
            }
    return out


_COLD_START = """
import time
t0 = time.perf_counter()
import gymnasium as gym, numpy as np
import consensus_env
t1 = time.perf_counter()
env = gym.make("consensus_env/GainTuning-v0")
t2 = time.perf_counter()
env.reset(seed=0)
env.step(np.zeros(1, np.float32))
t3 = time.perf_counter()
print(env.unwrapped.backend, t1 - t0, t2 - t1, t3 - t2, t3 - t0)
"""


def cold_start() -> dict[str, Any]:
    """The default env's import, make, first reset + step (s) in fresh processes,
    with an empty numba cache (the first process after an install) and a warm one."""
    import subprocess
    import tempfile

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
        for label in ("cold_cache", "warm_cache"):
            res = subprocess.run(
                [sys.executable, "-c", _COLD_START], env=env, capture_output=True, text=True
            )
            if res.returncode:
                return {"status": "error", "error": res.stderr[-2000:]}
            backend, *vals = res.stdout.split()[-5:]
            imp, make, first, total = (float(v) for v in vals)
            out[label] = {
                "backend": backend,
                "import_s": imp,
                "make_s": make,
                "first_reset_and_step_s": first,
                "total_s": total,
            }
    out["status"] = "ok"
    return out


class _ParallelStepper:
    """Steps a PettingZoo parallel env with fixed actions, resetting at the episode end."""

    def __init__(self, env: Any, actions: dict[str, Any]) -> None:
        self.env, self.actions = env, actions
        env.reset(seed=0)

    def __call__(self) -> None:
        env = self.env
        if not env.agents:
            env.reset()
        env.step({a: self.actions[a] for a in env.agents})


def _mpe_simple_spread(n_agents: int) -> tuple[Any, str] | None:
    """MPE's simple_spread ``parallel_env`` with ``N`` agents and its name: PettingZoo's
    own ``simple_spread_v3`` (PettingZoo < 1.25), else the ``mpe2`` package's
    successor (``simple_spread_v4``, the same task); ``None`` when neither is installed."""
    try:
        from pettingzoo.mpe import simple_spread_v3

        return simple_spread_v3.parallel_env(N=n_agents, continuous_actions=True), "v3"
    except ImportError:
        pass
    try:
        from mpe2 import simple_spread_v4
    except ImportError:
        return None
    return simple_spread_v4.parallel_env(N=n_agents, continuous_actions=True), "v4 (mpe2)"


def anchors(quick: bool, previous: dict[str, Any] | None) -> dict[str, Any]:
    """The ``--anchors`` measurements (see the module docstring)."""
    from consensus_env.envs.parallel import NoisyConsensusParallelEnv

    rounds = 5 if quick else 7
    n = 200 if quick else 1000
    cart = gym.make("CartPole-v1")
    cart.reset(seed=0)

    def cart_step() -> None:
        _, _, term, trunc, _ = cart.step(1)
        if term or trunc:
            cart.reset()

    ours = gym.make(ENV_ID, scenario=SCENARIO)
    ours.reset(seed=0)
    zero = np.zeros(1, np.float32)

    def ours_step() -> None:
        _, _, term, trunc, _ = ours.step(zero)
        if term or trunc:
            ours.reset()

    par = NoisyConsensusParallelEnv(SCENARIO)
    par_step = _ParallelStepper(
        par, {a: np.zeros(par.action_space(a).shape, np.float32) for a in par.possible_agents}
    )
    out: dict[str, Any] = {
        "default_backend": ours.unwrapped.backend,
        "default_backend_reason": ours.unwrapped.backend_reason,
        "num_agents": len(par.possible_agents),
    }
    out["default_step_vs_cartpole"] = interleaved_ratio(
        ours_step, cart_step, number_a=n, number_b=n, rounds=rounds
    )
    out["parallel_step_vs_cartpole"] = interleaved_ratio(
        par_step, cart_step, number_a=n // 4, number_b=n, rounds=rounds
    )
    made = _mpe_simple_spread(len(par.possible_agents))
    out["mpe_version"] = None if made is None else made[1]
    if made is None:
        out["parallel_step_vs_mpe_simple_spread"] = {"status": "not installed (pip install mpe2)"}
    else:
        mpe = made[0]
        mpe_step = _ParallelStepper(
            mpe,
            {a: np.zeros(mpe.action_space(a).shape, np.float32) for a in mpe.possible_agents},
        )
        out["parallel_step_vs_mpe_simple_spread"] = interleaved_ratio(
            par_step, mpe_step, number_a=n // 4, number_b=n // 4, rounds=rounds
        )
    out["targets"] = {"default_step_vs_cartpole": 3.0, "parallel_step_vs_cartpole": 10.0}
    out["cold_start"] = cold_start()
    out["cold_start_target_s"] = 2.0
    old = previous or {}
    out["flagged_moved"] = [
        key
        for key in (
            "default_step_vs_cartpole",
            "parallel_step_vs_cartpole",
            "parallel_step_vs_mpe_simple_spread",
        )
        if "ratio" in out[key] and flag_moved(out[key], old.get(key))
    ]
    out["load_average_end"] = load_average()
    return out


def anchors_markdown(r: dict[str, Any], machine: dict[str, Any]) -> str:
    """The ``--anchors`` results as Markdown."""

    def row(label: str, key: str, target: float | None) -> str:
        v = r[key]
        if "ratio" not in v:
            return f"| {label} | {v['status']} | | |"
        verdict = "" if target is None else ("MET" if v["ratio"] <= target else "NOT MET")
        if key in r["flagged_moved"]:
            verdict += " (FLAGGED: moved beyond its spread since the last run)"
        return (
            f"| {label} | {v['ratio']:.2f} (range {v['ratio_min']:.2f}-{v['ratio_max']:.2f}; "
            f"{v['a_s'] * 1e6:.1f} us / {v['b_s'] * 1e6:.1f} us) | "
            f"{'' if target is None else f'<= {target:g}'} | {verdict} |"
        )

    lines = [
        "# Anchor ratios of the envs",
        "",
        f"Command: `python benchmarks/bench_gym.py --anchors`; {machine['platform']}, "
        f"{machine['cpu_count']} CPUs, numpy {machine['numpy']}, gymnasium "
        f"{machine['gymnasium']}; load average "
        f"{', '.join(f'{v:.1f}' for v in machine['load_average_1_5_15'])} at start, "
        f"{', '.join(f'{v:.1f}' for v in r['load_average_end'])} at the end.  Each ratio: "
        f"median of {r['default_step_vs_cartpole']['rounds']} interleaved rounds in one "
        "process, with the range of the rounds.",
        "",
        f"Default `gym.make` back end: `{r['default_backend']}`"
        + (f" ({r['default_backend_reason']})" if r["default_backend_reason"] else "")
        + ".",
        "",
        "| ratio | value | target | |",
        "|---|---|---|---|",
        row("default GainTuning-v0 step / CartPole-v1 step", "default_step_vs_cartpole", 3.0),
        row(
            f"NoisyConsensus ParallelEnv step ({r['num_agents']} agents) / CartPole-v1 step",
            "parallel_step_vs_cartpole",
            10.0,
        ),
        row(
            f"ParallelEnv step / MPE simple_spread {r['mpe_version'] or ''} parallel_env step "
            f"(N = {r['num_agents']})",
            "parallel_step_vs_mpe_simple_spread",
            None,
        ),
        "",
    ]
    cs = r["cold_start"]
    if cs.get("status") == "ok":
        lines += [
            "Cold start of the default env in a fresh process (seconds; target total <= 2 s):",
            "",
            "| numba cache | backend | import | make | first reset + step | total | |",
            "|---|---|---:|---:|---:|---:|---|",
        ]
        for label in ("cold_cache", "warm_cache"):
            c = cs[label]
            lines.append(
                f"| {label.replace('_', ' ')} | {c['backend']} | {c['import_s']:.2f} | "
                f"{c['make_s']:.2f} | {c['first_reset_and_step_s']:.2f} | {c['total_s']:.2f} | "
                + ("MET" if c["total_s"] <= 2.0 else "NOT MET")
                + " |"
            )
    else:
        lines.append(f"Cold start: {cs.get('status')}: {cs.get('error', '')[:300]}")
    lines.append("")
    return "\n".join(lines)


def vector_steps_per_s(make: Any, num_envs: int, steps: int, repeats: int) -> float:
    """Environment steps per second (``num_envs * steps / time``)."""
    envs = make()
    envs.reset(seed=0)
    actions = np.zeros((num_envs, 1), dtype=np.float32)

    def run() -> None:
        for _ in range(steps):
            envs.step(actions)

    run()
    t = _best_of(run, repeats)
    envs.close()
    return num_envs * steps / t


def vector_by_backend(num_envs: int, steps: int, rounds: int) -> dict[str, float | None]:
    """Native vector env steps/s on each back end, timed round-robin (one block of
    ``steps`` per back end per round, best round kept) so load changes hit all alike."""
    envs: dict[str, Any] = {}
    for be in ("numpy", "torch", "numba"):
        try:
            envs[be] = GainTuningVectorEnv(num_envs, SCENARIO, backend=be)
        except ImportError:
            envs[be] = None
    actions = np.zeros((num_envs, 1), dtype=np.float32)
    best = {be: float("inf") for be in envs}
    for env in envs.values():
        if env is not None:
            env.reset(seed=0)
            for _ in range(3):
                env.step(actions)
    for _ in range(rounds):
        for be, env in envs.items():
            if env is None:
                continue
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(actions)
            best[be] = min(best[be], time.perf_counter() - t0)
    for env in envs.values():
        if env is not None:
            env.close()
    return {be: (num_envs * steps / best[be] if envs[be] is not None else None) for be in envs}


def ppo_steps_per_s(make_venv: Any, total: int, n_steps: int) -> float:
    """SB3 PPO ``learn`` throughput (env steps per second, rollout + update)."""
    from stable_baselines3 import PPO

    venv = make_venv()
    model = PPO(
        "MlpPolicy", venv, n_steps=n_steps, batch_size=256, n_epochs=4, seed=0, device="cpu"
    )
    model.learn(total_timesteps=n_steps * venv.num_envs)  # warm-up (torch init)
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, reset_num_timesteps=False)
    return total / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run")
    parser.add_argument("--anchors", action="store_true", help="the anchor ratios only")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args(argv)
    q = args.quick
    import torch

    torch.set_num_threads(1)  # same for both PPO runs; the machine is shared

    results: dict[str, Any] = {
        "scenario": SCENARIO,
        "quick": q,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "numpy": np.__version__,
            "load_average_1_5_15": list(os.getloadavg()),
            "gymnasium": gym.__version__,
            "consensus_env": consensus_env.__version__,
        },
    }
    anchors_path = args.out / "bench_gym_anchors.json"
    previous = json.loads(anchors_path.read_text())["result"] if anchors_path.exists() else None
    anchor = anchors(q, previous)
    args.out.mkdir(parents=True, exist_ok=True)
    anchors_path.write_text(
        json.dumps({"machine": results["machine"], "result": anchor}, indent=2) + "\n"
    )
    (args.out / "bench_gym_anchors.md").write_text(anchors_markdown(anchor, results["machine"]))
    print(anchors_markdown(anchor, results["machine"]))
    if args.anchors:
        return {"anchors": anchor}
    results["anchors"] = anchor
    results["single"] = single_results(q)
    results.update(vector_results(q))
    results["sb3_ppo"] = sb3_results(q)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_gym.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "bench_gym.md").write_text(to_markdown(results))
    print(f"wrote {args.out / 'bench_gym.json'} and {args.out / 'bench_gym.md'}")
    return results


def single_results(q: bool) -> dict[str, Any]:
    """The single-env step of the default and of every back end against CartPole-v1."""
    steps, reps = (500, 3) if q else (3000, 5)
    cart = single_step_us("CartPole-v1", steps * 10, reps)
    ours = single_step_us(ENV_ID, steps, reps, scenario=SCENARIO)  # no backend: the default
    per_backend: dict[str, float | None] = {}
    for be in ("numpy", "numba", "torch"):
        try:
            per_backend[be] = single_step_us(ENV_ID, steps, reps, scenario=SCENARIO, backend=be)
        except ImportError as exc:
            per_backend[be] = None
            print(f"single step on {be}: not installed ({exc})")
    fastest = min(v for v in per_backend.values() if v is not None)
    single = {
        "cartpole_us_per_step": cart,
        "gain_tuning_us_per_step": ours,
        "ratio_vs_cartpole": ours / cart,
        "per_backend_us_per_step": per_backend,
        "per_backend_ratio_vs_cartpole": {
            k: (v / cart if v is not None else None) for k, v in per_backend.items()
        },
        "best_ratio_vs_cartpole": fastest / cart,
        "target_ratio_max": 5.0,
        "numba_first_step": numba_first_step(),
    }
    print(f"single step: GainTuning {ours:.1f} us, CartPole {cart:.2f} us, {ours / cart:.1f}x")
    for be, v in per_backend.items():
        if v is not None:
            print(f"  backend {be}: {v:.1f} us, {v / cart:.1f}x CartPole")
    return single


def vector_results(q: bool) -> dict[str, Any]:
    """The native vector env against SyncVectorEnv, and at 1,024 envs by back end."""
    results: dict[str, Any] = {}
    vec = []
    for b in (1, 64, 256, 1024):
        n_native = (20 if q else 200) if b <= 256 else (10 if q else 60)
        native = vector_steps_per_s(
            lambda b=b: GainTuningVectorEnv(b, SCENARIO), b, n_native, 2 if q else 3
        )
        n_sync = max(2 if q else 4, (200 if q else 1000) // b)
        sync = vector_steps_per_s(
            lambda b=b: gym.vector.SyncVectorEnv(
                [lambda: gym.make(ENV_ID, scenario=SCENARIO)] * b
            ),
            b,
            n_sync,
            1 if q else 3,
        )
        row = {"num_envs": b, "native_steps_per_s": native, "sync_steps_per_s": sync}
        row["speedup"] = native / sync
        vec.append(row)
        print(
            f"vector {b:5d} envs: native {native:11.0f} steps/s, SyncVectorEnv "
            f"{sync:9.0f} steps/s, speedup {native / sync:6.1f}x"
        )
    results["vector"] = vec
    results["vector_target_speedup_at_256"] = 20.0
    by_backend = vector_by_backend(1024, 10 if q else 60, 2 if q else 5)
    results["vector_1024_by_backend"] = by_backend
    results["vector_1024_torch_over_numpy"] = (
        by_backend["torch"] / by_backend["numpy"] if by_backend["torch"] else None
    )
    print(f"vector 1024 envs by backend: {by_backend}")
    return results


def sb3_results(q: bool) -> dict[str, Any]:
    """SB3 PPO steps/s through ConsensusVecEnv against make_vec_env of the single env."""
    from stable_baselines3.common.env_util import make_vec_env

    from consensus_env.envs.gain_tuning import GainTuningEnv
    from consensus_env.envs.sb3 import ConsensusVecEnv

    n_envs, n_steps = 64, 64
    total = n_envs * n_steps * (1 if q else 4)
    adapter = ppo_steps_per_s(lambda: ConsensusVecEnv(SCENARIO, n_envs), total, n_steps)
    dummy = ppo_steps_per_s(
        lambda: make_vec_env(GainTuningEnv, n_envs=n_envs, env_kwargs={"scenario": SCENARIO}),
        total,
        n_steps,
    )
    ppo = {
        "num_envs": n_envs,
        "n_steps": n_steps,
        "timesteps": total,
        "adapter_steps_per_s": adapter,
        "make_vec_env_steps_per_s": dummy,
        "speedup": adapter / dummy,
    }
    print(
        f"PPO ({n_envs} envs): adapter {adapter:.0f} steps/s, make_vec_env {dummy:.0f} "
        f"steps/s, speedup {adapter / dummy:.1f}x"
    )
    return ppo


def to_markdown(r: dict[str, Any]) -> str:
    """The results as a Markdown report."""
    m = r["machine"]
    lines = [
        "# GainTuning-v0 throughput",
        "",
        f"Scenario `{r['scenario']}` (10 agents, 10 Euler-Maruyama substeps per env step)"
        + (" -- quick run" if r["quick"] else "")
        + f"; {m['platform']}, {m['cpu_count']} CPUs, Python {m['python']}, "
        f"numpy {m['numpy']}, gymnasium {m['gymnasium']}; load average at start "
        f"{', '.join(f'{v:.1f}' for v in m.get('load_average_1_5_15', []))} (1/5/15 min; "
        "other jobs share the cores, so compare ratios, not absolute rates).",
        "",
    ]
    lines += single_markdown(r["single"])
    lines += vector_markdown(r)
    p = r["sb3_ppo"]
    lines += [
        "",
        f"## SB3 PPO learn ({p['num_envs']} envs, n_steps {p['n_steps']}, "
        f"{p['timesteps']} timesteps, 1 torch thread)",
        "",
        "| VecEnv | steps / s |",
        "|---|---|",
        f"| ConsensusVecEnv (native) | {p['adapter_steps_per_s']:.0f} |",
        f"| make_vec_env (DummyVecEnv) | {p['make_vec_env_steps_per_s']:.0f} |",
        "",
        f"Speedup {p['speedup']:.1f}x.",
        "",
    ]
    return "\n".join(lines)


def single_markdown(s: dict[str, Any]) -> list[str]:
    """The single-env section of the report."""
    lines = [
        "## Single env step (gym.make, default wrappers)",
        "",
        "| env | us / step |",
        "|---|---|",
        f"| CartPole-v1 | {s['cartpole_us_per_step']:.2f} |",
        f"| GainTuning-v0 | {s['gain_tuning_us_per_step']:.1f} |",
        "",
        f"Ratio of the default (no backend named) {s['ratio_vs_cartpole']:.1f}x CartPole "
        f"(target <= {s['target_ratio_max']:.0f}x on the fastest back end, below).",
        "",
        "### By integrator back end",
        "",
        "| backend | us / step | x CartPole |",
        "|---|---|---|",
    ]
    for be, v in s.get("per_backend_us_per_step", {}).items():
        lines.append(
            f"| {be} | {v:.1f} | {v / s['cartpole_us_per_step']:.1f}x |"
            if v is not None
            else f"| {be} | not installed | |"
        )
    best = s.get("best_ratio_vs_cartpole")
    if best is not None:
        ok = best <= s["target_ratio_max"]
        lines += [
            "",
            f"Best: {best:.1f}x CartPole (target <= {s['target_ratio_max']:.0f}x): "
            f"{'MET' if ok else 'NOT MET'}.",
        ]
    fs = s.get("numba_first_step", {})
    if fs.get("status") == "ok":
        lines += [
            "",
            "numba back end (fused one-episode reset/step) in a fresh process, seconds: "
            "import of consensus_env, gym.make (imports numba), the first reset (first "
            "call of the kernels: compiles them with an empty cache, loads them from a "
            "warm one), the first and second step:",
            "",
            "| compile cache | import | make | first reset | first step | second step |",
            "|---|---|---|---|---|---|",
        ]
        for label in ("cold_cache", "warm_cache"):
            d = fs[label]
            lines.append(
                f"| {label.replace('_', ' ')} | {d['import_s']:.2f} | {d['make_s']:.2f} | "
                f"{d['reset_s']:.2f} | {d['first_step_s'] * 1e3:.2f} ms | "
                f"{d['second_step_s'] * 1e3:.3f} ms |"
            )
    elif fs:
        lines += ["", f"numba first step: {fs.get('status')} {fs.get('error', '')}"]
    return lines


def vector_markdown(r: dict[str, Any]) -> list[str]:
    """The vector-env section of the report."""
    lines = [
        "",
        "## Vector env (env steps / s)",
        "",
        "| envs | native | SyncVectorEnv | speedup |",
        "|---|---|---|---|",
    ]
    for row in r["vector"]:
        lines.append(
            f"| {row['num_envs']} | {row['native_steps_per_s']:.0f} | "
            f"{row['sync_steps_per_s']:.0f} | {row['speedup']:.1f}x |"
        )
    vb = r.get("vector_1024_by_backend")
    if vb:
        lines += [
            "",
            "Native vector env at 1,024 envs by integrator back end (env steps / s, the "
            "three timed round-robin): "
            + ", ".join(
                f"{k} {v:.0f}" if v is not None else f"{k} not installed" for k, v in vb.items()
            )
            + (
                f"; torch / numpy = {r['vector_1024_torch_over_numpy']:.2f} (target >= 2): "
                + ("MET" if r["vector_1024_torch_over_numpy"] >= 2 else "NOT MET")
                if r.get("vector_1024_torch_over_numpy")
                else ""
            )
            + ".",
        ]
    at256 = next(row for row in r["vector"] if row["num_envs"] == 256)["speedup"]
    target = r["vector_target_speedup_at_256"]
    lines += ["", f"Speedup at 256 envs: {at256:.1f}x (target >= {target:.0f}x)."]
    return lines


if __name__ == "__main__":
    main()
