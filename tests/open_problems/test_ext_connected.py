"""The open-problem models that work in the disagreement basis refuse a disconnected
graph, also one built with ``allow_disconnected=True``."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.model.network import Network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.open_problems.delay import DelayedConsensus
from consensus_env.open_problems.leader import LeaderTracking
from consensus_env.open_problems.link_failure import LinkFailures

TWO_PAIRS = np.kron(np.eye(2), np.array([[0.0, 1.0], [1.0, 0.0]]))  # 0-1 and 2-3


@pytest.mark.parametrize(
    ("build", "model"),
    [
        (lambda net, nz: DelayedConsensus(net, nz, 1), "delayed consensus"),
        (lambda net, nz: LeaderTracking(net, nz, 0), "leader tracking"),
        (lambda net, nz: LinkFailures(net, nz, 0.5), "link-failure consensus"),
    ],
)
def test_disconnected_graph_is_refused_naming_the_model(build, model) -> None:
    net = Network.from_adjacency(TWO_PAIRS, allow_disconnected=True)
    noise = HomogeneousNoise(0.5)
    with pytest.raises(ValueError, match=f"{model}.*needs a connected graph"):
        build(net, noise)
    build(Network.from_adjacency(np.ones((4, 4)) - np.eye(4)), noise)  # connected: accepted
