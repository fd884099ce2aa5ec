"""Adaptive baselines: the sigma estimator against its closed forms, exact returns."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils import seeding

from agents.adaptive import (
    AdaptiveExact,
    AdaptiveKStar,
    ExactAgentReturn,
    NoiseEstimator,
    estimator_moments,
)
from agents.base import StepContext
from agents.baselines import exact_expected_return, exact_optimal_constant
from consensus_env.envs.agent_batch import AgentBatch
from consensus_env.scenario.spec import get_scenario

FROZEN = dict(gain_low=0.0, gain_mapping="linear")


def _batch(sc, b, seed=0):
    ab = AgentBatch(sc, b)
    ab.reset(np.arange(b), [seeding.np_random(seed + s)[0] for s in range(b)])
    return ab


@pytest.mark.parametrize("link, sigma", [((2, 3), 0.3), ((0, 1), 1.2)])
def test_per_interval_statistics_match_closed_form_with_frozen_state(link, sigma):
    sc = get_scenario("hetero_ring10", **FROZEN)
    b = 20000
    ab = _batch(sc, b)
    net = ab.engine.network
    est = NoiseEstimator(net, sc.control_interval)
    n, d = est.statistics(ab.engine.measurements)  # the sensing interval: zero gain
    li = int(np.flatnonzero((net.links[:, 0] == link[0]) & (net.links[:, 1] == link[1]))[0])
    x = ab.engine.state[:, :, 0]
    r2 = (x[:, link[1]] - x[:, link[0]]) ** 2
    u, v = n[:, li] / r2, d[:, li] / r2
    m = estimator_moments(sigma, sc.control_interval)
    se = np.sqrt(m.numerator_var / b)
    assert abs(u.mean() - m.numerator_mean) < 4 * se
    assert abs(v.mean() - m.denominator_mean) < 4 * np.sqrt(m.denominator_var / b)
    # Sample variances: the relative sd of that of sigma^2 Z^2 is sqrt(56 / (4 b)) = 2.6 %.
    assert u.var() == pytest.approx(m.numerator_var, rel=0.12)
    assert v.var() == pytest.approx(m.denominator_var, rel=0.15)
    assert np.cov(u, v)[0, 1] == pytest.approx(m.covariance, rel=0.3)


def test_ratio_estimator_is_consistent_with_frozen_state():
    sc = get_scenario("ring10", sigma=0.5, action_mode="gain", horizon=20.0, **FROZEN)
    b = 16
    ab = _batch(sc, b, seed=7)
    est = NoiseEstimator(ab.engine.network, sc.control_interval)
    est.reset(b)
    est.update(ab.engine.measurements)
    zero = np.full((b, 10, 1), float(sc.action_from_gain(0.0)))
    for _ in range(199):
        ab.step(zero)
        est.update(ab.engine.measurements, np.zeros(b))
    # 200 intervals x 10 links per episode: relative sd of the pooled estimate ~ 0.05.
    s2 = est.pooled_sigma2()
    assert np.mean(s2) == pytest.approx(0.25, rel=0.05)
    ucb = est.pooled_sigma2(z=2.0)
    assert np.all(ucb > s2) and np.all(ucb < 1.5 * s2)


def test_feedback_correction_removes_the_bias_under_a_gain():
    sc = get_scenario(
        "ring10", sigma=0.5, action_mode="gain", gain_low=0.1, gain_high=10.0, gain_mapping="log"
    )
    b, k = 200, 2.2
    ab = _batch(sc, b, seed=3)
    net = ab.engine.network
    raw, fixed = NoiseEstimator(net, sc.control_interval), NoiseEstimator(net, sc.control_interval)
    raw.reset(b)
    fixed.reset(b)
    act = np.full((b, 10, 1), float(sc.action_from_gain(k)))
    for _ in range(20):
        ab.step(act)
        raw.update(ab.engine.measurements)
        fixed.update(ab.engine.measurements, np.full(b, k))
    pooled = lambda e: e.sums["n"].sum() / e.sums["d"].sum()  # noqa: E731
    # Uncorrected: biased by about 1 / (1 - k sigma^2) = 2.2; corrected: unbiased.
    assert pooled(raw) > 1.6 * 0.25
    assert pooled(fixed) == pytest.approx(0.25, rel=0.1)


def test_exact_agent_return_equals_the_moment_engine_return():
    sc = get_scenario("hetero_ring10", horizon=1.0)
    ex = ExactAgentReturn(sc)
    net = sc.build_network()
    sig2 = sc.build_noise(net).bind(net, 1).sigma ** 2
    k = np.random.default_rng(0).uniform(0.2, 4.0, 10)
    ref = exact_expected_return(sc, np.broadcast_to(k, (sc.max_steps, 10)))
    assert ex(k, sig2) == pytest.approx(ref, rel=1e-10)
    g, val = ex.optimal_gains(sig2, np.full(10, 0.7), maxiter=200)
    assert val == pytest.approx(ex(g, sig2))
    assert val >= ex(np.full(10, 0.7), sig2)
    # The noisy links' ends get the smallest gains.
    assert g[0] < g[5]


def test_policies_read_measurements_and_reject_bad_input():
    sc = get_scenario("hetero_ring10", horizon=1.0)
    ab = _batch(sc, 3)
    ctx = StepContext(step=np.zeros(3, int), measurements=ab.engine.measurements.copy())
    for pol in (
        AdaptiveKStar(sc, multi_agent=True, scope="local"),
        AdaptiveKStar(sc, multi_agent=True),
        AdaptiveExact(sc, multi_agent=True, refresh_steps=(0,)),
    ):
        pol.reset(3)
        act = pol.act(ab.observe(), ctx)
        assert act.shape == (3, 10, 1) and np.all(np.abs(act) <= 1)
    cen = AdaptiveExact(get_scenario("unknown_sigma"))
    assert np.all(np.diff(cen.table_gain) <= 1e-9)  # more noise, smaller optimal gain
    # At sigma = 0.5 the table gives ring10's exact-optimal constant gain (m.s. return).
    k05 = np.exp(np.interp(np.log(0.5), np.log(cen.table_sigma), np.log(cen.table_gain)))
    assert k05 == pytest.approx(exact_optimal_constant(get_scenario("ring10")).gain, rel=0.03)
    with pytest.raises(ValueError, match="measurements"):
        AdaptiveKStar(sc, multi_agent=True).act(ab.observe(), StepContext(step=np.zeros(3, int)))
    with pytest.raises(ValueError, match="independent"):
        AdaptiveKStar(get_scenario("ring10", coupling="symmetric"))
    with pytest.raises(ValueError, match="multi_agent"):
        AdaptiveKStar(sc, scope="local")
    with pytest.raises(ValueError, match="confidence_z"):
        AdaptiveKStar(sc, multi_agent=True, confidence_z=-1)


def test_sigma_averaged_return_is_the_quadrature_of_exact_returns():
    from agents.robust import averaged_return, exact_optimal_averaged_schedule

    sc = get_scenario("unknown_sigma", reward="ms", horizon=1.0, sigma_range=[0.5, 0.5 + 1e-9])
    ex = ExactAgentReturn(sc)
    ks = np.linspace(1.0, 3.0, sc.max_steps)
    sig, w = np.array([0.5]), np.array([1.0])
    ring = get_scenario("ring10", sigma=0.5, horizon=1.0)
    assert averaged_return(ex, ks, sig, w) == pytest.approx(exact_expected_return(ring, ks))
    wide = get_scenario("unknown_sigma", reward="ms", horizon=1.0)
    const, sched = exact_optimal_averaged_schedule(wide, segments=2, nodes=4)
    assert sched.exact_value >= const.exact_value - 1e-9
    with pytest.raises(ValueError, match="ms"):
        exact_optimal_averaged_schedule(get_scenario("unknown_sigma"))
