"""Gymnasium registration of ``consensus_env/GainTuning-v0``."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_ID", "register_envs"]

#: Gymnasium id of the gain-tuning environment.
ENV_ID = "consensus_env/GainTuning-v0"


def register_envs() -> None:
    """Register ``consensus_env/GainTuning-v0`` (idempotent).

    ``entry_point`` is :class:`~consensus_env.envs.gain_tuning.GainTuningEnv`,
    ``vector_entry_point`` :class:`~consensus_env.envs.vector.GainTuningVectorEnv`
    (so ``gym.make_vec`` builds the native batched env by default).  No
    ``max_episode_steps``: the env truncates itself at ``horizon /
    control_interval`` steps, which depends on the scenario.
    """
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="consensus_env.envs.gain_tuning:GainTuningEnv",
        vector_entry_point="consensus_env.envs.vector:GainTuningVectorEnv",
    )
