"""Theory quantities against direct matrix computation and the exact moment engine."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env import (
    ChannelNoise,
    FunctionNoise,
    HomogeneousNoise,
    MatrixNoise,
    Network,
    make_network,
)
from consensus_env import theory as th
from consensus_env.exact import dense as mom


def _direct_phi_psi(net: Network, sigmas: dict, kmat: np.ndarray):
    """Phi_K and Psi_K straight from the definitions (loops over all i, j)."""
    big_n, n = net.num_agents, kmat.shape[0]
    vals, vecs = np.linalg.eigh(net.laplacian())
    phi = vecs[:, 1:]
    a = net.adjacency()
    phi_k = np.zeros(((big_n - 1) * n,) * 2)
    for i in range(big_n):
        for j in range(big_n):
            if a[i, j] == 0:
                continue
            b = np.zeros((big_n, big_n))
            b[i, i], b[i, j] = -a[i, j], a[i, j]
            s = sigmas[(i, j)]
            left = phi.T @ b.T @ phi @ phi.T @ b @ phi
            phi_k += np.kron(left, s.T @ kmat.T @ kmat @ s)
    psi = np.kron(np.diag(vals[1:]), kmat + kmat.T) - phi_k
    return phi, phi_k, psi


def test_phi_and_psi_match_definitions() -> None:
    net = make_network("star", num_agents=4)
    rng = np.random.default_rng(0)
    sigmas = {
        (int(i), int(j)): rng.standard_normal((2, 2)) * 0.5
        for i, j in zip(net.receivers, net.senders, strict=True)
    }
    kmat = np.array([[0.7, 0.2], [-0.1, 0.5]])
    _phi, phi_k, psi = _direct_phi_psi(net, sigmas, kmat)
    noise = MatrixNoise(sigmas)
    # Eigenvectors are defined up to sign/rotation; compare spectra (basis-invariant).
    np.testing.assert_allclose(
        np.linalg.eigvalsh(th.phi_k(net, noise, kmat, 2)), np.linalg.eigvalsh(phi_k), atol=1e-12
    )
    np.testing.assert_allclose(
        np.linalg.eigvalsh(th.psi_k(net, noise, kmat, 2)),
        np.linalg.eigvalsh(0.5 * (psi + psi.T)),
        atol=1e-12,
    )


def test_psi_k_is_minus_the_initial_slope_of_the_exact_moment() -> None:
    """d/dt E||delta||^2 at t = 0 equals -delta_bar^T Psi_K delta_bar (Ito), for every x0."""
    net = make_network("ring", num_agents=5)
    noise = ChannelNoise(np.linspace(0.3, 1.1, net.num_channels))
    k = 0.6
    eng = mom.MomentEngine(net, noise, 1)
    gen = eng.generator(eng.gains(k), "dd")
    psi = th.psi_k(net, noise, k)
    rng = np.random.default_rng(1)
    for _ in range(3):
        db = rng.standard_normal(4)
        slope = np.eye(4).reshape(-1) @ gen @ np.outer(db, db).reshape(-1)
        assert slope == pytest.approx(-db @ psi @ db, rel=1e-10)


def test_homogeneous_closed_forms() -> None:
    net = make_network("ring", num_agents=6)
    big_n, sigma, k = 6, 0.8, 0.5
    lam = net.spectrum().eigenvalues[1:]
    noise = HomogeneousNoise(sigma)
    np.testing.assert_allclose(
        th.phi_k(net, noise, k),
        2 * (big_n - 1) * sigma**2 * k**2 / big_n * np.diag(lam),
        atol=1e-12,
    )
    t41 = th.theorem_4_1(net, noise, k)
    assert th.steady_state_coefficient(net, noise, k) == pytest.approx(t41.steady_state_bound)
    ks = np.linspace(0.05, 1.8, 200)
    lmins = [th.theorem_4_1(net, noise, kk).lambda_min for kk in ks]
    assert ks[int(np.argmax(lmins))] == pytest.approx(th.k_star(net, noise), abs=0.01)
    psi_f = th.psi_f(net, noise, k)
    np.testing.assert_allclose(psi_f, (k - k**2 * sigma**2 * 5 / 6) * np.diag(lam), atol=1e-12)
    cond = th.small_gain_condition(net, noise, k)
    assert cond.holds and cond.numbers["upper"] == pytest.approx(6 / (5 * 0.64))
    assert not th.small_gain_condition(net, noise, 2.0).holds
    assert not th.corollary_4_1(net, noise, -0.1).holds


def test_consensus_error_is_phi_weighted_integral() -> None:
    """E||x* - avg||^2 = <Phi_K, int P dt> / (N (N-1)) (the identity behind eq. (8))."""
    net = make_network("path", num_agents=4)
    noise = ChannelNoise(np.linspace(0.4, 1.0, net.num_channels))
    k = 0.5
    x0 = np.array([[1.0], [-1.0], [2.0], [0.0]])
    eng = mom.MomentEngine(net, noise, 1)
    km = eng.gains(k)
    phi = net.spectrum().phi
    db0 = phi.T @ (x0[:, 0] - x0.mean())
    s = np.linalg.solve(eng.generator(km, "dd"), -np.outer(db0, db0).reshape(-1)).reshape(3, 3)
    expected = np.sum(th.phi_k(net, noise, k) * s) / (4 * 3)
    assert eng.consensus_value_error(km, x0) == pytest.approx(expected, rel=1e-9)


def test_mu_two_agents_and_bounds() -> None:
    net = make_network("path", num_agents=2)
    noise = ChannelNoise({(0, 1): 0.9, (1, 0): 0.5})
    k = 0.7
    m = th.mu(net, noise, k)
    s2 = 0.81 + 0.25
    assert m.mu == pytest.approx(4 * k + k**2 * s2, rel=1e-9)  # closed form for N = 2
    assert m.lambda_k == pytest.approx(m.mu, rel=1e-9)
    ring = make_network("ring", num_agents=5)
    hn = ChannelNoise(np.linspace(0.3, 1.0, ring.num_channels))
    m = th.mu(ring, hn, 0.8, restarts=5)
    assert m.mu >= m.lambda_min_psi - 1e-12
    # mu is an infimum: no random direction goes below it.
    psi = th.psi_k(ring, hn, 0.8)
    ms = th._noise_blocks(ring, hn.bind(ring, 1), np.eye(1) * 0.8)
    for x in np.random.default_rng(2).standard_normal((200, 4)):
        x /= np.linalg.norm(x)
        val = x @ psi @ x + 2 * np.sum(np.einsum("p,epq,q->e", x, ms, x) ** 2)
        assert val >= m.mu - 1e-9


def test_mu_below_lambda_k_with_indefinite_sigma() -> None:
    """Sigma + Sigma^T indefinite: (x^T M x)^2 vanishes on a cone, so mu < lambda_K."""
    net = make_network("path", num_agents=2)
    noise = MatrixNoise(np.diag([0.8, -0.8]))
    m = th.mu(net, noise, 0.5, state_dim=2)
    assert m.mu < m.lambda_k - 0.1


def test_symmetric_theorem_4_4_and_corollary_4_2() -> None:
    net = make_network("ring", num_agents=6)
    noise = HomogeneousNoise(0.8, "symmetric")
    for k in (0.5, -4.0):
        t44 = th.theorem_4_4(net, noise, k)
        cond, rates = th.corollary_4_2(net, noise, k)
        assert t44.exponent_upper == pytest.approx(rates.exponent_upper)
        assert t44.exponent_lower == pytest.approx(rates.exponent_lower)
        assert t44.lil_coefficient == pytest.approx(rates.lil_coefficient)
        assert cond.holds == (k + k**2 * 0.64 / 2 > 0)


def test_two_agent_formulas_agree_with_exact_for_independent_channels() -> None:
    for k in (0.3, 1.0, -5.0):
        paper = th.two_agent(0.6, 1.2, k, diff0_sq=2.0)
        exact = th.two_agent_exact(0.6, 1.2, k, "independent", diff0_sq=2.0)
        assert paper.as_condition.holds == exact.as_condition.holds
        assert paper.ms_condition.holds == exact.ms_condition.holds
        if paper.ms_condition.holds:
            assert paper.steady_state_error == pytest.approx(exact.steady_state_error)
    sym = th.two_agent_exact(1.0, 1.0, 0.5, "symmetric")
    assert sym.lyapunov_exponent == pytest.approx(-2 * 0.5 - 0.5 * 0.25 * 4)


def test_asymptotic_remark_quantities() -> None:
    net = make_network("path", num_agents=10)
    asy = th.asymptotic_steady_state_bound(net, HomogeneousNoise(0.5), 0.5)
    assert asy["diameter"] == 9
    assert asy["lambda2"] < asy["lambda2_claimed_lower"]  # the paper's l_2 >= 4/diam fails
    assert asy["lambda2"] >= asy["lambda2_abreu_lower"]
    assert asy["lambdaN"] <= 2 * asy["max_degree"]


def test_bad_inputs_name_the_assumption() -> None:
    net = make_network("ring", num_agents=5)
    sym = HomogeneousNoise(0.5, "symmetric")
    with pytest.raises(ValueError, match=r"Assumption 2\.2"):
        th.theorem_4_1(net, sym, 0.5)
    with pytest.raises(ValueError, match=r"Assumption 2\.2"):
        th.theorem_3_1(net, sym, 0.5)
    with pytest.raises(ValueError, match=r"Assumption 4\.1"):
        th.theorem_4_4(net, HomogeneousNoise(0.5), 0.5)
    with pytest.raises(TypeError, match="linear"):
        th.phi_k(net, FunctionNoise(lambda r: 0.3 * r, 0.3), 0.5)
    with pytest.raises(ValueError, match="K = k I_n"):
        th.small_gain_condition(net, HomogeneousNoise(0.5), np.array([[1.0, 0.2], [0, 1]]), 2)
    with pytest.raises(ValueError, match="homogeneous"):
        th.corollary_4_1(net, ChannelNoise(np.linspace(0.2, 1, 10)), 0.5)
    with pytest.raises(ValueError, match="symmetric intensities"):
        th.theorem_4_4(net, ChannelNoise(np.linspace(0.2, 1, 10), "symmetric"), 0.5)
    with pytest.raises(ValueError, match="symmetric gain"):
        th.theorem_4_4(net, sym, np.array([[1.0, 0.3], [0.0, 1.0]]), 2)
    adj = np.zeros((4, 4))
    adj[0, 1] = adj[1, 0] = adj[2, 3] = adj[3, 2] = 1
    disc = Network.from_adjacency(adj, allow_disconnected=True)
    with pytest.raises(ValueError, match="connected"):
        th.theorem_4_1(disc, HomogeneousNoise(0.5), 0.5)
    # Thm 3.1 covers a nonlinear f through sigma_bar.
    t31 = th.theorem_3_1(net, FunctionNoise(lambda r: 0.3 * np.tanh(r), 0.3), 0.5)
    assert t31.condition.holds
