"""Sample Lyapunov exponents against the exact two-agent GBM exponent."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env import FunctionNoise, HomogeneousNoise, make_network
from consensus_env.sim.lyapunov import sample_lyapunov_exponent
from consensus_env.theory import two_agent_exact


@pytest.mark.parametrize(
    "coupling,k", [("independent", 0.8), ("symmetric", 0.5), ("independent", -3.5)]
)
def test_two_agent_exponent(coupling: str, k: float) -> None:
    net = make_network("path", num_agents=2)
    est = sample_lyapunov_exponent(
        net, HomogeneousNoise(0.8, coupling), k, paths=200, horizon=20.0, dt=2e-3, seed=3
    )
    exact = two_agent_exact(0.8, 0.8, k, coupling).lyapunov_exponent
    ell, se = est.extrapolated
    assert abs(ell - exact) < 4 * se + 0.02
    assert est.step_difference is not None and est.half_step.dt == pytest.approx(est.dt / 2)


def test_estimator_detects_a_wrong_exponent() -> None:
    net = make_network("path", num_agents=2)
    est = sample_lyapunov_exponent(
        net, HomogeneousNoise(0.8), 0.8, paths=200, horizon=20.0, dt=2e-3, seed=4, check_step=False
    )
    wrong = -(2 * 0.8 + 0.8**2 * 0.64 / 2)  # the symmetric-coupling factor used wrongly
    assert abs(est.exponent - wrong) > 4 * est.se


def test_renormalisation_interval_does_not_change_the_path() -> None:
    """delta dynamics is linear: renormalising every 0.5 or every 1.0 time units with the
    same Brownian stream gives the same per-path exponents (up to rounding)."""
    net = make_network("ring", num_agents=4)
    kw = dict(paths=16, horizon=4.0, dt=0.01, seed=1, check_step=False, burn_in=1.0)
    a = sample_lyapunov_exponent(net, HomogeneousNoise(0.5), 0.5, interval=0.5, **kw)
    b = sample_lyapunov_exponent(net, HomogeneousNoise(0.5), 0.5, interval=1.0, **kw)
    np.testing.assert_allclose(a.per_path, b.per_path, rtol=1e-9)
    assert a.ci[0] < a.exponent < a.ci[1]


def test_rejects_nonlinear_noise() -> None:
    net = make_network("ring", num_agents=4)
    with pytest.raises(TypeError, match="linear"):
        sample_lyapunov_exponent(net, FunctionNoise(lambda r: 0.3 * np.tanh(r), 0.3), 0.5)
