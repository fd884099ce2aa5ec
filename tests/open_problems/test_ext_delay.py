"""Measurement delay: augmented-state moments vs Monte Carlo, Levin-May limit, trade-off."""

import numpy as np
import pytest

from consensus_env.exact.dense import MomentEngine
from consensus_env.model.network import make_network
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.open_problems.delay import (
    DelayedConsensus,
    check_delay,
    delay_tradeoff,
    noise_free_limit,
)

RING = make_network("ring", num_agents=5)
NOISE = HomogeneousNoise(0.5)


def test_no_delay_is_the_em_recursion():
    dc = DelayedConsensus(RING, NOISE, 0, h=0.05)
    eng = MomentEngine(RING, NOISE)
    assert dc.second_moment(2.0, 25) == pytest.approx(
        eng.em_moments(eng.gains(2.0), None, 0.05, 25).msd, rel=1e-12
    )


@pytest.mark.parametrize("coupling", ["independent", "symmetric"])
def test_augmented_moments_match_monte_carlo(coupling):
    dc = DelayedConsensus(RING, HomogeneousNoise(0.5, coupling), 3, h=0.05)
    # well inside the stable range (k_c = 1.5 symmetric, 2.5 independent), where
    # ||delta||^2 has light enough tails for a z-test
    run = dc.simulate(1.0, 60, paths=6000, record_every=12, seed=4)
    exact = dc.second_moment(1.0, 60)[run.steps]
    z = (run.msd - exact) / run.msd_se
    assert np.all(np.abs(z[1:]) < 4.5), z


def test_one_step_by_hand():
    """tau = 1, fixed x0 and constant history: step 2 uses delta(0) again."""
    dc = DelayedConsensus(make_network("complete", num_agents=2), NOISE, 1, h=0.1)
    x0 = np.array([[1.0], [-1.0]])  # delta = x1 - x2 = 2
    k, h, s2 = 1.5, 0.1, 0.25
    # delta(1) = delta(0)(1 - 2hk) + noise of variance 2 h k^2 s2 delta(0)^2
    m1 = 4.0 * ((1 - 2 * h * k) ** 2 + 2 * h * k * k * s2)
    # delta(2) = delta(1) - 2hk delta(0) + noise(delta(0)); E delta(1) delta(0) = 4 (1 - 2hk)
    m2 = m1 - 2 * 2 * h * k * 4 * (1 - 2 * h * k) + 4 * (2 * h * k) ** 2 + 4 * 2 * h * k * k * s2
    got = dc.second_moment(k, 2, x0=x0)  # ||delta||^2 = delta^2 / 2 for two agents
    assert got[1] == pytest.approx(m1 / 2, rel=1e-12)
    assert got[2] == pytest.approx(m2 / 2, rel=1e-12)


@pytest.mark.parametrize("tau", [0, 1, 2, 4])
def test_noise_free_threshold_is_levin_may(tau):
    dc = DelayedConsensus(RING, HomogeneousNoise(0.0), tau, h=0.05)
    assert dc.threshold() == pytest.approx(noise_free_limit(RING, tau, 0.05), rel=1e-5)


def test_wang_elia_tradeoff_gain_limit_and_best_rate_fall_with_delay():
    rows = delay_tradeoff(make_network("ring", num_agents=4), NOISE, [0, 2, 6], h=0.05)
    kc = [r["k_threshold"] for r in rows]
    rates = [r["rate"] for r in rows]
    assert kc[0] > kc[1] > kc[2] > 0
    assert rates[0] > rates[1] > rates[2] > 0
    assert all(r["k_threshold"] <= r["k_noise_free"] for r in rows)


@pytest.mark.parametrize("tau", [-1, 1.5, "2"])
def test_bad_delay(tau):
    with pytest.raises((ValueError, TypeError), match="delay tau"):
        check_delay(tau)
    with pytest.raises((ValueError, TypeError), match="delay tau"):
        DelayedConsensus(RING, NOISE, tau)
    assert check_delay(3.0) == 3
