"""Env boundaries: no step without reset, no step past the end, no scrambled actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from consensus_env.envs.gain_tuning import GainTuningEnv
from consensus_env.envs.parallel import NoisyConsensusParallelEnv
from consensus_env.envs.vector import GainTuningVectorEnv

SHORT = {"horizon": 0.5, "substeps": 2}


def test_step_before_reset_raises_everywhere() -> None:
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        GainTuningEnv("ring10", **SHORT).step(np.zeros(1, np.float32))
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        GainTuningVectorEnv(3, "ring10", **SHORT).step(np.zeros((3, 1), np.float32))
    env = NoisyConsensusParallelEnv("hetero_ring10", **SHORT)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(1, np.float32) for a in env.possible_agents})


def test_no_step_after_truncation_or_termination() -> None:
    env = GainTuningEnv("ring10", **SHORT)
    env.reset(seed=0)
    trunc = False
    for _ in range(env.scenario.max_steps):
        *_, term, trunc, _ = env.step(np.zeros(1, np.float32))
    assert trunc and not term
    with pytest.raises(gym.error.ResetNeeded, match="truncated"):
        env.step(np.zeros(1, np.float32))
    env = GainTuningEnv("ring10", gain_high=1e6, **SHORT)
    env.reset(seed=0)
    *_, term, _, info = env.step(np.ones(1, np.float32))
    assert term and info["diverged"]
    with pytest.raises(gym.error.ResetNeeded, match="terminated"):
        env.step(np.ones(1, np.float32))
    env.reset(seed=1)  # a reset makes it usable again
    env.step(np.zeros(1, np.float32))


def test_actions_of_the_right_size_but_wrong_shape_are_refused() -> None:
    venv = GainTuningVectorEnv(3, "ring10", action_mode="matrix", state_dim=2, **SHORT)
    venv.reset(seed=0)
    dim = venv.single_action_space.shape[0]
    assert dim == 4
    with pytest.raises(ValueError, match=r"shape \(3, 4\), found shape \(4, 3\)"):
        venv.step(np.zeros((dim, 3), np.float32))  # transposed: used to scramble gains
    venv.step(np.zeros((3, dim), np.float32))
    env = GainTuningEnv("ring10", **SHORT)
    env.reset(seed=0)
    env.step(0.5)  # a scalar for a one-dimensional action is fine
    env.step(np.array([[0.5]]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, 1, 1)))


@pytest.mark.parametrize(
    ("action", "error", "message"),
    [
        (np.array([0.5 + 1j]), TypeError, "complex"),
        (None, TypeError, "real number"),
        ("0.5", TypeError, "real number"),
        (np.array([np.nan]), ValueError, "finite"),
    ],
)
def test_non_real_actions_are_refused(action, error, message: str) -> None:
    env = GainTuningEnv("ring10", **SHORT)
    env.reset(seed=0)
    with pytest.raises(error, match=message):
        env.step(action)


def _same_obs(a: object, b: object) -> bool:
    if isinstance(a, dict):
        return all(np.array_equal(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


def test_unknown_reset_options_warn_once_and_are_ignored_everywhere() -> None:
    """Gymnasium's convention: an unknown option is ignored (here with a warning naming it)."""
    import warnings

    from consensus_env.envs.sb3 import ConsensusVecEnv
    from consensus_env.envs.shared_policy import SharedPolicyVecEnv

    bad = {"garbage": 1}
    cases = [
        (
            lambda: GainTuningEnv("ring10", **SHORT),
            r"GainTuning-v0 reset\(options=\.\.\.\): ignoring unknown option\(s\) 'garbage'; "
            r"it accepts none",
        ),
        (
            lambda: GainTuningVectorEnv(2, "ring10", **SHORT),
            r"'garbage'; accepted: \['reset_mask'\]",
        ),
        (
            lambda: NoisyConsensusParallelEnv("hetero_ring10", **SHORT),
            r"NoisyConsensus-v0 reset.*'garbage'; it accepts none",
        ),
    ]
    for make, msg in cases:
        env, twin = make(), make()
        with pytest.warns(UserWarning, match=msg):
            obs, _ = env.reset(seed=0, options=bad)
        ref, _ = twin.reset(seed=0)
        assert _same_obs(obs, ref)  # ignored: the same episode as without it
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once per key and env
            env.reset(seed=0, options=bad)
        with pytest.warns(UserWarning, match="'other'"):  # a new key warns again
            env.reset(seed=0, options={"other": 2, "garbage": 1})
    with pytest.raises(TypeError, match="options must be a dict or None, found list"):
        GainTuningEnv("ring10", **SHORT).reset(seed=0, options=["garbage"])
    for make_venv in (
        lambda: ConsensusVecEnv("ring10", 2, **SHORT),
        lambda: SharedPolicyVecEnv("hetero_ring10", 2, **SHORT),
    ):
        venv, twin = make_venv(), make_venv()
        venv.seed(0)
        twin.seed(0)
        venv.set_options(bad)
        with pytest.warns(UserWarning, match=r"unknown option.*'garbage'"):
            obs = venv.reset()
        assert np.array_equal(obs, twin.reset())
    # The accepted forms stay silent.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        GainTuningEnv("ring10", **SHORT).reset(seed=0, options={})
        NoisyConsensusParallelEnv("hetero_ring10", **SHORT).reset(seed=0, options=None)


def test_function_noise_cannot_corrupt_the_state() -> None:
    from consensus_env.model.network import make_network
    from consensus_env.model.noise import FunctionNoise
    from consensus_env.sim.dynamics import simulate

    def in_place(rel: np.ndarray) -> np.ndarray:
        np.multiply(rel, 0.1, out=rel)
        return rel

    net = make_network("ring", num_agents=5)
    with pytest.raises(ValueError, match="read-only"):
        simulate(net, FunctionNoise(in_place, 0.5), 0.5, paths=4, horizon=0.1)
    ok = simulate(net, FunctionNoise(lambda r: 0.1 * r, 0.5), 0.5, paths=4, horizon=0.1)
    assert np.all(np.isfinite(ok.msd))


def test_simulate_refuses_a_gain_that_is_per_path_or_per_agent() -> None:
    from consensus_env.model.network import make_network
    from consensus_env.model.noise import HomogeneousNoise
    from consensus_env.sim.dynamics import simulate

    net, noise = make_network("ring", num_agents=6), HomogeneousNoise(0.5)
    k = np.linspace(0.5, 1.5, 6)
    with pytest.raises(ValueError, match="ambiguous"):
        simulate(net, noise, k, paths=6, horizon=0.1)
    per_agent = simulate(net, noise, np.broadcast_to(k, (6, 6)), paths=6, horizon=0.1)
    per_path = simulate(net, noise, np.linspace(0.5, 1.5, 7), paths=7, horizon=0.1)
    assert np.all(np.isfinite(per_agent.msd)) and np.all(np.isfinite(per_path.msd))


@pytest.mark.parametrize("dt", [np.inf, np.nan, 0.0, -1.0])
def test_integrator_refuses_a_non_finite_interval(dt: float) -> None:
    from consensus_env.model.network import make_network
    from consensus_env.model.noise import HomogeneousNoise
    from consensus_env.sim.dynamics import ConsensusSDE

    sde = ConsensusSDE(make_network("ring", num_agents=5), HomogeneousNoise(0.5), 1)
    x = np.random.default_rng(0).standard_normal((2, 5, 1))
    with pytest.raises(ValueError, match="dt must be > 0 and finite"):
        sde.step(x, dt, 4, np.random.default_rng(0), gain=0.5)
