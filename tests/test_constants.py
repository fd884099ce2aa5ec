"""Ids and constants: one module each, names that say what they belong to."""

from __future__ import annotations

import importlib

import gymnasium as gym
import pytest

from consensus_env import constants
from consensus_env.envs import registration


def test_ids_live_in_registration_and_are_what_the_envs_use() -> None:
    from consensus_env.envs.parallel import NoisyConsensusParallelEnv, make_parallel
    from training import env_factory as training_envs

    assert registration.ENV_IDS == (registration.GAIN_TUNING_ID, registration.NOISY_CONSENSUS_ID)
    assert training_envs.ENV_IDS is registration.ENV_IDS
    assert gym.spec(registration.GAIN_TUNING_ID).id == registration.GAIN_TUNING_ID
    assert isinstance(make_parallel(registration.NOISY_CONSENSUS_ID), NoisyConsensusParallelEnv)


def test_env_constants_are_the_defaults_used() -> None:
    from consensus_env import parallel_env
    from consensus_env.envs.gain_tuning import GainTuningEnv

    assert parallel_env().agent_batch.measurement_clip == (
        constants.NOISY_CONSENSUS_MEASUREMENT_CLIP
    )
    env = GainTuningEnv(observation="measurements")
    assert env.observation_space.high.max() == constants.GAIN_TUNING_MEASUREMENT_CLIP


@pytest.mark.parametrize(
    ("module", "old", "new"),
    [
        ("consensus_env.envs.registration", "ENV_ID", "GAIN_TUNING_ID"),
        ("consensus_env.envs.parallel", "ENV_ID", "NOISY_CONSENSUS_ID"),
        ("consensus_env.envs.parallel", "MEASUREMENT_CLIP", "NOISY_CONSENSUS_MEASUREMENT_CLIP"),
        ("consensus_env.envs.gain_tuning", "MEASUREMENT_CLIP", "GAIN_TUNING_MEASUREMENT_CLIP"),
        ("consensus_env.envs.gain_tuning", "ENV_ACTION_MODES", "GAIN_TUNING_ACTION_MODES"),
        ("consensus_env.envs.episode_batch", "LOG_CLIP", "FEATURE_LOG_CLIP"),
    ],
)
def test_old_names_are_gone(module: str, old: str, new: str) -> None:
    mod = importlib.import_module(module)
    assert not hasattr(mod, old)
    assert getattr(registration, new, None) or getattr(constants, new)
