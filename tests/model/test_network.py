"""Networks: construction, Laplacian, channels, spectrum and input rejection."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import consensus_env.model.network as network_mod
from consensus_env.model.network import TOPOLOGIES, Network, make_network


@pytest.mark.parametrize(
    ("name", "params", "n_agents", "n_links"),
    [
        ("ring", {"num_agents": 10}, 10, 10),
        ("path", {"num_agents": 5}, 5, 4),
        ("star", {"num_agents": 6}, 6, 5),
        ("complete", {"num_agents": 5}, 5, 10),
        ("grid", {"rows": 3, "cols": 4}, 12, 17),
        ("erdos_renyi", {"num_agents": 30, "p": 0.3, "seed": 1}, 30, None),
        ("watts_strogatz", {"num_agents": 20, "k": 4, "p": 0.2, "seed": 1}, 20, 40),
        ("random_regular", {"num_agents": 20, "degree": 4, "seed": 1}, 20, 40),
    ],
)
def test_named_topologies(name: str, params: dict, n_agents: int, n_links: int | None) -> None:
    net = make_network(name, **params)
    assert net.num_agents == n_agents
    if n_links is not None:
        assert net.num_links == n_links
    assert net.num_channels == 2 * net.num_links
    lap = net.laplacian(sparse=False)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(lap, lap.T)
    assert net.max_degree == lap.diagonal().max()
    assert set(TOPOLOGIES) >= {name}


def test_ring_spectrum_matches_closed_form() -> None:
    n = 10
    spec = make_network("ring", num_agents=n).spectrum()
    exact = np.sort(2 - 2 * np.cos(2 * np.pi * np.arange(n) / n))
    np.testing.assert_allclose(spec.eigenvalues, exact, atol=1e-12)
    assert spec.lambda2 == pytest.approx(exact[1])
    assert spec.lambdaN == pytest.approx(4.0)
    # phi is an orthonormal eigenbasis of the complement of 1.
    lap = make_network("ring", num_agents=n).laplacian(sparse=False)
    phi = spec.phi
    np.testing.assert_allclose(phi.T @ phi, np.eye(n - 1), atol=1e-12)
    np.testing.assert_allclose(phi.T @ np.ones(n), 0.0, atol=1e-12)
    np.testing.assert_allclose(phi.T @ lap @ phi, np.diag(spec.eigenvalues[1:]), atol=1e-12)


def test_sparse_spectrum_agrees_with_dense(monkeypatch: pytest.MonkeyPatch) -> None:
    net = make_network("watts_strogatz", num_agents=60, k=4, p=0.3, seed=3)
    dense = np.linalg.eigvalsh(net.laplacian(sparse=False))
    monkeypatch.setattr(network_mod, "DENSE_SPECTRUM_LIMIT", 10)
    fresh = Network.from_adjacency(net.adjacency(sparse=False))
    assert not isinstance(fresh.laplacian(), np.ndarray)  # sparse above the limit
    spec = fresh.spectrum()
    assert spec.phi is None
    assert spec.lambda2 == pytest.approx(dense[1], rel=1e-6)
    assert spec.lambdaN == pytest.approx(dense[-1], rel=1e-6)


def test_channels_sorted_and_consistent() -> None:
    net = make_network("star", num_agents=5)
    assert np.all(np.diff(net.receivers) >= 0)
    for i in range(net.num_agents):
        lo, hi = net.channel_offsets[i], net.channel_offsets[i + 1]
        assert np.all(net.receivers[lo:hi] == i)
        assert hi - lo == net.neighbor_counts[i]
    rev = net.reverse_channels()
    np.testing.assert_array_equal(net.receivers[rev], net.senders)
    np.testing.assert_array_equal(rev[rev], np.arange(net.num_channels))
    np.testing.assert_array_equal(net.channel_link, net.channel_link[rev])
    assert net.channel_index(0, 3) == int(
        np.flatnonzero((net.receivers == 0) & (net.senders == 3))[0]
    )
    with pytest.raises(KeyError):
        net.channel_index(1, 2)


def test_networkx_round_trip_and_weights() -> None:
    g = nx.Graph()
    g.add_weighted_edges_from([(0, 1, 2.0), (1, 2, 0.5), (2, 0, 1.0)])
    unweighted = Network.from_networkx(g)
    assert unweighted.is_unweighted
    weighted = Network.from_networkx(g, weight="weight")
    assert not weighted.is_unweighted
    np.testing.assert_allclose(weighted.degrees, [3.0, 2.5, 1.5])
    back = weighted.to_networkx()
    assert back[0][1]["weight"] == 2.0


@pytest.mark.parametrize(
    ("adjacency", "message"),
    [
        ([[0, 1], [0, 0]], "symmetric"),
        ([[0, 1, 1], [1, 1, 1], [1, 1, 0]], "self-loops"),
        ([[0, -1], [-1, 0]], ">= 0"),
        ([[0, np.nan], [np.nan, 0]], "NaN"),
        ([[0]], "at least 2"),
        ([[0, 1, 0], [1, 0, 1]], "square"),
        ([[0, 0], [0, 0]], "no edges"),
        (
            [[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]],
            r"disconnected: 2 components \[0, 1\], \[2, 3\]",
        ),
    ],
)
def test_bad_adjacency_rejected(adjacency: list, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Network.from_adjacency(np.array(adjacency, dtype=float))


def test_disconnected_opt_in() -> None:
    a = np.zeros((4, 4))
    a[0, 1] = a[1, 0] = a[2, 3] = a[3, 2] = 1
    net = Network.from_adjacency(a, allow_disconnected=True)
    assert not net.is_connected
    spec = net.spectrum()
    assert spec.lambda2 == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(spec.phi.T @ spec.phi, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(spec.phi.T @ np.ones(4), 0.0, atol=1e-12)


def test_bad_graph_objects_rejected() -> None:
    with pytest.raises(ValueError, match="undirected"):
        Network.from_networkx(nx.DiGraph([(0, 1), (1, 0)]))
    with pytest.raises(TypeError, match="networkx"):
        Network.from_networkx([[0, 1], [1, 0]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown topology"):
        make_network("torus")
    with pytest.raises(TypeError, match=r"takes parameters \[.num_agents.\].*unknown \[.n.\]"):
        make_network("ring", n=5)
    with pytest.raises(ValueError, match=">= 3"):
        make_network("ring", num_agents=2)
    with pytest.raises(ValueError, match="probability"):
        make_network("erdos_renyi", num_agents=5, p=1.5)
    with pytest.raises(ValueError, match="disconnected"):
        make_network("erdos_renyi", num_agents=30, p=0.03, seed=0)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 9), st.integers(0, 2**31 - 1))
def test_random_graph_invariants(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = np.triu((rng.random((n, n)) < 0.5).astype(float), 1)
    a = a + a.T
    # Make it connected with a path so it is always accepted.
    for i in range(n - 1):
        a[i, i + 1] = a[i + 1, i] = 1.0
    net = Network.from_adjacency(a)
    lap = net.laplacian(sparse=False)
    np.testing.assert_array_equal(lap, np.diag(a.sum(1)) - a)
    x = rng.standard_normal(n)
    # sum over channels of a_e (x_j - x_i) into receivers equals -L x.
    v = np.zeros(n)
    np.add.at(v, net.receivers, net.weights * (x[net.senders] - x[net.receivers]))
    np.testing.assert_allclose(v, -lap @ x, atol=1e-12)
    assert net.spectrum().lambda2 > 0
