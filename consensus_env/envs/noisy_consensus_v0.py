"""``consensus_env/NoisyConsensus-v0`` in PettingZoo's module convention.

``from consensus_env.envs import noisy_consensus_v0`` then
``noisy_consensus_v0.parallel_env()``, ``.env()`` (AEC, order enforced) or
``.raw_env()`` -- like ``from pettingzoo.butterfly import pistonball_v6``.
See :class:`consensus_env.envs.parallel.NoisyConsensusParallelEnv`.
"""

from consensus_env.envs.parallel import NoisyConsensusParallelEnv, env, parallel_env, raw_env

__all__ = ["NoisyConsensusParallelEnv", "env", "parallel_env", "raw_env"]
