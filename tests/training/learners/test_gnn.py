"""The graph actor: its defining recursion on a small graph, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.learners.gnn import GraphActorNet


def test_one_round_is_the_mean_aggregation_recursion() -> None:
    # A path 0 - 1 - 2 (agent 1 has two neighbours, the ends one each, padded with -1).
    nbr = np.array([[1, -1], [0, 2], [1, -1]])
    torch.manual_seed(0)
    net = GraphActorNet(4, 3, nbr, hidden=5, rounds=1)
    obs = torch.randn(2, 3, 4)
    h = torch.tanh(net.encode(obs))
    mean = torch.stack([h[:, 1], (h[:, 0] + h[:, 2]) / 2, h[:, 1]], dim=1)
    h1 = h + torch.tanh(net.rounds[0](torch.cat([h, mean], dim=-1)))
    torch.testing.assert_close(net(obs), net.head(h1))
    # Locality: with one round, agent 0's output does not see agent 2's observation.
    other = obs.clone()
    other[:, 2] += 1.0
    torch.testing.assert_close(net(other)[:, 0], net(obs)[:, 0])
    assert not torch.allclose(net(other)[:, 1], net(obs)[:, 1])


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="neighbours"):
        GraphActorNet(4, 2, np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="neighbours"):
        GraphActorNet(4, 2, np.array([[3], [0], [1]]))
    with pytest.raises(ValueError, match="rounds"):
        GraphActorNet(4, 2, np.array([[1], [0]]), rounds=-1)
    with pytest.raises(ValueError, match="agents"):
        GraphActorNet(4, 2, np.array([[1], [0]]))(torch.zeros(3, 4))
