"""The one threshold bisection against edges known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_env.exact.bisection import stability_edge
from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise


@pytest.mark.parametrize("edge", [1e-4, 0.37, 1.0, 3.7, 1234.5])
def test_the_edge_of_a_half_line_is_found_to_rtol(edge: float) -> None:
    found = stability_edge(lambda k: k < edge, 0.0, 1.0, rtol=1e-12)
    assert found == pytest.approx(edge, rel=1e-12)


def test_an_edge_past_the_limit_is_infinite() -> None:
    calls: list[float] = []

    def stable(k: float) -> bool:
        calls.append(k)
        return k < 50.0

    assert stability_edge(stable, 0.0, 1.0, rtol=1e-6, limit=10.0) == math.inf
    assert max(calls) <= 16.0  # stopped doubling once past the limit


def test_the_dense_engine_threshold_is_corollary_4_1() -> None:
    from consensus_env.exact.dense import ms_gain_threshold

    net, sigma = make_network("ring", num_agents=6), 0.7
    n = net.num_agents
    kc = ms_gain_threshold(net, HomogeneousNoise(sigma).bind(net, 1))
    assert kc == pytest.approx(n / ((n - 1) * sigma**2), rel=1e-8)
    assert np.isfinite(kc)
