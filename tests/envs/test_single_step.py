"""The fused single-episode step against the general batched path, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import consensus_env  # noqa: F401  (registers the env)
from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.registration import GAIN_TUNING_ID
from consensus_env.envs.single_step import SingleEpisodeStep, unsupported

pytest.importorskip("numba")

CASES = [
    pytest.param({}, id="ring10"),
    pytest.param(
        {"reward": "log", "drift_weight": 0.3, "effort_weight": 0.01}, id="log-drift-effort"
    ),
    pytest.param({"reward_clip": 0.5, "effort_weight": 0.02}, id="reward-clip"),
    pytest.param(
        {"reward_clip": 1, "drift_weight": 1, "divergence_threshold": 30, "gain_high": 12},
        id="integer-parameters",
    ),
    pytest.param({"scenario": "hetero_ring10", "action_mode": "gain"}, id="hetero-gain-mode"),
    pytest.param({"scenario": "unknown_sigma"}, id="random-sigma"),
    pytest.param({"observation": "measurements", "coupling": "symmetric"}, id="measurements"),
    pytest.param({"state_dim": 2, "gain_mapping": "log", "gain_low": 0.05}, id="n2-log-map"),
    pytest.param(
        {"graph_params": {"num_agents": 90}, "horizon": 0.6, "sigma": 0.1}, id="ring90-long-sums"
    ),
    pytest.param({"gain_low": 40.0, "gain_high": 60.0, "sigma": 2.0}, id="diverges"),
    pytest.param(
        {"gain_low": 4.0, "gain_high": 12.0, "divergence_threshold": 3.0, "reward": "log"},
        id="threshold-log",
    ),
]


def _pair(kwargs: dict) -> tuple[GainTuningEnv, GainTuningEnv]:
    fused = GainTuningEnv(backend="numba", **kwargs)
    general = GainTuningEnv(backend="numba", **kwargs)
    assert fused._fast is not None, unsupported(fused.engine)
    general._fast = None  # the engine's batched reset/step
    return fused, general


def _actions(rng: np.random.Generator, steps: int, dim: int) -> list:
    """Out-of-range, boundary and in-range actions in several accepted forms."""
    acts: list = []
    for t in range(steps):
        a = rng.uniform(-1.6, 1.6, size=dim).astype(np.float32)
        if t % 7 == 3:
            a[:] = 1.0
        acts.append(a)
        if dim == 1 and t % 5 == 4:
            acts[-1] = float(a[0])  # a Python float takes the checked path
        if t % 6 == 5:
            acts[-1] = a.astype(np.float64)
    return acts


def _same_step(a: tuple, b: tuple) -> None:
    obs_a, r_a, term_a, trunc_a, info_a = a
    obs_b, r_b, term_b, trunc_b, info_b = b
    assert obs_a.dtype == obs_b.dtype == np.float32
    assert obs_a.tobytes() == obs_b.tobytes()
    assert type(r_a) is type(r_b) is float
    assert np.float64(r_a).tobytes() == np.float64(r_b).tobytes()
    assert (term_a, trunc_a) == (term_b, trunc_b)
    assert type(term_a) is type(trunc_a) is bool
    assert list(info_a) == list(info_b)
    for key in info_a:
        va, vb = info_a[key], info_b[key]
        assert type(va) is type(vb), key
        assert np.asarray(va).tobytes() == np.asarray(vb).tobytes(), key


def _same_engine(a: GainTuningEnv, b: GainTuningEnv) -> None:
    for name in (
        "state",
        "measurements",
        "avg0",
        "delta0_sq",
        "delta_sq",
        "drift_sq",
        "q0",
        "q_last",
        "log_ratio",
        "log_change",
        "log_nsr",
        "sigma",
        "noise_scale",
        "steps",
        "diverged",
    ):
        x, y = getattr(a.engine, name), getattr(b.engine, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name
    assert a.np_random.bit_generator.state == b.np_random.bit_generator.state


@pytest.mark.parametrize("kwargs", CASES)
def test_fused_step_equals_the_general_path_bit_for_bit(kwargs: dict) -> None:
    fused, general = _pair(kwargs)
    rng = np.random.default_rng(7)
    dim = fused.action_space.shape[0]
    ends = 0
    for episode in range(3):
        seed = 100 + episode if episode != 1 else None  # also continue the stream
        ra, rb = fused.reset(seed=seed), general.reset(seed=seed)
        _same_step((*ra[:1], 0.0, False, False, ra[1]), (*rb[:1], 0.0, False, False, rb[1]))
        _same_engine(fused, general)
        for a in _actions(rng, fused.scenario.max_steps, dim):
            sa, sb = fused.step(a), general.step(a)
            _same_step(sa, sb)
            _same_engine(fused, general)
            if sa[2] or sa[3]:
                ends += 1
                break
    assert ends == 3  # every episode ended (time limit or divergence)


def test_the_cases_cover_divergence_clipping_and_truncation() -> None:
    """The comparison above sees both episode ends and a clipped reward."""
    seen = set()
    for kwargs in ({"gain_low": 40.0, "gain_high": 60.0, "sigma": 2.0}, {}):
        env = GainTuningEnv(backend="numba", **kwargs)
        env.reset(seed=100)
        for a in _actions(np.random.default_rng(7), env.scenario.max_steps, 1):
            _, _, term, trunc, info = env.step(a)
            if term:
                seen.add("terminated")
                assert info["diverged"]
            if trunc:
                seen.add("truncated")
            if term or trunc:
                break
    env = GainTuningEnv(backend="numba", reward_clip=0.5, effort_weight=0.02)
    env.reset(seed=100)
    rewards = [env.step(np.ones(1, np.float32))[1] for _ in range(5)]
    assert min(rewards) == -0.5  # the clip bound was hit
    assert seen == {"terminated", "truncated"}


def test_through_gym_make_and_mixed_with_the_general_path() -> None:
    """gym.make's wrappers take the fused path; switching paths mid-episode changes nothing."""
    made = gym.make(GAIN_TUNING_ID, backend="numba")
    assert made.unwrapped._fast is not None
    ref = GainTuningEnv(backend="numba")
    ref._fast = None
    oa, _ = made.reset(seed=5)
    ob, _ = ref.reset(seed=5)
    assert oa.tobytes() == ob.tobytes()
    fast = made.unwrapped._fast
    for t in range(20):
        made.unwrapped._fast = None if t % 3 == 1 else fast
        a = np.array([0.1 * (t % 4) - 0.2], dtype=np.float32)
        _same_step(made.step(a), ref.step(a))


