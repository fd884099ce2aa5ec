"""Discrete-time consensus: exact recursion vs Monte Carlo, closed forms, threshold."""

import numpy as np
import pytest

from consensus_env.model.network import make_network
from consensus_env.open_problems.discrete import (
    DiscreteConsensus,
    circulant_threshold,
    continuous_limit,
    is_circulant,
    two_agent_threshold,
)
from consensus_env.open_problems.laws import BernoulliFading, DitheredLogQuantizer, GaussianFactor

RING = make_network("ring", num_agents=6)


@pytest.mark.parametrize(
    ("law", "coupling"),
    [
        (BernoulliFading(0.6), "independent"),
        (BernoulliFading(0.6, "unbiased"), "symmetric"),
        (DitheredLogQuantizer(0.4), "independent"),
    ],
)
def test_exact_recursion_matches_monte_carlo(law, coupling):
    dc = DiscreteConsensus(RING, law, coupling=coupling)
    eps = 0.8 * dc.threshold()
    run = dc.simulate(eps, 20, paths=6000, record_every=5, seed=11)
    exact = dc.second_moment(eps, 20)[run.steps]
    z = (run.msd - exact) / run.msd_se
    assert np.all(np.abs(z[1:]) < 4.5), z


def test_recursion_is_the_chain_step_by_step_for_one_path():
    """With a fixed x0 and one step the exact moment is an explicit average over theta."""
    net = make_network("path", num_agents=3)
    law = BernoulliFading(0.5)
    dc = DiscreteConsensus(net, law)
    x0 = np.array([[0.0], [1.0], [3.0]])
    eps = 0.4
    # enumerate the 2^4 channel outcomes of one step
    rec, snd = net.receivers, net.senders
    total = 0.0
    for bits in range(2**net.num_channels):
        theta = np.array([(bits >> e) & 1 for e in range(net.num_channels)], float)
        x = x0[:, 0].copy()
        for e in range(net.num_channels):
            x[rec[e]] += eps * theta[e] * (x0[snd[e], 0] - x0[rec[e], 0])
        total += ((x - x.mean()) ** 2).sum() / 2**net.num_channels
    assert dc.second_moment(eps, 1, x0=x0)[1] == pytest.approx(total, rel=1e-12)


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
@pytest.mark.parametrize("law", [BernoulliFading(0.3), DitheredLogQuantizer(0.6)])
def test_two_agent_closed_form(law, coupling):
    dc = DiscreteConsensus(make_network("complete", num_agents=2), law, coupling=coupling)
    assert dc.threshold() == pytest.approx(two_agent_threshold(law, coupling), rel=1e-8)


def test_two_agent_fading_values():
    assert two_agent_threshold(BernoulliFading(0.5)) == pytest.approx(2 / 1.5)
    assert two_agent_threshold(BernoulliFading(0.5), "symmetric") == pytest.approx(1.0)


@pytest.mark.parametrize("n_agents", [5, 8])
@pytest.mark.parametrize("law", [BernoulliFading(0.7), DitheredLogQuantizer(0.3)])
def test_circulant_closed_form(n_agents, law):
    for net in (
        make_network("ring", num_agents=n_agents),
        make_network("complete", num_agents=n_agents),
    ):
        assert is_circulant(net)
        dc = DiscreteConsensus(net, law)
        assert dc.threshold() == pytest.approx(circulant_threshold(net, law), rel=1e-8)


def test_circulant_closed_form_refuses_other_graphs():
    assert not is_circulant(make_network("star", num_agents=5))
    with pytest.raises(ValueError, match="circulant"):
        circulant_threshold(make_network("star", num_agents=5), BernoulliFading(0.5))


def test_threshold_is_the_stability_boundary_and_rate_is_maximal_inside():
    dc = DiscreteConsensus(RING, BernoulliFading(0.5))
    ec = dc.threshold()
    assert dc.spectral_radius(0.999 * ec) < 1 < dc.spectral_radius(1.001 * ec)
    e_opt, r_opt = dc.optimal_step()
    assert 0 < e_opt < ec and r_opt > 0
    assert r_opt >= max(dc.rate(e) for e in np.linspace(0.05, 0.95, 19) * ec) - 1e-9


def test_threshold_grows_with_reception_probability():
    ths = [DiscreteConsensus(RING, BernoulliFading(p)).threshold() for p in (0.2, 0.5, 0.8)]
    assert ths[0] > 0 and ths[0] * 0.2 < ths[1] * 0.5 < ths[2] * 0.8  # in units of eps p


def test_noise_free_limit_is_the_mean_stability_limit():
    dc = DiscreteConsensus(RING, GaussianFactor(0.0))
    lam_max = RING.spectrum().eigenvalues[-1]
    assert dc.threshold() == pytest.approx(2 / lam_max, rel=1e-6)


def test_continuous_limit_tends_to_corollary_4_1():
    net, sigma = make_network("ring", num_agents=5), 0.5
    rows = continuous_limit(net, sigma, [0.1, 1e-2, 1e-3])
    kc = 5 / (4 * sigma**2)
    errs = [abs(r["k_threshold"] - kc) for r in rows]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.01 * kc


def test_draws_do_not_depend_on_the_step_size():
    dc = DiscreteConsensus(RING, BernoulliFading(0.5))
    a = dc.simulate(0.2, 3, paths=8, seed=5)
    b = dc.simulate(0.2, 3, paths=8, seed=5)
    assert np.array_equal(a.disagreement, b.disagreement)
    c = dc.simulate(0.7, 3, paths=8, seed=5)
    assert np.array_equal(a.disagreement[:, 0], c.disagreement[:, 0])
