"""Heavy-tail statistics against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from training.stats import bootstrap_ci, cvar, exceed_fraction, lower_quantile, tail_summary


def test_cvar_of_a_grid_is_the_mean_of_its_worst_values():
    r = np.arange(1.0, 101.0)  # worst 5 % of 100 values: 1..5
    assert cvar(r, 0.95) == pytest.approx(3.0)
    # n (1 - alpha) = 2.5: two whole samples and half of the third.
    assert cvar(np.arange(1.0, 51.0), 0.95) == pytest.approx((1 + 2 + 0.5 * 3) / 2.5)


def test_cvar_equals_rockafellar_uryasev_minimum():
    rng = np.random.default_rng(3)
    r = rng.standard_t(3, size=333)
    loss = -r
    cs = np.sort(loss)
    ru = min(c + np.maximum(loss - c, 0).mean() / 0.05 for c in cs)
    assert -cvar(r, 0.95) == pytest.approx(ru, rel=1e-12)


def test_cvar_of_normal_matches_closed_form():
    rng = np.random.default_rng(0)
    mu, s = 2.0, 3.0
    r = rng.normal(mu, s, size=400_000)
    z = sps.norm.ppf(0.05)
    exact = mu - s * sps.norm.pdf(z) / 0.05
    assert cvar(r, 0.95) == pytest.approx(exact, abs=0.03)
    assert lower_quantile(r, 0.10) == pytest.approx(mu + s * sps.norm.ppf(0.10), abs=0.03)


def test_bootstrap_ci_covers_known_mean_at_about_95_percent():
    rng = np.random.default_rng(1)
    hits = 0
    trials = 200
    for t in range(trials):
        x = rng.exponential(2.0, size=80)
        lo, hi = bootstrap_ci(x, n_resamples=999, seed=t)
        hits += lo <= 2.0 <= hi
    # Binomial(200, 0.95): 99.9 % of the mass in [179, 197]; BCa is close to nominal here.
    assert 179 <= hits <= 199


def test_paired_bootstrap_uses_pairs():
    rng = np.random.default_rng(2)
    common = rng.normal(0.0, 10.0, size=500)
    a = common + 1.0 + rng.normal(0.0, 0.1, size=500)
    b = common
    lo, hi = bootstrap_ci(a, b, seed=0)
    # Paired: the common part cancels, the interval is about +-2 * 0.1/sqrt(500).
    assert lo < 1.0 < hi
    assert hi - lo < 0.05
    lo_u, hi_u = bootstrap_ci(a - b, seed=0)
    assert lo == pytest.approx(lo_u, abs=5e-3) and hi == pytest.approx(hi_u, abs=5e-3)


def test_bootstrap_is_reproducible_and_handles_degenerate_samples():
    x = np.random.default_rng(5).normal(size=50)
    assert bootstrap_ci(x, seed=4) == bootstrap_ci(x, seed=4)
    assert bootstrap_ci(np.full(10, 3.0)) == (3.0, 3.0)
    assert all(np.isnan(bootstrap_ci([1.0])))
    with pytest.raises(ValueError, match="same length"):
        bootstrap_ci([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci(x, confidence=1.5)


def test_exceed_fraction_counts_episodes_above_start():
    d = np.array([[1.0, 0.5, 0.2], [1.0, 1.5, 0.1], [1.0, 1.0, 0.9], [1.0, 0.9, 2.0]])
    assert exceed_fraction(d) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="shape"):
        exceed_fraction(np.ones(3))


def test_tail_summary_keys_and_order():
    r = np.random.default_rng(7).normal(size=1000)
    s = tail_summary(r)
    assert set(s) == {"return_median", "return_q10", "return_q01", "return_cvar95", "return_min"}
    # The mean of the worst 5 % lies below the 5 % quantile, hence below the 10 % one.
    assert s["return_min"] <= s["return_cvar95"] <= lower_quantile(r, 0.05) <= s["return_q10"]
    assert s["return_q01"] <= s["return_q10"] <= s["return_median"]
