"""The exact-optimal per-agent gains of ExactAgentReturn: exact gradient, kept optima."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

import agents.exact_return as exact_return
from agents.exact_return import ExactAgentReturn
from consensus_env.scenario.spec import get_scenario


def _small(n_agents: int = 5, **kw):
    sc = get_scenario(
        "hetero_ring10",
        graph_params={"num_agents": n_agents},
        sigma_links=[[0, 1, 1.0], [0, n_agents - 1, 0.8]],
        horizon=1.0,
        **kw,
    )
    ex = ExactAgentReturn(sc)
    net = sc.build_network()
    return sc, ex, sc.build_noise(net).bind(net, sc.state_dim).sigma ** 2


@pytest.mark.parametrize("n_agents", [4, 5, 6])
def test_value_and_gradient_are_the_return_and_its_derivative(n_agents: int) -> None:
    _, ex, s2 = _small(n_agents, effort_weight=0.01)
    k = np.random.default_rng(n_agents).uniform(0.3, 3.0, n_agents)
    value, grad = ex.value_and_gradient(k, s2)
    assert value == pytest.approx(ex(k, s2), rel=1e-12)
    eps = 1e-6
    fd = [(ex(k + eps * e, s2) - ex(k - eps * e, s2)) / (2 * eps) for e in np.eye(n_agents)]
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-9)


def test_optimal_gains_follow_the_exact_gradient_to_the_finite_difference_optimum(
    monkeypatch,
) -> None:
    sc, ex, s2 = _small()
    start = np.full(5, 0.7)
    lo, hi = sc.gain_range
    z0 = np.log(start)
    # The finite-difference L-BFGS-B over log(-return) (N + 1 returns per gradient).
    ref = optimize.minimize(
        ex._log_cost, z0, args=(s2,), method="L-BFGS-B", bounds=[(np.log(lo), np.log(hi))] * 5
    )
    calls = []
    monkeypatch.setattr(ExactAgentReturn, "__call__", lambda *a: calls.append(a) or 0.0)
    gains, value = ex.optimal_gains(s2, start, maxiter=200)
    assert calls == []  # no return without its gradient
    monkeypatch.undo()
    assert value == pytest.approx(ex(gains, s2), rel=1e-12)
    assert value == pytest.approx(-np.exp(ref.fun), rel=1e-9)
    assert value >= -np.exp(ref.fun) - 1e-9 * abs(value)
    np.testing.assert_allclose(np.log(gains), ref.x, atol=1e-3)


def test_optimal_gains_are_kept_per_argument(monkeypatch) -> None:
    _, ex, s2 = _small()
    runs = []
    real = ExactAgentReturn._optimise
    monkeypatch.setattr(
        ExactAgentReturn, "_optimise", lambda self, *a: runs.append(a) or real(self, *a)
    )
    monkeypatch.setattr(exact_return, "OPTIMA_CACHE", 2)
    g1, v1 = ex.optimal_gains(s2, np.full(5, 0.7), maxiter=5)
    g1[:] = -1.0  # the caller's copy: the kept optimum is not touched
    g2, v2 = ex.optimal_gains(s2, np.full(5, 0.7), maxiter=5)
    assert len(runs) == 1 and v2 == v1 and np.all(g2 > 0)
    ex.optimal_gains(s2, np.full(5, 0.7), maxiter=6)  # another maxiter
    ex.optimal_gains(s2 * 1.5, np.full(5, 0.7), maxiter=5)  # another sigma
    assert len(runs) == 3 and len(ex._optima) == 2  # least recent dropped
    g3, _ = ex.optimal_gains(s2, np.full(5, 0.7), maxiter=5)
    assert len(runs) == 4
    np.testing.assert_array_equal(g3, g2)  # deterministic: the same optimum again


def test_an_unstable_start_with_no_finite_return_stays_where_it_is() -> None:
    _, ex, s2 = _small()
    start = np.array([8.0, 0.05, 3.0, 8.0, 0.05])
    gains, value = ex.optimal_gains(s2 * 1e6, start)
    assert value == -np.inf
    np.testing.assert_array_equal(gains, np.exp(np.log(start)))
