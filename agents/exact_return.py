"""Exact expected returns of constant per-agent gains at any per-channel ``sigma_e^2``.

:class:`ExactAgentReturn` is the objective of :class:`~agents.adaptive.AdaptiveExact`
and of the ``sigma``-averaged optima of :mod:`agents.robust`: the
scenario's episode return (equation (R) of :mod:`consensus_env.exact.returns`)
with the interval matrices of
:class:`~consensus_env.exact.returns.ChannelIntervalOperators`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import optimize

from agents.estimator import estimable_network
from consensus_env.exact.engine import MomentEngine
from consensus_env.exact.returns import ChannelIntervalOperators, operator_return
from consensus_env.scenario.spec import Scenario

__all__ = ["ExactAgentReturn", "best_log_gain"]


class ExactAgentReturn:
    """Exact expected return of constant per-agent gains for *any* per-channel ``sigma_e^2``.

    The same quantity as :func:`agents.baselines.exact_expected_return` (the
    Euler-Maruyama moment recursion at the scenario's step, from
    ``Q_0 = E[delta(0) delta(0)^T / ||delta(0)||^2]``): equation (R) of
    :mod:`consensus_env.exact.returns` with the interval matrices of
    :class:`~consensus_env.exact.returns.ChannelIntervalOperators`, so that a
    new estimate of the ``sigma_e`` costs one matrix power, not a new engine.

    Parameters
    ----------
    scenario : Scenario
        ``ms`` reward without clipping, normal initial states, fixed graph,
        scalar noise, independent channels, ``(N n)^2 <= 400``.
    """

    def __init__(self, scenario: Scenario) -> None:
        net = estimable_network(scenario)
        if scenario.reward != "ms" or scenario.reward_clip is not None:
            raise ValueError(
                "exact returns need the 'ms' reward without reward_clip, found "
                f"reward={scenario.reward!r}, reward_clip={scenario.reward_clip!r}"
            )
        n_agents, n = net.num_agents, scenario.state_dim
        if n_agents * n > 20:
            raise ValueError(
                f"ExactAgentReturn is dense in (N n)^2 = {(n_agents * n) ** 2}; at most 400 is "
                "supported"
            )
        self.scenario = scenario
        self.network = net
        self.operators = ChannelIntervalOperators(net, n, scenario.dt, scenario.substeps)
        eng = self.operators.engine
        self.h, self.substeps, self.n, self.N = scenario.dt, int(scenario.substeps), n, n_agents
        w_msd, w_drift = eng.readouts()
        self.weight = w_msd + scenario.drift_weight * w_drift
        self.q0 = self._initial_moment(scenario, eng).ravel()

    @staticmethod
    def _initial_moment(sc: Scenario, eng: MomentEngine) -> np.ndarray:
        n_agents, n = sc.num_agents, sc.state_dim
        if sc.init == "normal":
            # i.i.d. isotropic normal states: E[delta delta^T / ||delta||^2] = Pi / ((N-1) n).
            proj = np.eye(n_agents) - 1.0 / n_agents
            return np.kron(proj, np.eye(n)) / ((n_agents - 1) * n)
        rng = np.random.default_rng(12345)
        samples = np.stack([sc.sample_initial_state(rng) for _ in range(4096)])
        d = samples - samples.mean(axis=1, keepdims=True)
        norms = np.sqrt((d**2).sum(axis=(1, 2)))
        return eng.initial_moment(samples / np.maximum(norms, 1e-300)[:, None, None])

    def interval_operator(self, gains: np.ndarray, sigma2: np.ndarray) -> np.ndarray:
        """One control interval of recursion (EM) at gains ``k_i`` and channel ``sigma_e^2``."""
        return self.operators(gains, sigma2)

    def schedule_return(self, schedule: np.ndarray, sigma2: np.ndarray) -> float:
        """Equation (R) of a schedule of gains (one row per control step), without effort."""
        return operator_return(self.q0, self.weight, schedule, lambda k: self.operators(k, sigma2))

    def __call__(self, gains: np.ndarray, sigma2: np.ndarray) -> float:
        """Exact expected return of constant gains ``k_i`` (shape (N,) or scalar)."""
        sc = self.scenario
        k = np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,))
        total = self.schedule_return([gains] * sc.max_steps, sigma2)
        if not np.isfinite(total):
            return -np.inf
        return total - sc.effort_weight * sc.max_steps * float(np.mean(k**2))

    def optimal_gains(
        self, sigma2: np.ndarray, start: np.ndarray, *, maxiter: int = 40
    ) -> tuple[np.ndarray, float]:
        """Per-agent gains in the scenario's range maximising the exact return at ``sigma2``
        (L-BFGS-B over ``log k`` from ``start``, minimising ``log(-return)``: the cost
        grows exponentially with the gains past the m.s. limit, and its log keeps
        the line search out of cliffs)."""
        lo, hi = self.scenario.gain_range
        lo = max(lo, 1e-6)
        neg = self._log_cost

        z0 = np.log(np.clip(np.broadcast_to(start, (self.N,)), lo, hi))
        res = optimize.minimize(
            neg,
            z0,
            args=(sigma2,),
            method="L-BFGS-B",
            bounds=[(np.log(lo), np.log(hi))] * self.N,
            options={"maxiter": maxiter},
        )
        f0 = neg(z0, sigma2)
        z = res.x if res.fun <= f0 else z0
        return np.exp(z), -_exp_cost(min(res.fun, f0))

    def optimal_common_gain(self, sigma2: np.ndarray) -> tuple[float, float]:
        """The common gain maximising the exact return at ``sigma2`` (grid, then bounded)."""
        lo, hi = self.scenario.gain_range
        z, value = best_log_gain(lambda z: self._log_cost(np.array([z]), sigma2), lo, hi)
        return float(np.exp(z)), -_exp_cost(value)

    def _log_cost(self, z: np.ndarray, sigma2: np.ndarray) -> float:
        """``log(-return)`` at gains ``exp(z)`` (``1e3`` past float range)."""
        r = self(np.exp(z), sigma2)
        return float(np.log(-r)) if np.isfinite(r) and r < 0 else 1e3


def best_log_gain(
    log_cost: Callable[[float], float], lo: float, hi: float, grid: int = 25
) -> tuple[float, float]:
    """The ``z = log k`` in ``[log max(lo, 1e-6), log hi]`` minimising ``log_cost``:
    ``grid`` log-spaced gains, then bounded Brent between the best one's neighbours.

    Returns ``(z, log_cost(z))``.
    """
    zs = np.linspace(np.log(max(lo, 1e-6)), np.log(hi), grid)
    vals = [log_cost(z) for z in zs]
    i = int(np.argmin(vals))
    a, b = zs[max(i - 1, 0)], zs[min(i + 1, zs.size - 1)]
    res = optimize.minimize_scalar(log_cost, bounds=(a, b), method="bounded")
    z = float(res.x) if res.fun <= vals[i] else float(zs[i])
    return z, min(res.fun, vals[i])


def _exp_cost(log_cost: float) -> float:
    """The cost from its log; ``inf`` for the past-float-range marker ``1e3``."""
    return float(np.exp(log_cost)) if log_cost < 700 else float("inf")
