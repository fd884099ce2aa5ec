"""Environments: the batched episode engine and the Gymnasium / PettingZoo envs."""

from consensus_env.envs.episode_batch import EpisodeBatch, StepOutcome

__all__ = ["EpisodeBatch", "StepOutcome"]
