"""``GainTuning-v0`` made with no back end: the fused numba step where it serves,
else the general numpy path, bit for bit the env of the back end it names."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import consensus_env  # noqa: F401  (registers the env)
from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.registration import GAIN_TUNING_ID
from consensus_env.envs.vector import GainTuningVectorEnv

pytest.importorskip("numba")


def _rollout(env, seed: int, steps: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [obs.tobytes(), np.float64(info["delta_sq"]).tobytes()]
    dim = env.action_space.shape[0]
    for _ in range(steps):
        a = rng.uniform(-1.2, 1.2, dim).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out += [obs.tobytes(), np.float64(r).tobytes(), bytes([term, trunc])]
        out.append(np.float64(info["delta_sq"]).tobytes())
        if term or trunc:
            obs, info = env.reset()
            out.append(obs.tobytes())
    return out


@pytest.mark.parametrize(
    ("kwargs", "taken"),
    [
        ({}, "numba"),
        ({"scenario": "hetero_ring10", "action_mode": "gain"}, "numba"),
        ({"observation": "measurements", "horizon": 0.3}, "numba"),
        ({"action_mode": "matrix", "state_dim": 2}, "numpy"),
        ({"scenario": "link_failure_ring10"}, "numpy"),
        ({"noise": "matrix", "state_dim": 2, "sigma_matrix": [[0.5, 0.1], [0.0, 0.4]]}, "numpy"),
    ],
)
def test_default_backend_is_the_named_one_bit_for_bit(kwargs: dict, taken: str) -> None:
    try:
        made = gym.make(GAIN_TUNING_ID, **kwargs)
    except ValueError as exc:  # a scenario field this build does not know
        pytest.skip(str(exc))
    env = made.unwrapped
    assert env.backend == taken
    assert (env._fast is not None) == (taken == "numba")
    assert (env.backend_reason is None) == (taken == "numba")
    named = GainTuningEnv(backend=taken, **kwargs)
    assert _rollout(made, 3, 25) == _rollout(named, 3, 25)


def test_vector_env_takes_the_single_env_back_end() -> None:
    assert GainTuningVectorEnv(3).backend == GainTuningEnv().backend == "numba"
    assert GainTuningVectorEnv(3, action_mode="matrix", state_dim=2).backend == "numpy"
    venv = GainTuningVectorEnv(2, horizon=0.3)
    obs, _ = venv.reset(seed=5)
    np.testing.assert_array_equal(obs[1], GainTuningEnv(horizon=0.3).reset(seed=6)[0])


def test_explicit_backend_is_kept() -> None:
    env = GainTuningEnv(backend="numpy")
    assert env.backend == "numpy" and env._fast is None
    assert "numpy" in env.backend_reason
