"""Rewards that cross into SB3/torch are finite float32 within FLOAT32_REWARD_BOUND."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecCheckNan

from consensus_env.envs.sb3 import FLOAT32_REWARD_BOUND, ConsensusVecEnv, float32_rewards

WIDE = {"gain_high": 1e12, "horizon": 1.0, "substeps": 2}


def test_float32_rewards_clips_and_flags() -> None:
    r = np.array([-1.0, -6e139, np.nan, 1e300, -np.inf, 3.0])
    r32, clipped = float32_rewards(r)
    assert r32.dtype == np.float32 and np.all(np.isfinite(r32))
    np.testing.assert_array_equal(clipped, [False, True, True, True, True, False])
    bound = np.float32(FLOAT32_REWARD_BOUND)
    assert r32[1] == -bound and r32[3] == bound
    assert r32[0] == -1.0 and r32[5] == 3.0


def test_adapter_at_the_widest_gain_range_passes_vec_check_nan() -> None:
    venv = VecCheckNan(ConsensusVecEnv("ring10", 4, **WIDE), raise_exception=True)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    total = 0
    for _ in range(40):
        act = rng.uniform(-1, 1, size=(4, 1)).astype(np.float32)
        _, rew, _, infos = venv.step(act)
        assert rew.dtype == np.float32 and np.all(np.isfinite(rew))
        assert np.all(np.abs(rew) <= FLOAT32_REWARD_BOUND)
        total = infos[0]["reward_clip_count"]
        assert all(isinstance(i["reward_clipped"], bool) for i in infos)
    assert total == venv.venv.reward_clip_count


def test_ppo_trains_at_the_widest_gain_range() -> None:
    from stable_baselines3 import PPO

    venv = VecCheckNan(ConsensusVecEnv("ring10", 4, **WIDE), raise_exception=True)
    venv.seed(1)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)  # used to die with torch's "found invalid values: nan"
    assert all(np.isfinite(p.detach().numpy()).all() for p in model.policy.parameters())


def test_shared_policy_adapter_rewards_are_finite_float32() -> None:
    from consensus_env.envs.shared_policy import SharedPolicyVecEnv
    from consensus_env.scenario.spec import get_scenario

    sc = get_scenario("hetero_ring10", gain_high=1e12, horizon=1.0, substeps=2)
    venv = VecCheckNan(SharedPolicyVecEnv(sc, 2, seed=0), raise_exception=True)
    venv.reset()
    for _ in range(10):
        _, rew, _, _ = venv.step(np.ones((venv.num_envs, venv.action_space.shape[0]), np.float32))
        assert rew.dtype == np.float32 and np.all(np.abs(rew) <= FLOAT32_REWARD_BOUND)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_and_inf_are_flagged(bad: float) -> None:
    _, clipped = float32_rewards(np.array([bad]))
    assert clipped.all()
