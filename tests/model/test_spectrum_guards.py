"""Network.spectrum above DENSE_LIMIT: bounded work, certified values or "not computed"."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.constants import DENSE_SPECTRUM_LIMIT as DENSE_LIMIT
from consensus_env.model.network import make_network


def test_sparse_ring_matches_the_closed_form() -> None:
    n = 3 * DENSE_LIMIT  # the sparse path
    spec = make_network("ring", num_agents=n).spectrum()
    assert spec.computed and spec.eigenvalues is None
    np.testing.assert_allclose(spec.lambda2, 2 * (1 - np.cos(2 * np.pi / n)), rtol=1e-6)
    np.testing.assert_allclose(spec.lambdaN, 4.0, rtol=1e-9)


def test_sparse_path_matches_the_closed_form() -> None:
    n = DENSE_LIMIT + 501
    spec = make_network("path", num_agents=n).spectrum()
    assert spec.computed
    np.testing.assert_allclose(spec.lambda2, 2 * (1 - np.cos(np.pi / n)), rtol=1e-6)
    np.testing.assert_allclose(spec.lambdaN, 2 * (1 - np.cos(np.pi * (n - 1) / n)), rtol=1e-9)


@pytest.mark.parametrize(
    ("name", "kw"),
    [
        ("random_regular", {"num_agents": 400, "degree": 3, "seed": 1}),
        ("erdos_renyi", {"num_agents": 400, "p": 0.02, "seed": 2}),
        ("watts_strogatz", {"num_agents": 400, "k": 4, "p": 0.05, "seed": 3}),
        ("grid", {"rows": 15, "cols": 30}),
    ],
)
def test_sparse_path_is_certified_or_not_computed(monkeypatch, name: str, kw: dict) -> None:
    import consensus_env.model.network as network

    monkeypatch.setattr(network, "DENSE_SPECTRUM_LIMIT", 100)  # the sparse path, a cheap oracle
    net = make_network(name, **kw)
    spec = net.spectrum()
    exact = np.linalg.eigvalsh(net.laplacian(sparse=False))
    for got, want in ((spec.lambda2, exact[1]), (spec.lambdaN, exact[-1])):
        # Never a wrong number: either the eigenvalue or nan with computed=False.
        if np.isnan(got):
            assert not spec.computed
        else:
            np.testing.assert_allclose(got, want, rtol=1e-6)


@pytest.mark.slow
def test_ring_of_ten_to_the_five_finishes() -> None:
    n = 100_000
    spec = make_network("ring", num_agents=n).spectrum()
    assert spec.computed
    np.testing.assert_allclose(spec.lambda2, 2 * (1 - np.cos(2 * np.pi / n)), rtol=1e-5)


def test_theory_refuses_a_spectrum_that_was_not_computed(monkeypatch) -> None:
    import consensus_env.model.network as network
    from consensus_env.model.noise import HomogeneousNoise
    from consensus_env.theory import theorem_4_1

    net = make_network("ring", num_agents=50)
    net._cache["spectrum"] = network.Spectrum(None, np.nan, np.nan, None, computed=False)
    with pytest.raises(ValueError, match="not computed"):
        theorem_4_1(net, HomogeneousNoise(0.5), 0.5)
