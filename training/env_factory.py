"""Environment factories for training and evaluation (SB3 VecEnvs by env id)."""

from __future__ import annotations

from typing import Any

from consensus_env.envs.registration import ENV_IDS, GAIN_TUNING_ID, NOISY_CONSENSUS_ID
from consensus_env.scenario.spec import Scenario, resolve_scenario

__all__ = [
    "ENV_IDS",
    "GAIN_TUNING_ID",
    "NOISY_CONSENSUS_ID",
    "is_multi_agent",
    "make_sb3_env",
    "resolve_scenario",
]


def is_multi_agent(sc: Scenario) -> bool:
    """Whether the scenario's agents choose their own gains (the ParallelEnv)."""
    return sc.action_mode in ("gain", "control")


def make_sb3_env(
    env_id: str, scenario: Any, *, n_envs: int, seed: int, env_kwargs: dict | None = None
):
    """An SB3 VecEnv of ``n_envs`` batched episodes of ``scenario``, seeded ``seed + i``.

    ``env_kwargs`` (RL Zoo's key): keyword options of the env, e.g. the
    observation options of ``NoisyConsensus-v0`` (``share_reciprocal``,
    ``link_stats``, ``agent_id``, ...); ``GainTuning-v0`` takes none here.

    ``GainTuning-v0``: :class:`~consensus_env.envs.sb3.ConsensusVecEnv` over the
    native vector env (one integrator call per step for all envs).
    ``NoisyConsensus-v0``: :class:`~consensus_env.envs.shared_policy.SharedPolicyVecEnv`
    (every agent of every episode one row of a shared policy).  Both are wrapped
    in :class:`~stable_baselines3.common.vec_env.VecMonitor` for episode statistics.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    sc = resolve_scenario(scenario)
    kwargs = dict(env_kwargs or {})
    if env_id == GAIN_TUNING_ID:
        from consensus_env.envs.sb3 import ConsensusVecEnv

        if kwargs:
            raise ValueError(
                f"env_kwargs are not supported for {GAIN_TUNING_ID}, found {sorted(kwargs)}"
            )
        venv = ConsensusVecEnv(sc, n_envs)
    elif env_id == NOISY_CONSENSUS_ID:
        from consensus_env.envs.observations import OBSERVATION_OPTION_NAMES
        from consensus_env.envs.shared_policy import SharedPolicyVecEnv

        unknown = sorted(set(kwargs) - set(OBSERVATION_OPTION_NAMES))
        if unknown:
            raise ValueError(
                f"unknown env_kwargs {unknown} for {NOISY_CONSENSUS_ID}; expected some of "
                f"{list(OBSERVATION_OPTION_NAMES)}"
            )
        venv = SharedPolicyVecEnv(sc, n_envs, seed=seed, **kwargs)
    else:
        raise ValueError(f"unknown env id {env_id!r}; expected one of {ENV_IDS}")
    venv.seed(seed)
    return VecMonitor(venv)
