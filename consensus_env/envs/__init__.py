"""Environments: the batched episode engine, the Gymnasium and PettingZoo envs, adapters.

Every environment and adapter is importable from here::

    from consensus_env.envs import GainTuningEnv, ConsensusVecEnv, parallel_env

The names of modules that load PettingZoo, stable-baselines3 or torch
(``parallel``, ``sb3``, ``shared_policy``, ``torchrl_env``) are imported on first
access, so that ``import consensus_env`` stays light.
"""

from __future__ import annotations

from consensus_env.envs.agent_batch import AgentBatch, agent_batch_for, nominal_scale
from consensus_env.envs.episode_batch import EpisodeBatch, StepOutcome
from consensus_env.envs.gain_tuning import GainTuningEnv, gain_matrix_from_action, make_scenario
from consensus_env.envs.observations import ObservationOptions, global_state, state_bounds
from consensus_env.envs.registration import (
    ENV_IDS,
    GAIN_TUNING_ID,
    NOISY_CONSENSUS_ID,
    PARALLEL_ENVS,
    register_envs,
)
from consensus_env.envs.rewards import divergence_penalty, step_reward
from consensus_env.envs.rollout import simulate_scenario
from consensus_env.envs.vector import GainTuningVectorEnv
from consensus_env.lazy import lazy_exports

#: name -> module, for the modules that load an RL library.
_LAZY = {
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
