"""Closed-loop certificate: its form against the moment engine, switched moments, refusal."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from agents.certificate import ClosedLoopCertificate, NoCertifiedGain, common_lyapunov
from consensus_env.exact.dense import MomentEngine, ms_gain_threshold
from consensus_env.scenario.spec import get_scenario
from consensus_env.sim.dynamics import ConsensusSDE


def _cert(name: str, **kw) -> ClosedLoopCertificate:
    return ClosedLoopCertificate.for_scenario(get_scenario(name), **kw)


def _extremes(cert: ClosedLoopCertificate, count: int, seed: int) -> np.ndarray:
    """Boundary points of C_alpha: far rays from the centre, cut at their largest step."""
    rng = np.random.default_rng(seed)
    lo, hi = cert.gain_range
    far = rng.uniform(lo, hi, (count, cert.num_agents))
    far[0] = hi  # the box's top corner
    u = far - cert.centre
    t = cert.max_step(u, iterations=40)
    pts = cert.centre + t[:, None] * u
    assert np.all(t < 1)  # every ray leaves C_alpha inside the box
    assert cert.contains(pts).all()
    assert not cert.contains(cert.centre + np.minimum(1.0, 1.001 * t)[:, None] * u).any()
    return pts


def _v(cert: ClosedLoopCertificate, q_dd: np.ndarray) -> float:
    return float(np.sum(cert.p * q_dd))


@pytest.mark.parametrize(
    ("name", "over"),
    [
        ("hetero_ring10", {}),
        # Symmetric coupling: the two ends of a link share w, so T_ij has cross terms.
        ("hetero_ring10", {"coupling": "symmetric"}),
    ],
)
def test_form_is_the_adjoint_of_the_engine_generator(name, over):
    sc = get_scenario(name, **over)
    net = sc.build_network()
    eng = MomentEngine(net, sc.build_noise(net), 1)
    cert = ClosedLoopCertificate.for_scenario(sc, step=0.0, engine=eng)
    rng = np.random.default_rng(1)
    k = rng.uniform(0.1, 3.0, (3, 10))
    d = eng.d
    for row in k:
        gen = eng.generator(eng.gains(row), "dd")  # dP/dt = gen vec(P), row-major
        adj = (gen.T @ cert.p.reshape(-1)).reshape(d, d)  # L*_k(P)
        m = cert.matrices(row[None])[0] - cert.rate * cert.p
        np.testing.assert_allclose(m, adj, atol=1e-10 * np.abs(adj).max())
    # With step h the form adds h A^T P A, A the engine's drift block.
    em = ClosedLoopCertificate(eng, cert.p, cert.rate, step=0.01, centre=np.full(10, 0.5))
    a = eng.z_operators(eng.gains(k[0]))[0][:d, :d]
    diff = em.matrices(k[:1])[0] - cert.matrices(k[:1])[0]
    np.testing.assert_allclose(diff, 0.01 * a.T @ cert.p @ a, atol=1e-10)


def test_switched_exact_moments_of_the_sde_decay_at_rate_alpha():
    # A demanding alpha (90 % of the anchors' certified rate) makes the bound tight.
    cert = _cert("hetero_ring10", step=0.0, rate_fraction=0.9)
    eng, d, alpha = cert.engine, cert.engine.d, cert.rate
    pts = _extremes(cert, 6, seed=0)
    # Worst initial moment for the first piece: the top generalised eigenvector of M.
    m0 = cert.matrices(pts[:1])[0]
    _, vec = sla.eigh(m0, cert.p)
    q0 = np.outer(vec[:, -1], vec[:, -1])
    gens = [sla.expm(0.1 * eng.generator(eng.gains(k), "dd")) for k in pts]
    rng = np.random.default_rng(2)
    sequences = [
        [0, 1] * 15,  # bang-bang between two extreme points
        list(rng.integers(0, len(pts), 30)),  # random switching
        list(rng.integers(0, len(pts), 30)),
    ]
    for seq in sequences:
        q = q0.copy()
        v0 = _v(cert, q)
        for m, j in enumerate(seq, start=1):
            q = (gens[j] @ q.reshape(-1)).reshape(d, d)
            assert _v(cert, q) <= np.exp(-alpha * 0.1 * m) * v0 * (1 + 1e-9)
    # The bound is tight at the boundary: from the worst moment V starts decaying at alpha.
    tau = 1e-4
    g0 = sla.expm(tau * eng.generator(eng.gains(pts[0]), "dd"))
    first = _v(cert, (g0 @ q0.reshape(-1)).reshape(d, d)) / _v(cert, q0)
    assert np.exp(-alpha * tau) * (1 + 1e-12) >= first > np.exp(-1.05 * alpha * tau)
    # ... so a gain just outside C_alpha (along the same ray) breaks it from this moment.
    out = cert.centre + 1.3 * (pts[0] - cert.centre)
    assert not cert.contains(out[None])[0]
    m_out = cert.matrices(out[None])[0]
    _, vec_o = sla.eigh(m_out, cert.p)
    qo = np.outer(vec_o[:, -1], vec_o[:, -1])
    g_out = sla.expm(1e-3 * eng.generator(eng.gains(out), "dd"))
    assert _v(cert, (g_out @ qo.reshape(-1)).reshape(d, d)) > np.exp(-alpha * 1e-3) * _v(cert, qo)


def test_switched_euler_maruyama_moments_decay_at_rate_alpha():
    # The chain the envs run: step h = dt, exact second moments by the engine's recursion.
    sc = get_scenario("hetero_ring10")
    cert = ClosedLoopCertificate.for_scenario(sc, rate_fraction=0.9)
    eng, d, h = cert.engine, cert.engine.d, sc.dt
    assert cert.step == h
    pts = _extremes(cert, 5, seed=3)
    u_d = eng.basis[:, :d]
    rng = np.random.default_rng(4)
    x0 = rng.standard_normal((64, 10, 1))
    q = eng.initial_moment(x0)
    v0 = _v(cert, u_d.T @ q @ u_d)
    steps = 0
    for j in [0, 1, 0, 1, *rng.integers(0, len(pts), 8)]:
        _, q = eng.em_propagate(eng.gains(pts[j]), q, h, sc.substeps)
        steps += sc.substeps
        assert _v(cert, u_d.T @ q @ u_d) <= (1 - h * cert.rate) ** steps * v0 * (1 + 1e-9)


def test_monte_carlo_under_a_worst_case_feedback_adversary():
    # At each interval every path picks the extreme point that maximises its own
    # instantaneous growth delta^T M(k) delta: feedback switching, simulated.
    sc = get_scenario("hetero_ring10")
    cert = ClosedLoopCertificate.for_scenario(sc, rate_fraction=0.9)
    eng, d = cert.engine, cert.engine.d
    pts = _extremes(cert, 6, seed=5)
    mats = cert.matrices(pts)
    net = sc.build_network()
    sde = ConsensusSDE(net, sc.build_noise(net), 1)
    b = 4000
    rngs = sde.generators(7, b)
    x = np.random.default_rng(8).standard_normal((b, 10, 1))
    u_d = eng.basis[:, :d]

    def values(x):
        z = x[:, :, 0] @ u_d
        return np.einsum("bp,pq,bq->b", z, cert.p, z), z

    v0, _ = values(x)
    intervals = 20
    for _ in range(intervals):
        _, z = values(x)
        growth = np.einsum("bp,jpq,bq->bj", z, mats, z)
        k = pts[np.argmax(growth, axis=1)]
        x = sde.step(x, sc.control_interval, sc.substeps, rngs, gain=k).state
    vt, _ = values(x)
    bound = (1 - sc.dt * cert.rate) ** (intervals * sc.substeps) * v0.mean()
    se = vt.std() / np.sqrt(b)
    assert vt.mean() <= bound + 4 * se


def test_a_stable_gain_inside_is_never_changed_and_outside_is_moved_in():
    cert = _cert("hetero_ring10")
    rng = np.random.default_rng(9)
    k = cert.centre + rng.uniform(-0.02, 0.02, (50, 10))
    k = np.clip(k, *cert.gain_range)
    inside = cert.contains(k)
    assert inside.all()
    assert np.array_equal(cert.project(k), k)  # bit for bit
    far = rng.uniform(*cert.gain_range, (200, 10))
    out = cert.project(far)
    assert cert.contains(out).all()
    assert np.all(out >= cert.gain_range[0]) and np.all(out <= cert.gain_range[1])
    # Along the ray to the centre: out - centre is a multiple in [0, 1] of far - centre.
    ratio = (out - cert.centre) / (far - cert.centre)
    np.testing.assert_allclose(ratio, ratio[:, :1] * np.ones((1, 10)), rtol=1e-9)
    assert np.all((ratio >= 0) & (ratio <= 1))


def test_common_gains_are_projected_onto_the_certified_interval():
    sc = get_scenario("ring10")
    cert = ClosedLoopCertificate.for_scenario(sc, step=0.0)
    net = sc.build_network()
    k_c = ms_gain_threshold(net, sc.build_noise(net))
    lo, hi = cert.interval.low, cert.interval.high
    assert 0 < lo < hi < k_c
    # Homogeneous noise: P = I (V = E||delta||^2) certifies common gains up to the
    # exact frozen threshold as alpha -> 0 (Corollary 4.1); alpha > 0 keeps it inside.
    assert hi > 0.9 * k_c
    g = np.array([[0.5 * lo], [lo * 1.01], [hi * 0.99], [hi * 1.5]])
    out = cert.project(g)
    np.testing.assert_array_equal(out[1:3], g[1:3])
    assert out[0, 0] == pytest.approx(lo) and out[3, 0] == pytest.approx(hi)
    assert cert.contains(out).all()
    assert not cert.contains(np.array([[hi * 1.001], [lo * 0.999]])).any()


def test_a_range_without_certified_gains_is_refused():
    sc = get_scenario("ring10", gain_low=6.0, gain_high=10.0)
    with pytest.raises(NoCertifiedGain, match=r"action range \[6, 10\].*\(0, 4\.44444"):
        ClosedLoopCertificate.for_scenario(sc)


def test_common_lyapunov_certifies_all_its_gains():
    cert = _cert("hetero_ring10")
    eng = cert.engine
    from agents.certificate import unit_operators

    a_unit, h_unit = unit_operators(eng)
    ks = np.array([np.full(10, 0.4), np.full(10, 0.9), np.clip(cert.centre, 0.05, 8)])
    rates = np.array([eng.stability(eng.gains(k)).rate for k in ks])
    p = common_lyapunov(a_unit, h_unit, ks, rates)
    for k in ks:
        gen = eng.generator(eng.gains(k), "dd")
        lstar = (gen.T @ p.reshape(-1)).reshape(eng.d, eng.d)
        assert np.linalg.eigvalsh(0.5 * (lstar + lstar.T)).max() < 0


def test_bad_input():
    cert = _cert("ring10")
    with pytest.raises(ValueError, match=r"gains must have shape \(B, 10\) or \(B, 1\)"):
        cert.project(np.ones((2, 3)))
    with pytest.raises(ValueError, match="p must be positive definite"):
        ClosedLoopCertificate(cert.engine, -cert.p, 0.1, centre=cert.centre)
    with pytest.raises(ValueError, match="rate must be a number >= 0"):
        ClosedLoopCertificate(cert.engine, cert.p, -1.0, centre=cert.centre)
    with pytest.raises(NoCertifiedGain, match="not a certified gain"):
        ClosedLoopCertificate(cert.engine, cert.p, cert.rate, centre=np.full(10, 8.0))
    with pytest.raises(ValueError, match="rate_fraction must be in"):
        ClosedLoopCertificate.for_scenario(get_scenario("ring10"), rate_fraction=1.0)
