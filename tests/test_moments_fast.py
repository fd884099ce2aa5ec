"""Fast exact paths of the moment engine against independent oracles.

* ``MomentEngine.stability``: the verdict from ``L_P(P) = -I`` and a Cholesky
  factorisation must equal the eigenvalue test on a ``P`` generator assembled
  here from scratch (dense drift and diffusion, Kronecker sums, projected on
  an orthonormal basis of the disagreement space), on many gains, stable and
  unstable, down to relative distances of ``1e-12`` from the threshold.
* The interval operators kept across calls equal freshly built ones.
* :func:`consensus_env.exact.schedule_gradient.em_sequence_cost`: the value against
  the engine's matrix-free recursion (EM), the gradient against central
  differences.
"""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env import ChannelNoise, HomogeneousNoise, MatrixNoise, make_network
from consensus_env.exact import dense as mom
from consensus_env.exact.schedule_gradient import em_sequence_cost


def _oracle_generator(net, noise, n: int, kmat: np.ndarray) -> np.ndarray:
    """Row-major vec generator of ``P = E[delta_bar delta_bar^T]`` built from scratch."""
    bound = noise.bind(net, n)
    sig = bound.linear_matrices()
    big_n = net.num_agents
    dim = big_n * n
    lap = np.asarray(net.laplacian(sparse=True).todense())
    kb = np.zeros((dim, dim))
    for i in range(big_n):
        kb[i * n : (i + 1) * n, i * n : (i + 1) * n] = kmat[i]
    a = -kb @ np.kron(lap, np.eye(n))
    gs = np.zeros((bound.num_brownian, dim, dim))
    for e in range(net.num_channels):
        i, j = int(net.receivers[e]), int(net.senders[e])
        m = net.weights[e] * kmat[i] @ sig[e]
        c = int(bound.brownian_index[e])
        gs[c, i * n : (i + 1) * n, j * n : (j + 1) * n] += m
        gs[c, i * n : (i + 1) * n, i * n : (i + 1) * n] -= m
    eye = np.eye(dim)
    full = np.kron(a, eye) + np.kron(eye, a) + sum(np.kron(g, g) for g in gs)
    # orthonormal basis of the disagreement space 1-perp (x) R^n
    ones = np.ones((big_n, 1)) / np.sqrt(big_n)
    q, _ = np.linalg.qr(np.hstack([ones, np.eye(big_n)[:, :-1]]))
    phi = np.kron(q[:, 1:], np.eye(n))
    proj = np.kron(phi, phi)
    return proj.T @ full @ proj


def _oracle_verdict(gen: np.ndarray) -> tuple[bool, float]:
    alpha = float(np.linalg.eigvals(gen).real.max())
    return alpha < -1e-10 * max(1.0, abs(alpha)), alpha


CASES = {
    "ring10": (make_network("ring", num_agents=10), HomogeneousNoise(0.5), 1),
    "star6_channel": (
        make_network("star", num_agents=6),
        ChannelNoise(np.random.default_rng(3).uniform(0.2, 1.0, 10)),
        1,
    ),
    "path5_symmetric_n2": (
        make_network("path", num_agents=5),
        HomogeneousNoise(0.7, coupling="symmetric"),
        2,
    ),
    "ring4_matrix": (
        make_network("ring", num_agents=4),
        MatrixNoise(np.array([[0.6, 0.2], [0.0, 0.4]])),
        2,
    ),
}


