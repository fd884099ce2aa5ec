"""Exact second-moment engine: closed forms, the EM oracle against the integrator, limits."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env import (
    ChannelNoise,
    FunctionNoise,
    HomogeneousNoise,
    MatrixNoise,
    make_network,
    simulate,
)
from consensus_env.exact import dense as mom
from consensus_env.theory import two_agent_exact

Z = 4.0  # z-test threshold (several tests, fixed seeds)


def _two_agent_noise(s12: float, s21: float, coupling: str) -> ChannelNoise:
    # (receiver, sender): agent 0 measures 1 with sigma_21, agent 1 measures 0 with sigma_12.
    return ChannelNoise({(0, 1): s21, (1, 0): s12}, coupling=coupling)


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_two_agent_closed_forms(coupling: str) -> None:
    net = make_network("path", num_agents=2)
    s12, s21, k = 0.7, 1.1, 0.6
    noise = _two_agent_noise(s12, s21, coupling)
    x0 = np.array([[1.0, -2.0], [-0.5, 0.5]])
    r0 = float(((x0[0] - x0[1]) ** 2).sum())
    exact = two_agent_exact(s12, s21, k, coupling, diff0_sq=r0)
    t = np.array([0.0, 0.3, 1.7])
    got = mom.expected_disagreement(net, noise, t, k, state_dim=2, x0=x0)
    np.testing.assert_allclose(got, 0.5 * r0 * np.exp(exact.ms_exponent * t), rtol=1e-9)
    rate = mom.ms_decay_rate(net, noise, k, state_dim=2)
    assert rate.stable and rate.rate == pytest.approx(-exact.ms_exponent, rel=1e-9)
    cve = mom.consensus_value_error(net, noise, k, state_dim=2, x0=x0)
    assert cve == pytest.approx(exact.steady_state_error, rel=1e-8)


def _cases():
    ring = make_network("ring", num_agents=5)
    star = make_network("star", num_agents=4)
    sig = np.linspace(0.3, 1.1, ring.num_channels)
    mats = np.array([[0.5, 0.3], [-0.2, 0.4]])
    return [
        ("hetero-indep", ring, ChannelNoise(sig), 1, dict(gain=0.7)),
        ("hetero-sym", ring, ChannelNoise(sig, "symmetric"), 1, dict(gain=0.7)),
        ("homog-sym", ring, HomogeneousNoise(0.8, "symmetric"), 1, dict(gain=0.7)),
        ("per-agent", ring, ChannelNoise(sig), 1, dict(gain=np.linspace(0.2, 1.2, 5))),
        (
            "matrix",
            star,
            MatrixNoise(mats),
            2,
            dict(gain_matrix=np.array([[0.8, 0.2], [0.1, 0.6]])),
        ),
    ]


@pytest.mark.parametrize("name,net,noise,n,gain", _cases(), ids=[c[0] for c in _cases()])
def test_em_recursion_matches_integrator(name, net, noise, n, gain) -> None:
    """The key simulator oracle: exact EM moments vs Monte Carlo at the same step."""
    rng = np.random.default_rng(1)
    x0 = rng.standard_normal((net.num_agents, n))
    h, steps, paths = 0.05, 20, 4000
    em = mom.em_second_moment(net, noise, state_dim=n, x0=x0, h=h, steps=steps, **gain)
    g = gain.get("gain")
    sim_gain = np.broadcast_to(g, (paths, net.num_agents)) if np.ndim(g) == 1 else g
    sim = simulate(
        net,
        noise,
        sim_gain,
        gain_matrix=gain.get("gain_matrix"),
        state_dim=n,
        x0=x0,
        paths=paths,
        horizon=h * steps,
        dt=h,
        record_every=5,
        seed=7,
    )
    idx = np.arange(0, steps + 1, 5)
    z = (sim.msd - em.msd[idx]) / np.maximum(sim.msd_se, 1e-300)
    assert np.all(np.abs(z[1:]) < Z), z
    drift = ((sim.average - sim.average[:, :1]) ** 2).sum(axis=-1)
    se = drift.std(axis=0, ddof=1) / np.sqrt(paths)
    if name == "homog-sym":  # w_ij = w_ji and sigma_ij = sigma_ji: the average is conserved
        assert em.drift_ms[-1] < 1e-20 and drift.mean(axis=0)[-1] < 1e-20
    else:
        assert em.drift_ms[-1] > 1e-3
        zd = (drift.mean(axis=0)[1:] - em.drift_ms[idx][1:]) / se[1:]
        assert np.all(np.abs(zd) < Z), zd


def test_em_recursion_rejects_a_wrong_prediction() -> None:
    """The same z-test must be able to fail: a 30% wrong gain is detected."""
    net = make_network("ring", num_agents=5)
    noise = HomogeneousNoise(0.9)
    x0 = np.arange(5.0)[:, None]
    em = mom.em_second_moment(net, noise, 0.65, x0=x0, h=0.05, steps=20)
    sim = simulate(net, noise, 0.5, x0=x0, paths=4000, horizon=1.0, dt=0.05, record_every=20)
    assert abs(sim.msd[-1] - em.msd[-1]) / sim.msd_se[-1] > Z


@pytest.mark.parametrize("name,net,noise,n,gain", _cases(), ids=[c[0] for c in _cases()])
def test_em_converges_to_continuous(name, net, noise, n, gain) -> None:
    """Structured EM recursion and the dense generator are independent codes: the
    EM moment approaches the ODE solution linearly in h."""
    x0 = np.random.default_rng(2).standard_normal((net.num_agents, n))
    t_end = 1.0
    cont = mom.expected_disagreement(net, noise, [t_end], state_dim=n, x0=x0, **gain)[0]
    errs = []
    for steps in (100, 200, 400):
        em = mom.em_second_moment(
            net, noise, state_dim=n, x0=x0, h=t_end / steps, steps=steps, **gain
        )
        errs.append(abs(em.msd[-1] - cont))
    assert errs[2] < 2e-2 * cont
    assert 1.6 < errs[0] / errs[1] < 2.5 and 1.6 < errs[1] / errs[2] < 2.5


def test_continuous_moments_match_monte_carlo() -> None:
    net = make_network("grid", rows=2, cols=3)
    noise = HomogeneousNoise(0.8)
    x0 = np.random.default_rng(3).standard_normal((6, 1))
    sim = simulate(net, noise, 0.6, x0=x0, paths=4000, horizon=1.0, dt=1e-3, record_every=500)
    exact = mom.expected_disagreement(net, noise, sim.times, 0.6, x0=x0)
    z = (sim.msd - exact) / np.maximum(sim.msd_se, 1e-300)
    assert np.all(np.abs(z[1:]) < Z)


def test_matrix_free_matches_dense() -> None:
    net = make_network("ring", num_agents=6)
    noise = MatrixNoise(np.array([[0.5, 0.3], [-0.2, 0.4]]), "symmetric")
    eng = mom.MomentEngine(net, noise, 2)
    km = eng.gains(np.linspace(0.3, 0.9, 6))
    x0 = np.random.default_rng(4).standard_normal((6, 2))
    dense = eng.msd(km, [0.4, 1.5], x0)
    st = eng.stability(km)
    eng.dense = False
    np.testing.assert_allclose(eng.msd(km, [0.4, 1.5], x0), dense, rtol=1e-7)
    assert eng.stability(km).abscissa == pytest.approx(st.abscissa, rel=1e-6)


def test_noise_action_matches_dense_tensor_and_adjoint() -> None:
    net = make_network("star", num_agents=4)
    for coupling in ("independent", "symmetric"):
        noise = ChannelNoise(
            np.linspace(0.2, 1.0, net.num_channels)[net.channel_link]
            if coupling == "symmetric"
            else np.linspace(0.2, 1.0, 6),
            coupling,
        )
        eng = mom.MomentEngine(net, noise, 1)
        km = eng.gains(np.array([0.3, 0.5, 0.7, 0.9]))
        q = np.random.default_rng(5).standard_normal((4, 4))
        g = eng.diffusion_tensor(km)
        np.testing.assert_allclose(
            eng.noise_action(q, km), np.einsum("cij,jk,clk->il", g, q, g), atol=1e-14
        )
        np.testing.assert_allclose(
            eng._noise_adjoint(q, km), np.einsum("cji,jk,ckl->il", g, q, g), atol=1e-14
        )


@pytest.mark.parametrize(
    "spec,params",
    [
        ("ring", dict(num_agents=7)),
        ("star", dict(num_agents=5)),
        ("path", dict(num_agents=4)),
        ("complete", dict(num_agents=5)),
        ("grid", dict(rows=2, cols=3)),
    ],
)
def test_corollary_4_1_threshold_from_spectral_abscissa(spec, params) -> None:
    net = make_network(spec, **params)
    sigma = 0.7
    kc = mom.ms_gain_threshold(net, HomogeneousNoise(sigma))
    big_n = net.num_agents
    assert kc == pytest.approx(big_n / ((big_n - 1) * sigma**2), rel=1e-7)
    assert not mom.ms_decay_rate(net, HomogeneousNoise(sigma), -0.01).stable


def test_consensus_value_error_per_agent_gains_matches_long_em_run() -> None:
    net = make_network("path", num_agents=4)
    noise = ChannelNoise(np.linspace(0.3, 1.0, net.num_channels))
    ks = np.array([0.3, 0.9, 0.5, 0.7])
    x0 = np.array([[1.0], [0.0], [-2.0], [0.5]])
    cve = mom.consensus_value_error(net, noise, ks, x0=x0)
    em = mom.em_second_moment(net, noise, ks, x0=x0, h=2e-3, steps=20000)
    assert em.msd[-1] < 1e-7
    assert em.drift_ms[-1] == pytest.approx(cve, rel=5e-3)
    # A common gain keeps the mean of the average fixed; per-agent gains do not.
    em0 = mom.em_second_moment(net, HomogeneousNoise(0.0), ks, x0=x0, h=1e-2, steps=2000)
    x = x0[:, 0].copy()
    lap = net.laplacian()
    for _ in range(2000):
        x = x - 1e-2 * ks * (lap @ x)
    assert em0.drift_ms[-1] == pytest.approx((x.mean() - x0.mean()) ** 2, rel=1e-9)
    assert em0.drift_ms[-1] > 1e-3


def test_schedule_cost_is_the_integral_of_the_moments() -> None:
    net = make_network("ring", num_agents=5)
    noise = HomogeneousNoise(0.8)
    x0 = np.random.default_rng(6).standard_normal((5, 1))
    eng = mom.MomentEngine(net, noise, 1)
    ks = [0.4, 1.1, 0.7]
    taus = [0.5, 0.3, 0.7]
    cost = eng.schedule_cost([eng.gains(k) for k in ks], taus, x0)
    # Prefix costs increase (the integrand is positive) and add up to the total.
    prefix = 0.0
    for s in range(1, 4):
        c = eng.schedule_cost([eng.gains(k) for k in ks[:s]], taus[:s], x0)
        assert c > prefix
        prefix = c
    assert prefix == pytest.approx(cost)
    # One segment: the trapezoid quadrature of E||delta(t)||^2.
    t = np.linspace(0, taus[0], 4001)
    m = eng.msd(eng.gains(ks[0]), t, x0)
    quad = float(np.sum((m[1:] + m[:-1]) / 2 * np.diff(t)))
    one = eng.schedule_cost([eng.gains(ks[0])], [taus[0]], x0)
    assert one == pytest.approx(quad, rel=1e-6)
    term = eng.schedule_cost([eng.gains(ks[0])], [taus[0]], x0, terminal_weight=1.0) - one
    assert term == pytest.approx(m[-1], rel=1e-9)
    # Two segments: the second starts from the exact moment at the end of the first.
    two = eng.schedule_cost([eng.gains(ks[0]), eng.gains(ks[1])], taus[:2], x0)
    mid = eng.second_moment(eng.gains(ks[0]), [taus[0]], x0)[0]
    l_chol = np.linalg.cholesky(mid + 1e-12 * np.eye(5))
    # Q = L L^T is the moment of the deterministic batch of states sqrt(5) L[:, j].
    xs = np.sqrt(5) * l_chol.T[:, :, None]
    rest = eng.schedule_cost([eng.gains(ks[1])], [taus[1]], xs)
    assert two == pytest.approx(one + rest, rel=1e-6)


def test_optimisers() -> None:
    net = make_network("path", num_agents=2)
    noise = HomogeneousNoise(0.8)
    best = mom.optimal_constant_gain(net, noise, objective="rate")
    # N = 2: rate 4k - 2 k^2 sigma^2, maximised at k = 1/sigma^2.
    assert best.gain == pytest.approx(1 / 0.64, rel=1e-5)
    ring = make_network("ring", num_agents=5)
    hn = ChannelNoise(np.linspace(0.3, 1.2, ring.num_channels))
    const = mom.optimal_constant_gain(ring, hn, objective="rate")
    for k in np.linspace(0.05, 2.0, 25):
        assert mom.ms_decay_rate(ring, hn, k).rate <= const.value + 1e-9
    agents = mom.optimal_agent_gains(ring, hn, objective="rate")
    assert agents.value >= const.value - 1e-12
    assert mom.ms_decay_rate(ring, hn, agents.gain).rate == pytest.approx(agents.value)
    sched = mom.optimal_schedule(ring, hn, horizon=2.0, segments=3, consensus_weight=5.0)
    cconst = mom.optimal_constant_gain(
        ring, hn, objective="cost", horizon=2.0, consensus_weight=5.0
    )
    assert sched.value <= cconst.value + 1e-12
    assert mom.expected_cost(
        ring, hn, list(sched.gain), [2 / 3] * 3, consensus_weight=5.0
    ) == pytest.approx(sched.value)


def test_bad_inputs() -> None:
    net = make_network("ring", num_agents=4)
    with pytest.raises(TypeError, match="linear noise"):
        mom.MomentEngine(net, FunctionNoise(lambda r: 0.5 * r, 0.5))
    with pytest.raises(ValueError, match="per-agent"):
        mom.ms_decay_rate(net, HomogeneousNoise(0.5), np.ones(3))
    with pytest.raises(TypeError, match="exactly one"):
        mom.ms_decay_rate(net, HomogeneousNoise(0.5))
    with pytest.raises(ValueError, match="not mean-square stable"):
        mom.consensus_value_error(net, HomogeneousNoise(1.0), 5.0)
    big = make_network("ring", num_agents=60)
    eng = mom.MomentEngine(big, HomogeneousNoise(0.5))
    assert not eng.dense
    with pytest.raises(ValueError, match="DENSE_MOMENT_LIMIT"):
        eng.schedule_cost([eng.gains(0.5)], [1.0])
    st = eng.stability(eng.gains(0.5))  # matrix-free path still works
    kc = 60 / (59 * 0.25)
    assert st.stable and not eng.stability(eng.gains(1.05 * kc)).stable
    with pytest.raises(ValueError, match="MATRIX_FREE_MOMENT_LIMIT"):
        mom.MomentEngine(make_network("ring", num_agents=2100), HomogeneousNoise(0.5))


def test_full_second_moment_per_agent_gains() -> None:
    net = make_network("path", num_agents=4)
    noise = ChannelNoise(np.linspace(0.3, 1.0, net.num_channels))
    eng = mom.MomentEngine(net, noise, 1)
    km = eng.gains(np.array([0.3, 0.9, 0.5, 0.7]))
    x0 = np.array([[1.0], [0.0], [-2.0], [0.5]])
    q = eng.second_moment(km, [0.0, 0.7, 400.0], x0)
    xc = x0[:, 0] - x0.mean()
    np.testing.assert_allclose(q[0], np.outer(xc, xc), atol=1e-14)
    proj = np.eye(4) - 0.25
    assert np.trace(proj @ q[1]) == pytest.approx(eng.msd(km, [0.7], x0)[0], rel=1e-9)
    # Long run: everything is the drift of the average, E||x* - avg0||^2 = sum(Q) / N^2.
    assert q[2].sum() / 16 == pytest.approx(eng.consensus_value_error(km, x0), rel=1e-6)
    em = eng.em_moments(km, x0, 1e-3, 700)
    assert q[1].sum() / 16 == pytest.approx(em.drift_ms[-1], rel=5e-3)


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_interval_operator_equals_em_recursion(coupling: str) -> None:
    """The assembled interval matrix reproduces ``substeps`` steps of recursion (EM)."""
    from consensus_env.exact.dense import MomentEngine
    from consensus_env.model.network import make_network
    from consensus_env.model.noise import MatrixNoise

    net = make_network("star", num_agents=4)
    rng = np.random.default_rng(3)
    noise = MatrixNoise(rng.uniform(-0.5, 0.5, (net.num_channels, 2, 2)), coupling)
    eng = MomentEngine(net, noise, 2)
    q = eng.initial_moment(rng.standard_normal((6, 4, 2)))
    k = rng.uniform(0.2, 1.5, 4)
    moments, q_end = eng.em_propagate(eng.gains(k), q, 0.02, 7)
    op = eng.em_interval_operator(k, 0.02, 7)
    np.testing.assert_allclose((op @ q.ravel()).reshape(q.shape), q_end, rtol=1e-12, atol=1e-14)
    w_msd, w_drift = eng.readouts()
    assert w_msd @ q_end.ravel() == pytest.approx(moments.msd[-1], rel=1e-12)
    assert w_drift @ q_end.ravel() == pytest.approx(moments.drift_ms[-1], rel=1e-12, abs=1e-15)


def test_minimise_gains_is_the_one_optimiser() -> None:
    """Grid + Brent for a constant (surviving an infinite region), L-BFGS-B for a vector."""
    from consensus_env.exact.dense import minimise_gains

    def cost(k: float) -> float:
        return (k - 1.3) ** 2 if k < 3.0 else np.inf

    best = minimise_gains(cost, (0.0, 4.0))
    assert best.gain == pytest.approx(1.3, abs=1e-6) and best.success
    target = np.array([0.5, 1.0, 2.5])

    def vector_cost(x: np.ndarray) -> float:
        return float(((x - target) ** 2).sum())

    vec = minimise_gains(
        lambda k: vector_cost(np.full(3, k)), (0.0, 4.0), vector_cost=vector_cost, size=3
    )
    np.testing.assert_allclose(vec.gain, target, atol=1e-5)
    assert vec.value == pytest.approx(0.0, abs=1e-9)
    # fallback: a vector phase that cannot beat the constant keeps the constant.
    worse = minimise_gains(cost, (0.0, 4.0), vector_cost=lambda x: 10.0, size=2)
    np.testing.assert_array_equal(worse.gain, np.full(2, best.gain))


def test_integrated_disagreement_is_the_integral_of_the_msd() -> None:
    from consensus_env.exact.dense import MomentEngine

    net = make_network("ring", num_agents=4)
    eng = MomentEngine(net, HomogeneousNoise(0.3), 1)
    km = eng.gains(1.0)
    x0 = np.array([[1.0], [-0.5], [0.25], [2.0]])
    from scipy.integrate import simpson

    t = np.linspace(0.0, 40.0, 8001)
    want = float(simpson(eng.msd(km, t, x0), x=t))
    assert eng.integrated_disagreement(km, x0) == pytest.approx(want, rel=1e-5)
