"""Random link failures: exact moments (i.i.d. and Markov) vs Monte Carlo, thresholds."""

import numpy as np
import pytest

from consensus_env.model.network import make_network
from consensus_env.model.noise import ChannelNoise, HomogeneousNoise
from consensus_env.open_problems.link_failure import LinkFailures
from consensus_env.sim.dynamics import ConsensusSDE

RING = make_network("ring", num_agents=4)
NOISE = HomogeneousNoise(0.5)


@pytest.mark.parametrize("recover", [None, 0.25])
def test_exact_moments_match_monte_carlo(recover):
    lf = LinkFailures(RING, NOISE, 0.6, recover=recover, dt=0.2, substeps=8)
    assert lf.is_iid == (recover is None)
    run = lf.simulate(2.0, 15, paths=6000, seed=7)
    exact = lf.second_moment(2.0, 15)
    z = (run.msd - exact) / run.msd_se
    assert np.all(np.abs(z[1:]) < 4.5), z
    assert run.up_fraction.mean() == pytest.approx(0.6, abs=0.01)


def test_markov_recursion_against_enumerated_mode_sequences():
    """E[P_3] = sum over mode sequences of pi(m0) Pi(m0,m1) Pi(m1,m2) T(m2) T(m1) T(m0) P_0."""
    net = make_network("path", num_agents=3)
    lf = LinkFailures(net, NOISE, 0.6, recover=0.3, dt=0.2, substeps=4)
    tm = lf.interval_operators(1.7)
    modes = lf.modes()
    t = lf.link_transition
    pi0 = lf.stationary()

    def trans(a, b):
        return np.prod([t[int(modes[a, j]), int(modes[b, j])] for j in range(lf.M)])

    p0 = np.eye(2).ravel()
    total = np.zeros(4)
    for m0 in range(4):
        for m1 in range(4):
            for m2 in range(4):
                w = pi0[m0] * trans(m0, m1) * trans(m1, m2)
                total += w * (tm[m2] @ tm[m1] @ tm[m0] @ p0)
    assert lf.second_moment(1.7, 3)[3] == pytest.approx(total[0] + total[3], rel=1e-12)


def test_all_links_up_is_the_plain_integrator_chain():
    from consensus_env.exact.dense import MomentEngine

    lf = LinkFailures(RING, NOISE, 1.0, dt=0.1, substeps=5)
    sde = ConsensusSDE(RING, NOISE)
    x0 = np.random.default_rng(0).standard_normal((3, 4, 1))
    z = sde.draw_normals(np.random.default_rng(1), 3, 5)
    a = sde.integrate(x0, 0.1, z, gain=1.3).state
    b = sde.integrate(x0, 0.1, z, gain=1.3, channel_weight=np.ones((3, RING.num_channels))).state
    assert np.allclose(a, b, rtol=1e-12, atol=1e-14)
    eng = MomentEngine(RING, NOISE)
    em = eng.em_moments(eng.gains(1.3), None, 0.02, 15).msd
    assert lf.second_moment(1.3, 3) == pytest.approx(em[::5], rel=1e-10)


def test_down_links_carry_nothing():
    sde = ConsensusSDE(RING, NOISE)
    x0 = np.random.default_rng(0).standard_normal((2, 4, 1))
    z = sde.draw_normals(np.random.default_rng(1), 2, 5)
    res = sde.integrate(x0, 0.1, z, gain=1.0, channel_weight=np.zeros((2, 8)), measure=True)
    assert np.array_equal(res.state, x0)
    assert np.all(res.measurements == 0)


@pytest.mark.parametrize("p", [0.3, 0.8])
@pytest.mark.parametrize("recover", [None, 0.2])
def test_sde_threshold_does_not_depend_on_failures(p, recover):
    """tr P decreases by (2k - 2k^2 sigma^2 (N-1)/N) sum_{links up} E r^2 for every mode."""
    if recover is not None and recover * (1 - p) / p > 1:
        pytest.skip("infeasible chain")
    lf = LinkFailures(RING, NOISE, p, recover=recover)
    assert lf.threshold(exact=True, rtol=1e-5) == pytest.approx(4 / (3 * 0.25), rel=3e-5)
    sym = LinkFailures(RING, HomogeneousNoise(0.5, "symmetric"), p, recover=recover)
    assert sym.threshold(exact=True, rtol=1e-5) == pytest.approx(1 / 0.25, rel=3e-5)


def test_rate_falls_with_failures_and_heterogeneous_threshold_moves():
    rates = [LinkFailures(RING, NOISE, p).rate(1.5, exact=True) for p in (0.3, 0.6, 1.0)]
    assert 0 < rates[0] < rates[1] < rates[2]
    het = ChannelNoise(np.array([1.2, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 1.2]))
    ks = [LinkFailures(RING, het, p).threshold(exact=True, rtol=1e-5) for p in (0.3, 1.0)]
    assert ks[0] != pytest.approx(ks[1], rel=1e-3)


@pytest.mark.parametrize("p", [0.0, 1.2, -0.5])
def test_bad_probability(p):
    with pytest.raises(ValueError, match="p"):
        LinkFailures(RING, NOISE, p)


def test_bad_markov_and_size_limits():
    with pytest.raises(ValueError, match="P\\(up -> down\\)"):
        LinkFailures(RING, NOISE, 0.2, recover=0.9)
    with pytest.raises(ValueError, match="channel_weight"):
        sde = ConsensusSDE(RING, NOISE)
        sde.integrate(
            np.zeros((2, 4, 1)),
            0.1,
            np.zeros((1, 2, 8)),
            gain=1.0,
            channel_weight=-np.ones((2, 8)),
        )
    big = LinkFailures(make_network("complete", num_agents=7), NOISE, 0.5)
    with pytest.raises(ValueError, match="MAX_LINKS"):
        big.second_moment(1.0, 2)


def test_channel_weight_on_the_torch_backend_matches_numpy():
    pytest.importorskip("torch")
    w = (np.random.default_rng(2).random((4, RING.num_channels)) < 0.5).astype(float)
    x0 = np.random.default_rng(0).standard_normal((4, 4, 1))
    z = ConsensusSDE(RING, NOISE).draw_normals(np.random.default_rng(1), 4, 6)
    ref = ConsensusSDE(RING, NOISE).integrate(x0, 0.1, z, gain=1.1, channel_weight=w)
    tor = ConsensusSDE(RING, NOISE, backend="torch").integrate(
        x0, 0.1, z, gain=1.1, channel_weight=w
    )
    assert np.allclose(np.asarray(tor.state), ref.state, rtol=1e-10, atol=1e-12)
