"""Vector-env contracts: SB3's ``VecEnv`` ``indices`` and Gymnasium's ``make_vec``.

The oracle for ``ConsensusVecEnv`` is SB3's own ``DummyVecEnv`` over the
single env: sub-env ``i`` seeded ``s`` is the single env seeded ``s``, so
every per-index call must give what ``DummyVecEnv`` gives, bit for bit, and
leave the other sub-envs alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers import RecordEpisodeStatistics
from gymnasium.wrappers.vector import RecordEpisodeStatistics as VecRecordEpisodeStatistics
from stable_baselines3.common.vec_env import DummyVecEnv

import consensus_env  # noqa: F401  (registers the Gymnasium id)
from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.registration import GAIN_TUNING_ID as ENV_ID
from consensus_env.envs.sb3 import ConsensusVecEnv
from consensus_env.envs.vector import GainTuningVectorEnv

KW = {"scenario": "unknown_sigma", "horizon": 1.0}


def _pair(n: int = 4) -> tuple[ConsensusVecEnv, DummyVecEnv]:
    ours = ConsensusVecEnv(num_envs=n, **KW)
    ref = DummyVecEnv([lambda: GainTuningEnv(**KW) for _ in range(n)])
    for v in (ours, ref):
        v.seed(10)
        v.reset()
    return ours, ref


def _step_both(ours: ConsensusVecEnv, ref: DummyVecEnv, k: int, rng: np.random.Generator):
    for _ in range(k):
        a = rng.uniform(-1, 1, (ours.num_envs, *ours.action_space.shape)).astype(np.float32)
        o1 = ours.step(a)[0]
        o2 = ref.step(a)[0]
        np.testing.assert_array_equal(o1, o2)
    return o1


def test_env_method_reset_acts_on_the_selected_sub_envs_only() -> None:
    ours, ref = _pair()
    rng = np.random.default_rng(0)
    _step_both(ours, ref, 3, rng)
    before = ours.venv.engine.state.copy()
    got = ours.env_method("reset", seed=7, indices=[1, 3])
    want = ref.env_method("reset", seed=7, indices=[1, 3])
    assert len(got) == len(want) == 2
    for (o1, i1), (o2, i2) in zip(got, want, strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert i1.keys() == i2.keys()
        for key in i1:
            np.testing.assert_array_equal(i1[key], i2[key])
    after = ours.venv.engine.state
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])  # untouched
    assert not np.array_equal(after[1], before[1])
    # The streams continue in lockstep with DummyVecEnv after the partial reset.
    _step_both(ours, ref, 12, rng)  # crosses episode ends and autoresets


def test_env_method_reset_without_seed_continues_each_generator() -> None:
    ours, ref = _pair(3)
    got = ours.env_method("reset", indices=0)
    want = ref.env_method("reset", indices=0)
    np.testing.assert_array_equal(got[0][0], want[0][0])
    _step_both(ours, ref, 4, np.random.default_rng(1))


def test_env_method_render_and_refusals() -> None:
    venv = ConsensusVecEnv("ring10", 3, render_mode="rgb_array", horizon=0.3)
    venv.reset()
    frames = venv.env_method("render", indices=[2])
    assert len(frames) == 1 and frames[0].ndim == 3
    assert venv.env_method("get_wrapper_attr", "render_mode", indices=[0, 1]) == [
        "rgb_array",
        "rgb_array",
    ]
    # A method of the shared engine would act on every sub-env: refused for a subset.
    with pytest.raises(ValueError, match="all indices"):
        venv.env_method("close", indices=[0])
    with pytest.raises(IndexError, match="indices"):
        venv.get_attr("render_mode", indices=[3])


def test_set_attr_per_sub_env() -> None:
    ours, ref = _pair(3)
    for v in (ours, ref):
        v.set_attr("level", 1)
        v.set_attr("level", 5, indices=[2])
    assert ours.get_attr("level") == ref.get_attr("level") == [1, 1, 5]
    gen = np.random.default_rng(123)
    ours.set_attr("np_random", gen, indices=1)
    assert ours.get_attr("np_random", 1)[0] is gen
    assert ours.get_attr("np_random", 0)[0] is not gen
    with pytest.raises(TypeError, match="np_random"):
        ours.set_attr("np_random", 3, indices=1)
    with pytest.raises(ValueError, match="all indices"):
        ours.set_attr("scenario", ours.venv.scenario, indices=[0])
    with pytest.raises(ValueError, match="read-only"):
        ours.set_attr("sigma", 0.3)


# ------------------------------------------------------------ make_vec
def test_make_vec_default_is_the_native_vector_env() -> None:
    envs = gym.make_vec(ENV_ID, num_envs=2)
    assert isinstance(envs, GainTuningVectorEnv)
    # Autoreset mode through the env's own keyword (native mode).
    envs = gym.make_vec(ENV_ID, num_envs=2, autoreset_mode=AutoresetMode.SAME_STEP)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP


def test_make_vec_wrappers_and_vector_kwargs_follow_gymnasium() -> None:
    """Gymnasium's rule, as for its own ``CartPole-v1`` (which also registers a
    ``vector_entry_point``): with no mode the vector entry point is used, and
    ``wrappers`` / ``vector_kwargs`` belong to the ``sync`` and ``async`` modes."""
    for env_id in ("CartPole-v1", ENV_ID):
        with pytest.raises(gym.error.Error, match="wrappers"):
            gym.make_vec(env_id, num_envs=2, wrappers=[RecordEpisodeStatistics])
    envs = gym.make_vec(
        ENV_ID,
        num_envs=2,
        vectorization_mode="sync",
        wrappers=[RecordEpisodeStatistics],
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        horizon=0.3,
    )
    assert isinstance(envs, SyncVectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    envs.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, info = envs.step(envs.action_space.sample())
    assert np.all(term | trunc)
    assert "episode" in info["final_info"]  # the wrapper ran on each sub-env
    # The native env takes Gymnasium's vector wrappers instead.
    native = VecRecordEpisodeStatistics(gym.make_vec(ENV_ID, num_envs=2, horizon=0.3))
    native.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, info = native.step(native.action_space.sample())
    assert "episode" in info and info["_episode"].all()
