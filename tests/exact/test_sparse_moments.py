"""Sparse exact EM moments and optimisers against the dense engine and finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.exact.dense import MomentEngine
from consensus_env.exact.sparse import SparseEMMoments
from consensus_env.model.network import make_network
from consensus_env.model.noise import ChannelNoise, HomogeneousNoise, MatrixNoise


def _hetero(net, coupling: str, seed: int = 0):
    sig = np.random.default_rng(seed).uniform(0.2, 0.7, net.num_channels)
    if coupling == "symmetric":
        sig = 0.5 * (sig + sig[net.reverse_channels()])
    return ChannelNoise(sig, coupling)


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_recursion_matches_the_dense_engine_with_per_agent_gains(coupling) -> None:
    net = make_network("random_regular", num_agents=8, degree=3, seed=1)
    noise = _hetero(net, coupling)
    h, steps = 0.05, 12
    k = np.random.default_rng(2).uniform(0.3, 1.5, net.num_agents)
    x0 = np.random.default_rng(3).standard_normal((net.num_agents, 1))
    eng = MomentEngine(net, noise, 1)
    dense, q_dense = eng.em_propagate(eng.gains(k), eng.initial_moment(x0), h, steps)
    big = SparseEMMoments(net, noise, h)
    msd, drift = big.moments(k, steps, x0)
    np.testing.assert_allclose(msd, dense.msd, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(drift, dense.drift_ms, rtol=1e-10, atol=1e-14)
    q = big.initial_moment(x0)
    for _ in range(steps):
        q = big.step(q, k)
    np.testing.assert_allclose(q, q_dense, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_adjoint_gradient_matches_finite_differences(coupling) -> None:
    net = make_network("random_regular", num_agents=10, degree=4, seed=0)
    big = SparseEMMoments(net, _hetero(net, coupling, 5), 0.05)
    k = np.random.default_rng(4).uniform(0.4, 1.2, net.num_agents)
    kw = dict(terminal_weight=2.0, consensus_weight=3.0, gain_penalty=0.1)
    val, grad = big.cost(k, 20, **kw)
    eps = 1e-6
    fd = np.empty_like(k)
    for i in range(k.size):
        up, dn = k.copy(), k.copy()
        up[i] += eps
        dn[i] -= eps
        fd[i] = (
            big.cost(up, 20, gradient=False, **kw)[0] - big.cost(dn, 20, gradient=False, **kw)[0]
        ) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)
    # the cost itself: the left-point sum of E||delta_t||^2 plus the terminal terms
    msd, drift = big.moments(k, 20)
    expect = (
        0.05 * msd[:-1].sum() + 2.0 * msd[-1] + 3.0 * drift[-1] + 0.1 * 0.05 * 20 * np.mean(k**2)
    )
    assert val == pytest.approx(expect, rel=1e-12)


def test_optimisers_beat_their_neighbours() -> None:
    net = make_network("ring", num_agents=8)
    sig = np.linspace(0.2, 0.8, net.num_channels)
    big = SparseEMMoments(net, ChannelNoise(sig), 0.05)
    const = big.optimal_constant_gain(40, terminal_weight=1.0)
    grid = np.linspace(0.5 * const.gain, 1.5 * const.gain, 21)
    vals = [big.cost(g, 40, gradient=False, terminal_weight=1.0)[0] for g in grid]
    assert const.value <= min(vals) + 1e-12
    agents = big.optimal_agent_gains(40, terminal_weight=1.0)
    assert agents.value <= const.value
    # heterogeneous noise: per-agent gains differ and do strictly better
    assert np.ptp(agents.gain) > 1e-3 and agents.value < const.value * (1 - 1e-6)
    _, grad = big.cost(agents.gain, 40, terminal_weight=1.0)
    lo, hi = big.default_bounds()
    free = (agents.gain > lo + 1e-6) & (agents.gain < hi - 1e-6)
    assert np.abs(grad[free]).max() < 1e-4 * max(1.0, abs(agents.value))


def test_bad_inputs_rejected() -> None:
    net = make_network("ring", num_agents=4)
    with pytest.raises(TypeError, match="scalar intensities"):
        SparseEMMoments(net, MatrixNoise(np.zeros((net.num_channels, 1, 1))), 0.1)
    with pytest.raises(ValueError, match="h must be finite"):
        SparseEMMoments(net, HomogeneousNoise(0.3), 0.0)
    big = SparseEMMoments(net, HomogeneousNoise(0.3), 0.1)
    with pytest.raises(ValueError, match="gain must be finite"):
        big.cost(np.ones(3), 5)
    with pytest.raises(ValueError, match="steps must be"):
        big.cost(1.0, 0)


def test_schedule_cost_and_gradient_match_the_dense_engine_and_finite_differences() -> None:
    net = make_network("random_regular", num_agents=8, degree=3, seed=2)
    noise = _hetero(net, "independent", 3)
    h, steps = 0.05, 12
    sched = np.random.default_rng(6).uniform(0.3, 1.4, (3, net.num_agents))
    eng = MomentEngine(net, noise, 1)
    q = eng.initial_moment(None)
    msd = []
    for k in sched:
        mom, q = eng.em_propagate(eng.gains(k), q, h, steps // 3)
        msd.extend(mom.msd[:-1])
    big = SparseEMMoments(net, noise, h)
    val, grad = big.cost(sched, steps, terminal_weight=1.5, gain_penalty=0.2)
    expect = h * np.sum(msd) + 1.5 * mom.msd[-1] + 0.2 * h * 4 * np.sum(np.mean(sched**2, 1))
    assert val == pytest.approx(expect, rel=1e-12)
    assert grad.shape == sched.shape
    eps = 1e-6
    for s, i in [(0, 0), (1, 3), (2, 7), (2, 1)]:
        up, dn = sched.copy(), sched.copy()
        up[s, i] += eps
        dn[s, i] -= eps
        kw = dict(terminal_weight=1.5, gain_penalty=0.2, gradient=False)
        fd = (big.cost(up, steps, **kw)[0] - big.cost(dn, steps, **kw)[0]) / (2 * eps)
        assert grad[s, i] == pytest.approx(fd, rel=1e-6, abs=1e-8)
    with pytest.raises(ValueError, match="segments dividing steps"):
        big.cost(sched, 13)


def test_optimal_schedule_is_no_worse_than_the_best_constant_gain() -> None:
    net = make_network("ring", num_agents=6)
    big = SparseEMMoments(net, HomogeneousNoise(0.4), 0.05)
    const = big.optimal_constant_gain(40, terminal_weight=5.0)
    sched = big.optimal_schedule(40, 4, terminal_weight=5.0)
    assert sched.gain.shape == (4,)
    assert sched.value <= const.value + 1e-12
    # a time-varying schedule does strictly better on a finite horizon with a terminal weight
    assert sched.value < const.value * (1 - 1e-6)
