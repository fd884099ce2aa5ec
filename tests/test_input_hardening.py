"""Bad inputs of the simulator and the theory: a clear error or a documented value, never
a silent cast, a crash or a NaN.

Each case below once went wrong: a complex state lost its imaginary part, a
list ``drive`` raised AttributeError, ``batch = 0`` a reshape error, a state
that requires grad torch's autograd error; ``k_star`` divided by zero for
``sigma = 1e-200``; weights of ``1e308`` gave a NaN spectrum; the sparse
moments accepted fractional and negative step counts and leaked NaN.
"""

from __future__ import annotations

import numpy as np
import pytest

import consensus_env as ce
from consensus_env import theory
from consensus_env.exact.sparse import SparseEMMoments

NET = ce.make_network("ring", num_agents=10)
NOISE = ce.HomogeneousNoise(0.5, coupling="independent")


def _x(batch: int = 4) -> np.ndarray:
    return np.random.default_rng(0).standard_normal((batch, 10, 1))


def test_complex_states_are_refused_on_numpy_and_torch() -> None:
    import torch

    sde = ce.ConsensusSDE(NET, NOISE)
    with pytest.raises(TypeError, match="state must be real numbers, found dtype complex128"):
        sde.step(_x().astype(complex), dt=0.1, substeps=2, rngs=np.random.default_rng(0), gain=1)
    tsde = ce.ConsensusSDE(NET, NOISE, backend="torch")
    gens = tsde.generators(seed=0, count=1)
    xt = torch.from_numpy(_x())
    with pytest.raises(TypeError, match="state must be a real tensor"):
        tsde.step(xt.to(torch.complex128), dt=0.1, substeps=2, rngs=gens, gain=1.0)
    with pytest.raises(TypeError, match=r"requires grad.*detach"):
        tsde.step(xt.clone().requires_grad_(True), dt=0.1, substeps=2, rngs=gens, gain=1.0)


def test_drive_as_a_list_and_an_empty_batch() -> None:
    sde = ce.ConsensusSDE(NET, NOISE)
    rng = np.random.default_rng(0)
    x = _x(1)
    out = sde.step(x, dt=0.1, substeps=2, rngs=rng, gain=0.0, drive=np.ones((1, 10, 1)).tolist())
    ref = sde.step(
        x, dt=0.1, substeps=2, rngs=np.random.default_rng(0), gain=0.0, drive=np.ones((1, 10, 1))
    )
    np.testing.assert_array_equal(out.state, ref.state)
    with pytest.raises(ValueError, match="drive must be finite with the state's shape"):
        sde.step(x, dt=0.1, substeps=2, rngs=rng, gain=1.0, drive=[0.0] * 10)
    with pytest.raises(TypeError, match="drive must be real"):
        sde.step(x, dt=0.1, substeps=2, rngs=rng, gain=1.0, drive=np.ones((1, 10, 1)) * 1j)
    with pytest.raises(ValueError, match=r"at least one path \(batch >= 1\), found batch 0"):
        sde.step(np.zeros((0, 10, 1)), dt=0.1, substeps=2, rngs=rng, gain=1.0)


def test_k_star_of_a_tiny_sigma() -> None:
    for sigma in (1e-200, 1e-170):
        with pytest.raises(ValueError, match="past the float range"):
            theory.k_star(NET, ce.HomogeneousNoise(sigma))
    # Where it is representable it is the closed form, bit for bit.
    assert theory.k_star(NET, ce.HomogeneousNoise(1e-150)) == 10 / (2 * 9 * 1e-150**2)
    assert theory.k_star(NET, NOISE) == 10 / (2 * 9 * 0.5**2)
    assert theory.small_gain_bound(NET, ce.HomogeneousNoise(1e-200)) == np.inf


def test_weights_past_the_float_range_are_refused() -> None:
    w = 1e308
    a = np.array([[0, w, 0], [w, 0, w], [0, w, 0]])
    with pytest.raises(ValueError, match="adjacency weights are too large"):
        ce.make_network(a)
    w = 1e307  # 2 * degree = 4e307: fine, and exact
    spec = ce.make_network(np.array([[0, w, 0], [w, 0, w], [0, w, 0]])).spectrum()
    assert np.isfinite(spec.lambdaN) and spec.lambdaN == pytest.approx(3e307)


def test_sparse_moments_steps_and_overflow() -> None:
    m = SparseEMMoments(NET, NOISE, 0.01)
    for bad in (-5, 2.5, True, "3"):
        with pytest.raises(ValueError, match="steps must be a whole number"):
            m.moments(1.0, bad)
    msd, drift = m.moments(1e6, 200)
    assert not np.isnan(msd).any() and not np.isnan(drift).any()
    assert msd[-1] == np.inf and drift[-1] == np.inf and len(msd) == 201
    exact, _ = m.moments(1.0, 3)
    np.testing.assert_array_equal(m.moments(1.0, 3.0)[0], exact)
    with pytest.raises(ValueError, match="x0 must be finite"):
        m.cost(1.0, 10, x0=np.full((10, 1), np.nan))
    for name in ("terminal_weight", "consensus_weight", "gain_penalty"):
        with pytest.raises(ValueError, match=f"{name} must be a finite number"):
            m.cost(1.0, 10, **{name: float("nan")})


def test_lyapunov_burn_in_that_leaves_nothing_to_average() -> None:
    from consensus_env.sim.lyapunov import sample_lyapunov_exponent

    with pytest.raises(ValueError, match="leaves none of the 2 in horizon"):
        sample_lyapunov_exponent(NET, NOISE, 1.0, horizon=1, interval=0.5, burn_in=0.9, paths=4)
    est = sample_lyapunov_exponent(
        NET, NOISE, 1.0, horizon=1, interval=0.5, burn_in=0.4, paths=4, check_step=False
    )
    assert np.isfinite(est.exponent)


def test_scenario_numbers_past_the_float_range() -> None:
    from consensus_env.scenario.spec import resolve_scenario

    huge = int("9" * 400)
    with pytest.raises(ValueError, match=r"graph_params num_agents.*at most 18 digits.*400"):
        resolve_scenario({"preset": "ring10", "graph_params": {"num_agents": huge}})
    with pytest.raises(ValueError, match="at most 1000000 agents"):
        resolve_scenario({"preset": "ring10", "graph_params": {"num_agents": 10**7}})
    with pytest.raises(ValueError, match=r"'sigma'.*an integer of 400 digits"):
        resolve_scenario("ring10", sigma=huge)
    with pytest.raises(ValueError, match=r"'init_scale': expected a number <= 1e\+100"):
        resolve_scenario("ring10", init_scale=1e200)


def test_a_large_init_scale_keeps_the_env_finite() -> None:
    from consensus_env.envs.gain_tuning import GainTuningEnv

    env = GainTuningEnv("ring10", init_scale=1e100, horizon=0.5)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert np.isfinite(info["delta_sq"]).all() and np.isfinite(reward)
