"""Throughput of GainTuning-v0 against named anchors.

* single-env ``step`` time of ``consensus_env/GainTuning-v0`` against
  ``CartPole-v1`` (both through ``gym.make`` with its default wrappers, same run);
* native vector env throughput at 1, 64, 256 and 1024 envs against
  ``gymnasium.vector.SyncVectorEnv`` of the single env;
* SB3 PPO training steps/s through :class:`ConsensusVecEnv` against
  ``make_vec_env`` (``DummyVecEnv``) of the single env.

Targets: native vector >= 20x SyncVectorEnv at 256 envs; single step
<= 5x CartPole's.  Writes ``benchmarks/results/bench_gym.{json,md}`` and prints
the ratios.  ``--quick`` shortens every measurement (a smoke run, noisier).

Usage::

    python benchmarks/bench_gym.py [--quick] [--out benchmarks/results]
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
from consensus_env.envs.registration import ENV_ID  # noqa: E402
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
            "gymnasium": gym.__version__,
            "consensus_env": consensus_env.__file__,
        },
    }

    # ---------------------------------------------------------- single env
    steps, reps = (500, 3) if q else (3000, 5)
    cart = single_step_us("CartPole-v1", steps * 10, reps)
    ours = single_step_us(ENV_ID, steps, reps, scenario=SCENARIO)
    results["single"] = {
        "cartpole_us_per_step": cart,
        "gain_tuning_us_per_step": ours,
        "ratio_vs_cartpole": ours / cart,
        "target_ratio_max": 5.0,
    }
    print(f"single step: GainTuning {ours:.1f} us, CartPole {cart:.2f} us, {ours / cart:.1f}x")

    # -------------------------------------------------------------- vector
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

    # ------------------------------------------------------------------ SB3
    from stable_baselines3.common.env_util import make_vec_env

    from consensus_env.envs.gain_tuning import GainTuningEnv
    from consensus_env.envs.sb3 import ConsensusVecEnv

    n_envs, n_steps = 64, 64
    total = n_envs * n_steps * (1 if q else 4)
    adapter = ppo_steps_per_s(lambda: ConsensusVecEnv(n_envs, SCENARIO), total, n_steps)
    dummy = ppo_steps_per_s(
        lambda: make_vec_env(GainTuningEnv, n_envs=n_envs, env_kwargs={"scenario": SCENARIO}),
        total,
        n_steps,
    )
    results["sb3_ppo"] = {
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

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_gym.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "bench_gym.md").write_text(to_markdown(results))
    print(f"wrote {args.out / 'bench_gym.json'} and {args.out / 'bench_gym.md'}")
    return results


def to_markdown(r: dict[str, Any]) -> str:
    """The results as a Markdown report."""
    s = r["single"]
    m = r["machine"]
    lines = [
        "# GainTuning-v0 throughput",
        "",
        f"Scenario `{r['scenario']}` (10 agents, 10 Euler-Maruyama substeps per env step)"
        + (" -- quick run" if r["quick"] else "")
        + f"; {m['platform']}, {m['cpu_count']} CPUs, Python {m['python']}, "
        f"numpy {m['numpy']}, gymnasium {m['gymnasium']}.",
        "",
        "## Single env step (gym.make, default wrappers)",
        "",
        "| env | us / step |",
        "|---|---|",
        f"| CartPole-v1 | {s['cartpole_us_per_step']:.2f} |",
        f"| GainTuning-v0 | {s['gain_tuning_us_per_step']:.1f} |",
        "",
        f"Ratio {s['ratio_vs_cartpole']:.1f}x CartPole (target <= {s['target_ratio_max']:.0f}x).",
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
    at256 = next(row for row in r["vector"] if row["num_envs"] == 256)["speedup"]
    p = r["sb3_ppo"]
    lines += [
        "",
        f"Speedup at 256 envs: {at256:.1f}x (target >= {r['vector_target_speedup_at_256']:.0f}x).",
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


if __name__ == "__main__":
    main()
