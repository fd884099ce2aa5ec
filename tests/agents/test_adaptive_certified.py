"""Certified adaptive k*: a conservative start, moves only on evidence, gains in the set."""

from __future__ import annotations

import numpy as np
import pytest

from agents import baselines as b
from agents.adaptive_certified import CertifiedAdaptiveKStar
from consensus_env.scenario.spec import get_scenario
from training.evaluate import rollout


def test_never_below_k_star_and_rises_where_sigma_is_smaller():
    # sigma_bar = 0.5 on one link, 0.1 on the nine others: k*(sigma_bar) is far too small.
    sc = get_scenario("ring10", noise="channel", sigma=0.1, sigma_links=[[0, 1, 0.5]])
    pol = CertifiedAdaptiveKStar(sc)
    ro = rollout(pol, sc, episodes=32, seed=0)
    k_pol = b.k_star_policy(sc)
    g = ro.gains  # (B, steps)
    assert np.all(g >= k_pol.gain * (1 - 1e-6))  # sigma_bar bounds the model's sigma
    assert np.median(g[:, -1]) > 1.5 * k_pol.gain
    # Every gain played lies in the closed-loop certified set.
    assert pol.certificate.contains(g.reshape(-1, 1)).all()
    k = rollout(k_pol, sc, episodes=32, seed=0).returns
    assert ro.returns.mean() > k.mean()


def test_never_far_below_k_star_where_k_star_is_right():
    # ring10: sigma = sigma_bar, so k* is the rate optimum; estimation noise must not cost.
    sc = get_scenario("ring10")
    k = rollout(b.k_star_policy(sc), sc, episodes=100, seed=0).returns
    a = rollout(CertifiedAdaptiveKStar(sc), sc, episodes=100, seed=0).returns
    assert a.mean() >= k.mean() - 0.05 * abs(k.mean())


def test_unknown_sigma_uses_the_confidence_cap_and_beats_nominal_k_star():
    sc = get_scenario("unknown_sigma")
    pol = CertifiedAdaptiveKStar(sc)
    assert pol.certificate is None and not pol.one_sided
    k = rollout(b.k_star_policy(sc), sc, episodes=100, seed=0).returns
    a = rollout(pol, sc, episodes=100, seed=0).returns
    assert a.mean() > k.mean()


def test_bad_input_and_unmodelled_scenarios():
    sc = get_scenario("ring10")
    with pytest.raises(ValueError, match="prior_rel_sd must be a finite number > 0"):
        CertifiedAdaptiveKStar(sc, prior_rel_sd=0.0)
    with pytest.raises(ValueError, match="needs multi_agent=True"):
        CertifiedAdaptiveKStar(sc, scope="local")
    with pytest.raises(ValueError, match="delay_steps=4"):
        CertifiedAdaptiveKStar(get_scenario("delay_ring10"))
