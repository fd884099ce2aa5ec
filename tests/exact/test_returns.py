"""The one exact-return recursion and the cost spec of the one optimiser."""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_env.exact import dense as mom
from consensus_env.exact.optimise import CostSpec, optimise_gains
from consensus_env.exact.returns import (
    ChannelIntervalOperators,
    accumulated_return,
    em_schedule_return,
    operator_return,
)
from consensus_env.model.network import make_network
from consensus_env.model.noise import ChannelNoise, HomogeneousNoise


def test_accumulated_return_is_the_geometric_sum() -> None:
    # v_t = a v_{t-1}, r = v: R = -sum_{t=1}^K a^t v0, in closed form.
    a, v0, steps = 0.7, 2.0, 12
    got = accumulated_return(np.array([v0]), lambda k, v: k * v, np.array([1.0]), [a] * steps)
    assert got == pytest.approx(-v0 * a * (1 - a**steps) / (1 - a), rel=1e-14)


def test_accumulated_return_stops_at_the_first_overflow() -> None:
    seen = []

    def advance(k: float, v: np.ndarray) -> np.ndarray:
        seen.append(k)
        return v * k

    out = accumulated_return(np.array([1.0]), advance, np.array([1.0]), [1e200, 1e200, 1.0, 1.0])
    assert out == -math.inf
    assert seen == [1e200, 1e200]


def test_operator_return_builds_one_matrix_per_distinct_gain() -> None:
    built = []

    def operator(k: float) -> np.ndarray:
        built.append(float(k))
        return np.array([[0.5 * k]])

    out = operator_return(np.array([1.0]), np.array([1.0]), [1.0, 1.0, 2.0, 1.0], operator)
    assert built == [1.0, 2.0]
    assert out == -(0.5 + 0.25 + 0.25 + 0.125)


def test_em_schedule_return_dense_and_matrix_free_agree() -> None:
    # The dense interval matrices and the matrix-free recursion are two routes to (R).
    net = make_network("ring", num_agents=5)
    eng = mom.MomentEngine(net, HomogeneousNoise(0.6), 1)
    q0 = eng.initial_moment()
    gains = [0.3, 0.3, 0.5, 0.2]
    dense = em_schedule_return(eng, q0, 0.5, 0.05, 4, gains)
    eng.dense = False
    free = em_schedule_return(eng, q0, 0.5, 0.05, 4, gains)
    assert dense == pytest.approx(free, rel=1e-12)


def test_channel_operators_match_the_engine_at_equal_sigma() -> None:
    net = make_network("ring", num_agents=4)
    sigma = 0.8
    ops = ChannelIntervalOperators(net, 1, 0.05, 3)
    eng = mom.MomentEngine(net, ChannelNoise(np.full(net.num_channels, sigma)), 1)
    k = np.array([0.2, 0.4, 0.3, 0.5])
    ref = eng.em_interval_operator(k, 0.05, 3)
    got = ops(k, np.full(net.num_channels, sigma**2))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)


def test_cost_spec_refuses_an_unknown_objective() -> None:
    with pytest.raises(ValueError, match="objective must be"):
        CostSpec(objective="speed")


def test_optimise_gains_refuses_a_rate_schedule_and_an_unknown_form() -> None:
    eng = mom.MomentEngine(make_network("ring", num_agents=4), HomogeneousNoise(0.5), 1)
    with pytest.raises(ValueError, match="schedule minimises objective 'cost'"):
        optimise_gains(eng, CostSpec(objective="rate"), form="schedule", segments=2)
    with pytest.raises(ValueError, match="form must be one of"):
        optimise_gains(eng, CostSpec(), form="ramp")


def test_optimal_functions_name_an_unknown_keyword() -> None:
    net = make_network("ring", num_agents=4)
    with pytest.raises(TypeError, match=r"optimal_constant_gain\(\) got unexpected"):
        mom.optimal_constant_gain(net, HomogeneousNoise(0.5), horizn=2.0)
