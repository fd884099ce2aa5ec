"""Channel-factor laws: moments, the dithered quantiser itself, bad input."""

import math

import numpy as np
import pytest

from consensus_env.open_problems.laws import (
    BernoulliFading,
    DitheredLogQuantizer,
    GaussianFactor,
    StudentTFactor,
    make_law,
)


@pytest.mark.parametrize(
    "law",
    [
        BernoulliFading(0.3),
        BernoulliFading(0.6, "unbiased"),
        DitheredLogQuantizer(0.4),
        GaussianFactor(0.7, mean=0.9),
        StudentTFactor(5.0, 0.3),
    ],
)
def test_sampled_factor_has_the_stated_mean_and_variance(law):
    c = law.sample(np.random.default_rng(1), (400_000,))
    se_mean = math.sqrt(law.variance / c.size)
    assert abs(c.mean() - law.mean) < 5 * se_mean + 1e-12
    # variance of the sample variance needs the 4th moment; use the sample one
    se_var = np.std((c - law.mean) ** 2) / math.sqrt(c.size)
    assert abs(c.var() - law.variance) < 5 * se_var + 1e-12


def test_bernoulli_variants():
    assert BernoulliFading(0.7).mean == 0.7
    assert BernoulliFading(0.7).variance == pytest.approx(0.21)
    law = BernoulliFading(0.7, "unbiased")
    assert (law.mean, law.variance) == (1.0, pytest.approx(0.3 / 0.7))
    assert np.all(BernoulliFading(1.0).standardized(np.random.default_rng(0), (5,)) == 0)
    c = BernoulliFading(0.5).sample(np.random.default_rng(0), (100,))
    assert set(np.unique(c)) <= {0.0, 1.0}


def test_quantiser_variance_closed_form_by_quadrature():
    rho = 0.3
    f = (np.arange(200_000) + 0.5) / 200_000  # log_rho s uniform
    s = rho**f
    assert np.mean((1 - s) * (s - rho) / s**2) == pytest.approx(
        DitheredLogQuantizer(rho).variance, rel=1e-8
    )


@pytest.mark.parametrize("value", [0.013, 1.0, -7.5, 123.4])
def test_dithered_quantiser_is_unbiased_with_value_independent_error_law(value):
    law = DitheredLogQuantizer(0.5)
    rng = np.random.default_rng(3)
    v = np.full((200_000, 1), value)  # last axis: the (1-d) vector
    q = law.quantize(v, rng)
    eta = (q / v - 1.0)[:, 0]
    # the quantiser outputs levels of the dithered grid: |q| / |v| in [rho, 1/rho]
    assert np.all(np.abs(q) >= 0.5 * abs(value) - 1e-12)
    assert np.all(np.abs(q) <= abs(value) / 0.5 + 1e-12)
    se = math.sqrt(law.variance / eta.size)
    assert abs(eta.mean()) < 5 * se
    assert eta.var() == pytest.approx(law.variance, rel=0.02)
    # same law as the sampler the integrator uses (two-sample KS)
    from scipy.stats import ks_2samp

    other = law.standardized(np.random.default_rng(4), (200_000,)) * math.sqrt(law.variance)
    assert ks_2samp(eta, other).pvalue > 1e-4


def test_quantiser_is_radial_on_vectors_and_keeps_zero():
    law = DitheredLogQuantizer(0.5)
    v = np.array([[3.0, 4.0], [0.0, 0.0]])
    q = law.quantize(v, np.random.default_rng(0))
    assert np.allclose(q[0] / np.linalg.norm(q[0]), v[0] / 5.0)
    assert np.all(q[1] == 0)


@pytest.mark.parametrize("p", [0.0, -0.1, 1.5, float("nan")])
def test_bernoulli_rejects_p_outside_unit_interval(p):
    with pytest.raises(ValueError, match="p"):
        BernoulliFading(p)


def test_infinite_variance_is_refused():
    with pytest.raises(ValueError, match="infinite variance"):
        StudentTFactor(2.0)
    with pytest.raises(ValueError, match="rho"):
        DitheredLogQuantizer(1.0)
    with pytest.raises(ValueError, match="variant"):
        BernoulliFading(0.5, "mean-one")


def test_make_law_from_mappings():
    assert isinstance(make_law({"kind": "bernoulli", "p": 0.4}), BernoulliFading)
    with pytest.raises(ValueError, match="kind"):
        make_law({"kind": "cauchy"})
    with pytest.raises(TypeError, match="bad parameters"):
        make_law({"kind": "bernoulli", "q": 0.4})
    with pytest.raises(TypeError, match="mapping"):
        make_law(0.5)
