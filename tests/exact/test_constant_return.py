"""The constant-gain route to (R): one interval matrix, and the exact adjoint gradient."""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_env.exact import dense as mom
from consensus_env.exact.returns import (
    ChannelIntervalOperators,
    constant_return,
    operator_return,
)
from consensus_env.exact.schedule_gradient import em_sequence_cost
from consensus_env.model.network import make_network
from consensus_env.model.noise import ChannelNoise

H, SUBSTEPS, STEPS = 0.02, 5, 12


def _case(n_agents: int, n: int, seed: int):
    net = make_network("ring", num_agents=n_agents)
    rng = np.random.default_rng(seed)
    ops = ChannelIntervalOperators(net, n, H, SUBSTEPS)
    eng = ops.engine
    w_msd, w_drift = eng.readouts()
    q0 = eng.initial_moment().ravel()
    return net, rng, ops, q0, w_msd + 0.5 * w_drift


@pytest.mark.parametrize(("n_agents", "n"), [(4, 1), (5, 1), (6, 1), (4, 2)])
def test_constant_return_is_the_schedule_return_bit_for_bit(n_agents: int, n: int) -> None:
    net, rng, ops, q0, w = _case(n_agents, n, 1)
    s2 = rng.uniform(0.05, 0.6, net.num_channels)
    k = rng.uniform(0.2, 3.0, n_agents)
    old = operator_return(q0, w, [k] * STEPS, lambda g: ops(g, s2))
    assert constant_return(q0, w, ops(k, s2), STEPS) == old


@pytest.mark.parametrize(("n_agents", "n"), [(4, 1), (5, 1), (6, 1), (4, 2)])
def test_constant_cost_is_the_schedule_return_and_the_adjoint_gradient(
    n_agents: int, n: int
) -> None:
    net, rng, ops, q0, w = _case(n_agents, n, 2)
    # Alternate two channel intensities: the kept noise part follows sigma^2.
    draws = [rng.uniform(0.05, 0.6, net.num_channels) for _ in range(2)]
    for s2 in [*draws, draws[0]]:
        k = rng.uniform(0.2, 3.0, n_agents)
        cost, grad = ops.constant_cost(k, s2, q0, w, STEPS)
        ref = -operator_return(q0, w, [k] * STEPS, lambda g, s2=s2: ops(g, s2))
        assert cost == pytest.approx(ref, rel=1e-12)
        # The same gradient from the per-step adjoint of the engine at this sigma
        # (summed over the steps): an independent route through the same recursion.
        eng = mom.MomentEngine(net, ChannelNoise(np.sqrt(s2)), n)
        d = n_agents * n
        j_ref, g_ref = em_sequence_cost(
            eng, q0.reshape(d, d), w, np.tile(k, (STEPS, 1)), H, SUBSTEPS
        )
        assert cost == pytest.approx(j_ref, rel=1e-12)
        np.testing.assert_allclose(grad, g_ref.sum(axis=0), rtol=1e-10, atol=1e-14)


def test_constant_cost_is_infinite_past_float_range() -> None:
    net, _, ops, q0, w = _case(4, 1, 3)
    cost, grad = ops.constant_cost(np.full(4, 5.0), np.full(net.num_channels, 1e6), q0, w, 50)
    assert cost == math.inf
    np.testing.assert_array_equal(grad, np.zeros(4))
    assert constant_return(q0, w, ops(np.full(4, 5.0), np.full(net.num_channels, 1e6)), 50) == (
        -math.inf
    )
