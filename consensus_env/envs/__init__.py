"""Environments: the batched episode engine and the Gymnasium / PettingZoo envs."""

from consensus_env.envs.core import EpisodeBatch, StepOutcome

__all__ = ["EpisodeBatch", "StepOutcome"]
