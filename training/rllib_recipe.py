"""RLlib recipe: ``NoisyConsensus-v0`` trained with multi-agent PPO, one shared policy.

The PettingZoo env (:func:`consensus_env.parallel_env`, default scenario
``hetero_ring10``: each agent sets its own gain ``k_i``) is wrapped in
:class:`ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv` and
trained with PPO on RLlib's new API stack (``RLModule``/``Learner``/
``EnvRunner``).  Every agent maps to one module, ``"shared"``: parameter
sharing, the RLlib counterpart of the stable-baselines3 shared-parameter
training of ``consensus-env train --env consensus_env/NoisyConsensus-v0``.

Run it with::

    pip install -e ".[rllib]"
    python -m training.rllib_recipe --iterations 5 --out runs/rllib

Each iteration prints the mean episode return (team reward, ``ms``
criterion) and the environment steps sampled so far; the final module
weights are saved with ``algo.save_to_path`` under ``--out``.

Notes
-----
* ``ray[rllib]`` 2.60 pins ``gymnasium==1.2.2``; this project uses gymnasium
  1.4.  The ``rllib`` extra therefore lists RLlib's other dependencies, not
  ``ray[rllib]`` itself; the recipe has been run with gymnasium 1.4.
* Sampling runs in the driver (``num_env_runners=0``) and learning on one
  local learner: the recipe is meant to show the wiring, not to be fast.
  Raise ``--env-runners`` to sample in parallel Ray actors.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["ENV_NAME", "POLICY_ID", "build_config", "main", "train_rllib"]

#: Name the env is registered under with ``ray.tune.registry.register_env``.
ENV_NAME = "consensus_env_noisy_consensus_v0"
#: The one module every agent maps to.
POLICY_ID = "shared"


def _env_creator(env_config: dict[str, Any]) -> Any:
    """``ParallelPettingZooEnv`` around ``consensus_env.parallel_env(**env_config)``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import consensus_env

    return ParallelPettingZooEnv(consensus_env.parallel_env(**dict(env_config)))


def _shared_policy(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    """Policy mapping: every agent uses the shared module."""
    return POLICY_ID


def build_config(
    scenario: str = "hetero_ring10",
    *,
    seed: int = 0,
    train_batch_size: int = 1000,
    minibatch_size: int = 250,
    num_epochs: int = 4,
    lr: float = 3e-4,
    env_runners: int = 0,
    hidden: Sequence[int] = (64, 64),
) -> Any:
    """The :class:`~ray.rllib.algorithms.ppo.PPOConfig` of the recipe.

    Parameters
    ----------
    scenario : str
        Scenario preset (or YAML/JSON file) of the PettingZoo env.
    seed : int
        Seeds RLlib (module initialisation, sampling) and the env resets.
    train_batch_size : int
        Agent steps per training iteration (summed over agents).
    minibatch_size, num_epochs, lr :
        PPO's SGD settings.
    env_runners : int
        Remote sampling actors (0: sample in the driver process).
    hidden : sequence of int
        Hidden layer widths of the policy and value networks.

    Returns
    -------
    PPOConfig
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, _env_creator)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"scenario": scenario})
        .framework("torch")
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=1)
        .learners(num_learners=0)
        .multi_agent(policies={POLICY_ID}, policy_mapping_fn=_shared_policy)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    POLICY_ID: RLModuleSpec(
                        model_config=DefaultModelConfig(fcnet_hiddens=list(hidden))
                    )
                }
            )
        )
        .training(
            train_batch_size_per_learner=train_batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
            lr=lr,
        )
        .debugging(seed=seed)
    )


def _summary(result: dict[str, Any], iteration: int, wall: float) -> dict[str, Any]:
    runners = result.get("env_runners", {})
    return {
        "iteration": iteration,
        "episode_return_mean": runners.get("episode_return_mean"),
        "env_steps_sampled": runners.get("num_env_steps_sampled_lifetime"),
        "wall_seconds": wall,
    }


def train_rllib(
    iterations: int = 2,
    *,
    scenario: str = "hetero_ring10",
    out_dir: Path | None = None,
    seed: int = 0,
    num_cpus: int | None = 2,
    verbose: bool = True,
    **config_kwargs: Any,
) -> list[dict[str, Any]]:
    """Train for ``iterations`` PPO iterations; return one summary per iteration.

    Starts a local Ray instance (``num_cpus``, no dashboard) unless one is
    already running, and shuts down only what it started.

    Parameters
    ----------
    iterations : int
        ``algo.train()`` calls.
    scenario : str
        Scenario of the env.
    out_dir : path, optional
        Save the algorithm (``algo.save_to_path``) and ``summary.json`` here.
    seed : int
        Seed of :func:`build_config`.
    num_cpus : int, optional
        CPUs of the local Ray instance.
    verbose : bool
        Print a line per iteration.
    **config_kwargs :
        Further arguments of :func:`build_config`.

    Returns
    -------
    list of dict
        ``iteration``, ``episode_return_mean``, ``env_steps_sampled``,
        ``wall_seconds`` per iteration.
    """
    import ray

    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, found {iterations}")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        algo = build_config(scenario, seed=seed, **config_kwargs).build_algo()
        history = []
        t0 = time.perf_counter()
        for i in range(1, iterations + 1):
            row = _summary(algo.train(), i, time.perf_counter() - t0)
            history.append(row)
            if verbose:
                ret = row["episode_return_mean"]
                ret_text = "n/a (no episode finished yet)" if ret is None else f"{ret:.4f}"
                print(
                    f"iter {i}: mean episode return {ret_text}, "
                    f"env steps {row['env_steps_sampled']}, {row['wall_seconds']:.1f} s"
                )
        if out_dir is not None:
            out = Path(out_dir).resolve()
            out.mkdir(parents=True, exist_ok=True)
            algo.save_to_path(str(out / "checkpoint"))
            (out / "summary.json").write_text(json.dumps(history, indent=2, default=float))
        algo.stop()
        return history
    finally:
        if started:
            ray.shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Command line of the recipe (``python -m training.rllib_recipe --help``)."""
    p = argparse.ArgumentParser(
        prog="python -m training.rllib_recipe",
        description="Multi-agent PPO (RLlib, one shared policy) on NoisyConsensus-v0.",
    )
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--scenario", default="hetero_ring10")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-batch-size", type=int, default=1000)
    p.add_argument("--env-runners", type=int, default=0)
    p.add_argument("--num-cpus", type=int, default=2)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    try:
        import ray.rllib  # noqa: F401
    except ImportError:
        print(
            'RLlib is not installed: pip install -e ".[rllib]" (see the module docstring)',
            file=sys.stderr,
        )
        return 2
    train_rllib(
        args.iterations,
        scenario=args.scenario,
        out_dir=args.out,
        seed=args.seed,
        num_cpus=args.num_cpus,
        train_batch_size=args.train_batch_size,
        minibatch_size=min(250, args.train_batch_size),
        env_runners=args.env_runners,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