def test_fused_path_keeps_common_random_numbers() -> None:
    """The generator state after any action sequence is the same, and the general path's."""
    states = []
    for k in (-1.0, 0.3, 1.0, 5.0):
        env = GainTuningEnv(backend="numba", horizon=0.5)
        env.reset(seed=3)
        for _ in range(5):
            env.step(np.array([k], dtype=np.float32))
        states.append(env.np_random.bit_generator.state["state"])
    ref = GainTuningEnv(backend="numba", horizon=0.5)
    ref._fast = None
    ref.reset(seed=3)
    for _ in range(5):
        ref.step(np.array([0.0], dtype=np.float32))
    states.append(ref.np_random.bit_generator.state["state"])
    assert all(s == states[0] for s in states)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_fused_path_rejects_what_the_general_path_rejects(bad: float) -> None:
    env = GainTuningEnv(backend="numba")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([bad], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, dtype=np.float32))


def test_what_the_fused_path_does_not_cover_takes_the_general_path() -> None:
    # (numpy is no longer the default back end: it is named here)
    assert GainTuningEnv(backend="numpy")._fast is None  # numpy back end
    assert "backend 'numpy'" in unsupported(GainTuningEnv(backend="numpy").engine)
    for kwargs, why in [
        ({"action_mode": "matrix", "state_dim": 2}, "action_mode"),
        ({"scenario": "link_failure_ring10"}, "open-problem"),
        (
            {
                "graph": "random_regular",
                "graph_params": {"num_agents": 8, "degree": 3},
                "resample_graph": True,
            },
            "redrawn",
        ),
    ]:
        try:
            env = GainTuningEnv(backend="numba", **kwargs)
        except ValueError:  # the numba back end itself refuses it
            continue
        assert env._fast is None
        assert why in unsupported(env.engine)
        with pytest.raises(ValueError, match=why):
            SingleEpisodeStep(env.engine)


def test_fused_env_passes_the_gymnasium_checker_and_records_render_history() -> None:
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(GainTuningEnv(backend="numba"), skip_render_check=True)
    fused, general = _pair({"render_mode": "rgb_array", "horizon": 0.3})
    for env in (fused, general):
        env.reset(seed=1)
        for a in (0.2, -3.0, 0.7):
            env.step(np.array([a], dtype=np.float32))
    assert [len(h) for h in fused._history] == [len(h) for h in general._history] == [4, 4, 3]
    for hist_a, hist_b in zip(fused._history, general._history, strict=True):
        for u, v in zip(hist_a, hist_b, strict=True):
            assert np.asarray(u).tobytes() == np.asarray(v).tobytes()


def test_fused_env_pickles_mid_episode() -> None:
    import pickle

    env = GainTuningEnv(backend="numba")
    env.reset(seed=2)
    for _ in range(3):
        env.step(np.array([0.3], dtype=np.float32))
    twin = pickle.loads(pickle.dumps(env))
    assert twin._fast is not None and twin._fast.engine is twin.engine
    a = np.array([-0.4], dtype=np.float32)
    _same_step(env.step(a), twin.step(a))
