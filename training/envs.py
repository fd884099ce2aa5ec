"""Environment factories for training and evaluation (SB3 VecEnvs by env id)."""

from __future__ import annotations

from typing import Any

from consensus_env.envs.registration import ENV_IDS, GAIN_TUNING_ID, NOISY_CONSENSUS_ID
from consensus_env.scenarios import resolve_scenario

__all__ = ["ENV_IDS", "GAIN_TUNING_ID", "NOISY_CONSENSUS_ID", "make_sb3_env", "resolve_scenario"]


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

        venv = ConsensusVecEnv(sc, n_envs)
    elif env_id == NOISY_CONSENSUS_ID:
        from consensus_env.envs.shared_policy import SharedPolicyVecEnv

        venv = SharedPolicyVecEnv(sc, n_envs, seed=seed)
    else:
        raise ValueError(f"unknown env id {env_id!r}; expected one of {ENV_IDS}")
    venv.seed(seed)
    return VecMonitor(venv)