def _gain_sets(eng: mom.MomentEngine, k_c: float, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    for k in np.geomspace(1e-3 * k_c, 3.0 * k_c, 25):
        out.append(eng.gains(k))
    for delta in (1e-2, 1e-4, 1e-6, 1e-8, 1e-9, 1e-11, 1e-12):
        out.append(eng.gains(k_c * (1 - delta)))
        out.append(eng.gains(k_c * (1 + delta)))
    for _ in range(8):  # per-agent gains around the threshold
        out.append(eng.gains(k_c * rng.uniform(0.3, 1.6, eng.N)))
    if eng.n == 2:  # full gain matrices
        for _ in range(6):
            out.append(np.eye(2) * k_c * 0.5 + 0.3 * k_c * rng.normal(size=(eng.N, 2, 2)))
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_stability_verdict_equals_eigenvalue_test(name: str) -> None:
    net, noise, n = CASES[name]
    eng = mom.MomentEngine(net, noise, n)
    k_c = mom.ms_gain_threshold(net, noise, state_dim=n)
    rng = np.random.default_rng(7)
    decided = stable_seen = unstable_seen = 0
    for kmat in _gain_sets(eng, k_c, rng):
        gen = _oracle_generator(net, noise, n, kmat)
        want, alpha = _oracle_verdict(gen)
        st = eng.stability(kmat)
        assert st.stable == want, (name, kmat.ravel()[:3], alpha)
        # the lazily computed abscissa is the oracle's
        assert st.abscissa == pytest.approx(alpha, rel=1e-8, abs=1e-11)
        assert st.rate == -st.abscissa
        decided += eng._lyapunov_verdict(kmat) is not None
        stable_seen += want
        unstable_seen += not want
    assert stable_seen >= 10 and unstable_seen >= 10
    assert decided >= 25  # the fast route settles the clear cases


def test_stability_falls_back_at_the_threshold() -> None:
    net, noise, n = CASES["ring10"]
    eng = mom.MomentEngine(net, noise, n)
    k_c = 10.0 / (9 * 0.25)  # Corollary 4.1
    for delta in (0.0, 1e-12, -1e-12):
        assert eng._lyapunov_verdict(eng.gains(k_c * (1 + delta))) is None
    assert eng._lyapunov_verdict(eng.gains(0.5 * k_c)) is True
    assert eng._lyapunov_verdict(eng.gains(1.5 * k_c)) is False


def test_symmetric_generator_matches_full_generator() -> None:
    net, noise, n = CASES["path5_symmetric_n2"]
    eng = mom.MomentEngine(net, noise, n)
    rng = np.random.default_rng(1)
    d = eng.d
    for kmat in (eng.gains(0.8), eng.gains(rng.uniform(0.2, 1.5, eng.N))):
        full = eng.generator(kmat, "dd")
        x = rng.normal(size=(d, d))
        x = x + x.T
        want = (full @ x.reshape(-1)).reshape(d, d)[np.triu_indices(d)]
        got = eng.symmetric_generator(kmat) @ x[np.triu_indices(d)]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_interval_operators_kept_equal_fresh_ones() -> None:
    net = make_network("ring", num_agents=5)
    noise = ChannelNoise(np.linspace(0.2, 0.9, net.num_channels))
    eng = mom.MomentEngine(net, noise, 1)
    first = eng.em_interval_operator(0.7, 0.02, 5)
    again = eng.em_interval_operator(0.7, 0.02, 5)
    assert again is first and not first.flags.writeable
    fresh = mom.MomentEngine(net, noise, 1).em_interval_operator(0.7, 0.02, 5)
    np.testing.assert_array_equal(first, fresh)
    other = eng.em_interval_operator(np.linspace(0.5, 1.0, 5), 0.02, 5)
    assert not np.array_equal(other, first)


@pytest.mark.parametrize("per_agent", [False, True])
def test_sequence_cost_and_gradient(per_agent: bool) -> None:
    net = make_network("ring", num_agents=5)
    noise = ChannelNoise(np.linspace(0.2, 0.9, net.num_channels))
    eng = mom.MomentEngine(net, noise, 1)
    rng = np.random.default_rng(0)
    h, sub, steps = 0.02, 4, 6
    gains = rng.uniform(0.3, 2.0, (steps, 5) if per_agent else steps)
    q0 = eng.initial_moment(None)
    w_msd, w_drift = eng.readouts()
    weight = w_msd + 0.5 * w_drift
    value, grad = em_sequence_cost(eng, q0, weight, gains, h, sub, effort_weight=0.1)
    # value: the matrix-free recursion (EM), step by step
    want, q = 0.0, q0
    for k in gains:
        moments, q = eng.em_propagate(eng.gains(k), q, h, sub)
        want += moments.msd[-1] + 0.5 * moments.drift_ms[-1]
        want += 0.1 * float(np.mean(np.asarray(k) ** 2))
    assert value == pytest.approx(want, rel=1e-12)
    eps = 1e-6
    fd = np.zeros(gains.size)
    for i in range(gains.size):
        up, dn = gains.copy(), gains.copy()
        up.flat[i] += eps
        dn.flat[i] -= eps
        fd[i] = (
            em_sequence_cost(eng, q0, weight, up, h, sub, effort_weight=0.1)[0]
            - em_sequence_cost(eng, q0, weight, dn, h, sub, effort_weight=0.1)[0]
        ) / (2 * eps)
    assert grad.shape == gains.shape
    np.testing.assert_allclose(grad.ravel(), fd, rtol=1e-6, atol=1e-8)


def test_sequence_cost_rejects_bad_gains() -> None:
    net = make_network("ring", num_agents=4)
    eng = mom.MomentEngine(net, HomogeneousNoise(0.5), 1)
    q0 = eng.initial_moment(None)
    w = eng.readouts()[0]
    with pytest.raises(ValueError, match="gains must have shape"):
        em_sequence_cost(eng, q0, w, np.ones((3, 5)), 0.01, 2)
    with pytest.raises(ValueError, match="finite"):
        em_sequence_cost(eng, q0, w, np.array([1.0, np.nan]), 0.01, 2)
    with pytest.raises(ValueError, match="substeps"):
        em_sequence_cost(eng, q0, w, np.ones(3), 0.01, 0)


def test_stability_result_pickles_and_compares() -> None:
    import pickle

    net, noise, n = CASES["ring10"]
    eng = mom.MomentEngine(net, noise, n)
    st = eng.stability(eng.gains(1.0))
    back = pickle.loads(pickle.dumps(st))
    assert back == st and back.stable and back.rate == st.rate > 0
    with pytest.raises(AttributeError):
        st.stable = False
    assert mom.MSStability(True, -1.0, 1.0).rate == 1.0
    with pytest.raises(ValueError, match="rate"):
        mom.MSStability(True, -1.0, 2.0)
