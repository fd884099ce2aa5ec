"""Environment factories for training and evaluation (SB3 VecEnvs by env id)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["ENV_IDS", "GAIN_TUNING_ID", "NOISY_CONSENSUS_ID", "make_sb3_env", "resolve_scenario"]

GAIN_TUNING_ID = "consensus_env/GainTuning-v0"
NOISY_CONSENSUS_ID = "consensus_env/NoisyConsensus-v0"
ENV_IDS = (GAIN_TUNING_ID, NOISY_CONSENSUS_ID)


def resolve_scenario(spec: Any):
    """A Scenario from a preset name, a YAML/JSON path, a dict or a Scenario."""
    from consensus_env.scenarios import Scenario, get_scenario

    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, dict):
        return Scenario.from_dict(spec)
    if isinstance(spec, str | Path) and Path(spec).suffix.lower() in (".yaml", ".yml", ".json"):
        return Scenario.from_file(spec)
    if isinstance(spec, str):
        return get_scenario(spec)
    raise TypeError(
        f"scenario must be a preset name, a file, a dict or a Scenario; found {spec!r}"
    )


def make_sb3_env(env_id: str, scenario: Any, *, n_envs: int, seed: int):
    """An SB3 VecEnv of ``n_envs`` batched episodes of ``scenario``, seeded ``seed + i``.

    ``GainTuning-v0``: :class:`~consensus_env.envs.sb3.ConsensusVecEnv` over the
    native vector env (one integrator call per step for all envs).
    ``NoisyConsensus-v0``: :class:`~consensus_env.envs.shared_policy.SharedPolicyVecEnv`
    (every agent of every episode one row of a shared policy).  Both are wrapped
    in :class:`~stable_baselines3.common.vec_env.VecMonitor` for episode statistics.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    sc = resolve_scenario(scenario)
    if env_id == GAIN_TUNING_ID:
        from consensus_env.envs.sb3 import ConsensusVecEnv

        venv = ConsensusVecEnv(n_envs, sc)
    elif env_id == NOISY_CONSENSUS_ID:
        from consensus_env.envs.shared_policy import SharedPolicyVecEnv

        venv = SharedPolicyVecEnv(sc, n_envs, seed=seed)
    else:
        raise ValueError(f"unknown env id {env_id!r}; expected one of {ENV_IDS}")
    venv.seed(seed)
    return VecMonitor(venv)
