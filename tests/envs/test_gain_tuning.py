"""GainTuning-v0: API conformance, determinism, actions, rewards, episode ends."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import consensus_env  # noqa: F401  (registers the env)
from consensus_env.envs.gain_tuning import GainTuningEnv, gain_matrix_from_action
from consensus_env.envs.registration import GAIN_TUNING_ID
from consensus_env.envs.vector import GainTuningVectorEnv

SHORT = {"horizon": 1.0}


def rollout(env: gym.Env, seed: int, actions: np.ndarray) -> list[tuple]:
    out = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
    return out


def same(a: list[tuple], b: list[tuple]) -> bool:
    for ta, tb in zip(a, b, strict=True):
        for xa, xb in zip(ta, tb, strict=True):
            if isinstance(xa, dict):
                if xa.keys() != xb.keys():
                    return False
                if not all(np.array_equal(xa[k], xb[k]) for k in xa):
                    return False
            elif not np.array_equal(xa, xb):
                return False
    return True


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"observation": "measurements"},
        {"action_mode": "matrix", "state_dim": 2},
        {"scenario": "hetero_ring10"},
        {"scenario": "unknown_sigma", "render_mode": "rgb_array", "horizon": 0.3},
    ],
)
def test_gymnasium_check_env_without_warnings(kwargs: dict) -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make(GAIN_TUNING_ID, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("kwargs", [{}, {"observation": "measurements"}])
def test_sb3_check_env_without_warnings(kwargs: dict) -> None:
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(GainTuningEnv(**kwargs), warn=True)


def test_registration_make_and_make_vec() -> None:
    env = gym.make(GAIN_TUNING_ID, scenario="ring10", sigma=0.7)
    assert env.spec is not None and env.spec.id == GAIN_TUNING_ID
    assert env.unwrapped.scenario.sigma == 0.7
    assert env.observation_space.dtype == np.float32
    assert env.action_space.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    envs = gym.make_vec(GAIN_TUNING_ID, num_envs=3, sigma=0.7)
    assert isinstance(envs, GainTuningVectorEnv)
    assert envs.scenario.sigma == 0.7
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (3, *env.observation_space.shape)


def test_seeded_copies_are_deterministic_and_seeds_matter() -> None:
    acts = np.random.default_rng(1).uniform(-1, 1, (40, 1)).astype(np.float32)
    a = rollout(GainTuningEnv(), 11, acts)
    b = rollout(GainTuningEnv(), 11, acts)
    c = rollout(GainTuningEnv(), 12, acts)
    assert same(a, b)
    assert not same(a, c)


def test_random_draws_do_not_depend_on_the_action() -> None:
    """Common random numbers: same generator state after any action sequence."""
    states = []
    for k in (-1.0, 0.3, 1.0):
        env = GainTuningEnv(**SHORT)
        env.reset(seed=3)
        for _ in range(5):
            env.step(np.array([k], dtype=np.float32))
        states.append(env.np_random.bit_generator.state["state"])
    assert states[0] == states[1] == states[2]


def test_rewards_follow_their_definitions() -> None:
    acts = np.full((10, 1), 0.2, dtype=np.float32)
    ms = rollout(GainTuningEnv(**SHORT), 5, acts)
    lg = rollout(GainTuningEnv(reward="log", **SHORT), 5, acts)
    d0 = ms[0][1]["delta_sq"]
    prev = d0
    for (_, r_ms, _, _, info), (_, r_log, _, _, info_log) in zip(ms[1:], lg[1:], strict=True):
        assert isinstance(r_ms, float) and isinstance(r_log, float)
        assert info["delta_sq"] == info_log["delta_sq"]  # same noise, same gain
        assert r_ms == pytest.approx(-info["delta_sq"] / d0, rel=1e-12)
        assert r_log == pytest.approx(-0.5 * np.log(info["delta_sq"] / prev), rel=1e-9)
        prev = info["delta_sq"]
    # reward_clip bounds every reward
    clipped = rollout(GainTuningEnv(reward_clip=0.5, sigma=3.0, **SHORT), 5, acts)
    assert all(-0.5 <= step[1] <= 0.5 for step in clipped[1:])


def test_observation_is_built_from_measurements() -> None:
    env = GainTuningEnv(observation="measurements")
    obs, _ = env.reset(seed=0)
    eng = env.engine
    e, n = eng.network.num_channels, eng.state_dim
    assert obs.shape == (e * n + 2,)
    expected = (eng.measurements.reshape(-1) / np.sqrt(eng.q0[0])).astype(np.float32)
    np.testing.assert_array_equal(obs[: e * n], expected)
    assert obs[e * n] == 0.0
    # features: log(q/q0) starts at zero, last action at zero, time fraction at zero
    env = GainTuningEnv()
    obs, info = env.reset(seed=0)
    assert obs[0] == obs[1] == obs[2] == obs[4] == 0.0
    assert "sigma" in info and info["sigma"] == 0.5


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad: float) -> None:
    env = GainTuningEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([bad], dtype=np.float32))


def test_wrong_action_shape_raises() -> None:
    env = GainTuningEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize(("raw", "edge"), [(5.0, 1.0), (-7.0, -1.0)])
def test_out_of_range_actions_are_clipped(raw: float, edge: float) -> None:
    a = rollout(GainTuningEnv(), 4, np.full((3, 1), raw, dtype=np.float32))
    b = rollout(GainTuningEnv(), 4, np.full((3, 1), edge, dtype=np.float32))
    assert same(a, b)
    lo, hi = GainTuningEnv().scenario.gain_range
    assert a[1][4]["gain"] == (hi if edge > 0 else lo)
    assert a[1][0][-1] == edge  # the observation reports the clipped action


def test_matrix_mode_mapping_and_diagonal_equals_scalar() -> None:
    kw = {"state_dim": 2, **SHORT}
    sc_env = GainTuningEnv(**kw)
    mat_env = GainTuningEnv(action_mode="matrix", **kw)
    assert mat_env.action_space.shape == (4,)
    acts = np.random.default_rng(0).uniform(-1, 1, 6)
    sc_out = rollout(sc_env, 9, acts[:, None].astype(np.float32))
    mat_acts = np.stack([acts, np.zeros(6), np.zeros(6), acts], axis=1).astype(np.float32)
    mat_out = rollout(mat_env, 9, mat_acts)
    for s, m in zip(sc_out[1:], mat_out[1:], strict=True):
        assert s[1] == m[1] and s[4]["delta_sq"] == m[4]["delta_sq"]
        np.testing.assert_array_equal(m[4]["gain"], s[4]["gain"] * np.eye(2))
    scen = mat_env.scenario
    lo, hi = scen.gain_range
    k = gain_matrix_from_action(scen, np.array([-1.0, 0.5, -2.0, 1.0]))
    np.testing.assert_allclose(k, [[lo, 0.5 * (hi - lo) / 2], [-(hi - lo) / 2, hi]])


def test_per_agent_gain_mode() -> None:
    env = GainTuningEnv(scenario="hetero_ring10")
    assert env.action_space.shape == (10,)
    env.reset(seed=0)
    a = np.linspace(-1, 1, 10).astype(np.float32)
    info = env.step(a)[4]
    np.testing.assert_allclose(info["gain"], env.scenario.gain_from_action(a))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gain_low": -5.0, "gain_high": -4.0},
        {"gain_low": 40.0, "gain_high": 60.0, "sigma": 2.0},
    ],
)
def test_divergence_terminates_with_finite_output(kwargs: dict) -> None:
    env = GainTuningEnv(**kwargs)
    env.reset(seed=0)
    for _ in range(env.scenario.max_steps):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert env.observation_space.contains(obs)
        if terminated:
            break
    assert terminated and not truncated and info["diverged"], "no divergence within the episode"


def test_time_limit_truncates() -> None:
    env = GainTuningEnv(horizon=0.5, control_interval=0.1)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, dtype=np.float32))[2:4] for _ in range(5)]
    assert flags[:-1] == [(False, False)] * 4
    assert flags[-1] == (False, True)


def test_render_rgb_array_and_none() -> None:
    env = GainTuningEnv(render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env = GainTuningEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render"):
        assert env.render() is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigmaa": 0.5}, "unknown environment argument"),
        ({"sigma": -1.0}, "sigma"),
        ({"action_mode": "control"}, "PettingZoo"),
        ({"render_mode": "ansi"}, "render_mode"),
        ({"scenario": "no_such_preset"}, "preset"),
    ],
)
def test_bad_arguments_are_rejected(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GainTuningEnv(**kwargs)


def test_reset_warns_on_unknown_options() -> None:
    with pytest.warns(UserWarning, match=r"ignoring unknown option\(s\) 'x'"):
        GainTuningEnv().reset(seed=0, options={"x": 1})
