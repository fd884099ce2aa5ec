"""SB3 VecEnv adapter over the native vector env."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.sb3 import ConsensusVecEnv
from consensus_env.envs.vector import GainTuningVectorEnv


def test_ppo_learns_through_adapter_with_vecnormalize() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize

    venv = ConsensusVecEnv(num_envs=8, horizon=1.0)
    venv.seed(0)
    wrapped = VecNormalize(VecCheckNan(VecMonitor(venv), raise_exception=True))
    model = PPO("MlpPolicy", wrapped, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    # episodes completed and were recorded by VecMonitor (the adapter's dones are real)
    assert len(model.ep_info_buffer) > 0
    obs = wrapped.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (8, 1)


def test_terminal_observation_and_time_limit_flag() -> None:
    venv = ConsensusVecEnv(num_envs=3, horizon=0.3)
    venv.seed(5)
    first = venv.reset()
    assert venv.reset_infos[0]["time"] == 0.0
    np.testing.assert_array_equal(first[1], GainTuningEnv(horizon=0.3).reset(seed=6)[0])
    single = GainTuningEnv(horizon=0.3)
    single.reset(seed=5)
    a = np.full((3, 1), 0.2, dtype=np.float32)
    for t in range(3):
        obs, rewards, dones, infos = venv.step(a)
        s_obs, s_rew, _, s_trunc, s_info = single.step(a[0])
        assert rewards.dtype == np.float32 and rewards[0] == np.float32(s_rew)
        assert infos[0]["TimeLimit.truncated"] == (t == 2)
    assert dones.all() and s_trunc
    np.testing.assert_array_equal(infos[0]["terminal_observation"], s_obs)
    assert infos[0]["delta_sq"] == s_info["delta_sq"]  # the final step's info
    # the returned obs is the new episode's first; its info went to reset_infos
    np.testing.assert_array_equal(obs[0], single.reset()[0])
    assert venv.reset_infos[0]["time"] == 0.0


def test_divergence_is_done_but_not_truncated() -> None:
    venv = ConsensusVecEnv(num_envs=2, gain_low=40.0, gain_high=60.0, sigma=2.0)
    venv.reset()
    for _ in range(50):
        _, rewards, dones, infos = venv.step(np.ones((2, 1), dtype=np.float32))
        assert np.all(np.isfinite(rewards))
        if dones.any():
            break
    i = int(np.flatnonzero(dones)[0])
    assert infos[i]["diverged"] and not infos[i]["TimeLimit.truncated"]
    assert np.all(np.isfinite(infos[i]["terminal_observation"]))


def test_attribute_access_and_wrapping() -> None:
    venv = ConsensusVecEnv("unknown_sigma", 4)
    venv.reset()
    sig = venv.get_attr("sigma")
    assert len(sig) == 4 and len(set(sig)) == 4  # per sub-env, redrawn
    assert venv.get_attr("render_mode", [0, 2]) == [None, None]
    assert venv.get_attr("np_random", 1)[0] is venv.venv.np_randoms[1]
    assert venv.has_attr("scenario") and not venv.has_attr("no_such_attribute")
    venv.set_attr("custom_flag", 3)
    assert venv.get_attr("custom_flag") == [3] * 4
    venv.set_attr("custom_flag", 4, indices=[0])  # per sub-env (SB3's contract)
    assert venv.get_attr("custom_flag") == [4, 3, 3, 3]
    with pytest.raises(ValueError, match="all indices"):
        venv.set_attr("scenario", venv.venv.scenario, indices=[0])
    assert venv.env_is_wrapped(object) == [False] * 4
    assert venv.env_method("sub_env_info", {"sigma": np.arange(4.0)}, 2) == [{"sigma": 2.0}] * 4


def test_render_tiles_frames() -> None:
    venv = ConsensusVecEnv(num_envs=2, render_mode="rgb_array", horizon=0.2)
    venv.reset()
    venv.step(np.zeros((2, 1), dtype=np.float32))
    img = venv.render()
    assert img.dtype == np.uint8 and img.ndim == 3


def test_rejects_next_step_vector_env() -> None:
    with pytest.raises(ValueError, match="SAME_STEP"):
        ConsensusVecEnv(vector_env=GainTuningVectorEnv(2))
    ok = ConsensusVecEnv(vector_env=GainTuningVectorEnv(2, autoreset_mode=AutoresetMode.SAME_STEP))
    assert ok.num_envs == 2


def test_argument_order_agrees_with_shared_policy_vecenv() -> None:
    """(scenario, num_envs) like SharedPolicyVecEnv; the other order is refused."""
    import inspect

    from consensus_env.envs.shared_policy import SharedPolicyVecEnv

    for cls in (ConsensusVecEnv, SharedPolicyVecEnv):
        params = list(inspect.signature(cls).parameters)
        assert params[:2] == ["scenario", "num_envs"], cls
    new = ConsensusVecEnv("unknown_sigma", 3)
    assert new.num_envs == 3 and new.venv.scenario.name == "unknown_sigma"
    with pytest.raises(ValueError, match="num_envs"):
        ConsensusVecEnv(3, "unknown_sigma")
    with pytest.raises(TypeError, match="scenario"):
        ConsensusVecEnv(5)
    with pytest.raises(TypeError, match="scenario"):
        ConsensusVecEnv(3, 4)
