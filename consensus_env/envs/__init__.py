"""Environments: the batched episode engine, the Gymnasium and PettingZoo envs, adapters.

Every environment and adapter is importable from here::

    from consensus_env.envs import GainTuningEnv, ConsensusVecEnv, parallel_env

Every name but the ids of ``registration`` is imported on first access (PEP 562),
so that ``import consensus_env`` loads no env module, and PettingZoo,
stable-baselines3 or torch only with the module that needs it (``parallel``,
``sb3``, ``shared_policy``, ``torchrl_env``).
"""

from __future__ import annotations

from consensus_env.envs.registration import (
    ENV_IDS,
    GAIN_TUNING_ID,
    NOISY_CONSENSUS_ID,
    PARALLEL_ENVS,
    register_envs,
)
from consensus_env.lazy import lazy_exports

#: name -> module: every env and adapter is imported on first access, so that
#: ``import consensus_env`` (which registers the ids through ``registration``)
#: loads none of them, and an RL library only with the module that needs it.
_LAZY = {
    "AgentBatch": "consensus_env.envs.agent_batch",
    "agent_batch_for": "consensus_env.envs.agent_batch",
    "nominal_scale": "consensus_env.envs.agent_batch",
    "EpisodeBatch": "consensus_env.envs.episode_batch",
    "StepOutcome": "consensus_env.envs.episode_batch",
    "GainTuningEnv": "consensus_env.envs.gain_tuning",
    "gain_matrix_from_action": "consensus_env.envs.gain_tuning",
    "make_scenario": "consensus_env.envs.gain_tuning",
    "ObservationOptions": "consensus_env.envs.observations",
    "global_state": "consensus_env.envs.observations",
    "state_bounds": "consensus_env.envs.observations",
    "divergence_penalty": "consensus_env.envs.rewards",
    "step_reward": "consensus_env.envs.rewards",
    "simulate_scenario": "consensus_env.envs.rollout",
    "GainTuningVectorEnv": "consensus_env.envs.vector",
    "NoisyConsensusParallelEnv": "consensus_env.envs.parallel",
    "make_parallel": "consensus_env.envs.parallel",
    "parallel_env": "consensus_env.envs.parallel",
    "ConsensusVecEnv": "consensus_env.envs.sb3",
    "float32_rewards": "consensus_env.envs.sb3",
    "SharedPolicyAdapter": "consensus_env.envs.shared_policy",
    "SharedPolicyVecEnv": "consensus_env.envs.shared_policy",
    "play": "consensus_env.envs.shared_policy",
    "NoisyConsensusTorchRLEnv": "consensus_env.envs.torchrl_env",
}
__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

__all__ = [
    "ENV_IDS",
    "GAIN_TUNING_ID",
    "NOISY_CONSENSUS_ID",
    "PARALLEL_ENVS",
    "AgentBatch",
    "ConsensusVecEnv",
    "EpisodeBatch",
    "GainTuningEnv",
    "GainTuningVectorEnv",
    "NoisyConsensusParallelEnv",
    "NoisyConsensusTorchRLEnv",
    "ObservationOptions",
    "SharedPolicyAdapter",
    "SharedPolicyVecEnv",
    "StepOutcome",
    "agent_batch_for",
    "divergence_penalty",
    "float32_rewards",
    "gain_matrix_from_action",
    "global_state",
    "make_parallel",
    "make_scenario",
    "nominal_scale",
    "parallel_env",
    "play",
    "register_envs",
    "simulate_scenario",
    "state_bounds",
    "step_reward",
]
