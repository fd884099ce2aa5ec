"""The environment ids, and the Gymnasium registration of ``consensus_env/GainTuning-v0``.

``consensus_env/GainTuning-v0`` (one tuner, Gymnasium) is registered with
Gymnasium when ``consensus_env`` is imported.  ``consensus_env/NoisyConsensus-v0``
(every agent tunes its own gain, PettingZoo) is listed in
:data:`PARALLEL_ENVS`, the table :func:`consensus_env.envs.parallel.make_parallel`
reads (PettingZoo has no registry of its own).
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "GAIN_TUNING_ID", "NOISY_CONSENSUS_ID", "PARALLEL_ENVS", "register_envs"]

#: Gymnasium id of the gain-tuning environment (one tuner picks the common gain).
GAIN_TUNING_ID = "consensus_env/GainTuning-v0"
#: Id of the PettingZoo environment (every agent tunes its own gain).
NOISY_CONSENSUS_ID = "consensus_env/NoisyConsensus-v0"
#: Every environment id of the package.
ENV_IDS = (GAIN_TUNING_ID, NOISY_CONSENSUS_ID)
#: PettingZoo env id -> module exposing ``parallel_env``, ``env`` and ``raw_env``.
PARALLEL_ENVS: dict[str, str] = {NOISY_CONSENSUS_ID: "consensus_env.envs.noisy_consensus_v0"}


def register_envs() -> None:
    """Register ``consensus_env/GainTuning-v0`` with Gymnasium (idempotent).

    ``entry_point`` is :class:`~consensus_env.envs.gain_tuning.GainTuningEnv`,
    ``vector_entry_point`` :class:`~consensus_env.envs.vector.GainTuningVectorEnv`
    (so ``gym.make_vec`` builds the native batched env by default).  No
    ``max_episode_steps``: the env truncates itself at ``horizon /
    control_interval`` steps, which depends on the scenario.
    """
    if GAIN_TUNING_ID in gym.registry:
        return
    gym.register(
        id=GAIN_TUNING_ID,
        entry_point="consensus_env.envs.gain_tuning:GainTuningEnv",
        vector_entry_point="consensus_env.envs.vector:GainTuningVectorEnv",
    )
