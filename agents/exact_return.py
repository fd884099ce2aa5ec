"""Exact expected returns of constant per-agent gains at any per-channel ``sigma_e^2``.

:class:`ExactAgentReturn` is the objective of :class:`~agents.adaptive.AdaptiveExact`
and of the ``sigma``-averaged optima of :mod:`agents.robust`: the
scenario's episode return (equation (R) of :mod:`consensus_env.exact.returns`)
with the interval matrices of
:class:`~consensus_env.exact.returns.ChannelIntervalOperators`.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np
from scipy import optimize

from agents.estimator import estimable_network
from consensus_env.exact.engine import MomentEngine
from consensus_env.exact.returns import (
    ChannelIntervalOperators,
    constant_return,
    operator_return,
)
from consensus_env.scenario.spec import Scenario

__all__ = ["OPTIMA_CACHE", "ExactAgentReturn", "best_log_gain"]

#: Results of :meth:`ExactAgentReturn.optimal_gains` kept per instance (least recent dropped).
OPTIMA_CACHE = 4096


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
        self._optima: OrderedDict[tuple[bytes, bytes, int], tuple[np.ndarray, float]] = (
            OrderedDict()
        )
        self._last_log_cost: tuple[tuple[bytes, bytes], float, np.ndarray] | None = None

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
        """Exact expected return of constant gains ``k_i`` (shape (N,) or scalar): (R) of
        one interval matrix applied ``max_steps`` times, minus the effort."""
        sc = self.scenario
        k = np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,))
        total = constant_return(self.q0, self.weight, self.operators(gains, sigma2), sc.max_steps)
        if not np.isfinite(total):
            return -np.inf
        return total - sc.effort_weight * sc.max_steps * float(np.mean(k**2))

    def value_and_gradient(
        self, gains: np.ndarray, sigma2: np.ndarray
    ) -> tuple[float, np.ndarray]:
        """The return of :meth:`__call__` (up to rounding) and its exact gradient in ``k_i``.

        ``R(k) = -J(k) - c T mean_i k_i^2`` with ``J`` and ``dJ/dk`` from the
        adjoint sweep of
        :meth:`~consensus_env.exact.returns.ChannelIntervalOperators.constant_cost`,
        so ``dR/dk_i = -dJ/dk_i - 2 c T k_i / N``; ``(-inf, 0)`` past float range.
        """
        sc = self.scenario
        k = np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,))
        cost, grad = self.operators.constant_cost(k, sigma2, self.q0, self.weight, sc.max_steps)
        if not np.isfinite(cost):
            return -np.inf, np.zeros(self.N)
        c = sc.effort_weight * sc.max_steps
        return -cost - c * float(np.mean(k**2)), -grad - 2.0 * c * k / self.N

    def optimal_gains(
        self, sigma2: np.ndarray, start: np.ndarray, *, maxiter: int = 40
    ) -> tuple[np.ndarray, float]:
        """Per-agent gains in the scenario's range maximising the exact return at ``sigma2``
        (L-BFGS-B over ``z = log k`` from ``start``, minimising ``log(-return)`` on its
        exact gradient ``k o dR/dk / R`` (:meth:`value_and_gradient`): the cost
        grows exponentially with the gains past the m.s. limit, and its log keeps
        the line search out of cliffs).

        Deterministic in ``(sigma2, start, maxiter)``: the last
        :data:`OPTIMA_CACHE` results are kept and returned again (copies) for the
        same arguments, e.g. batch rows whose estimates coincide.
        """
        key = (
            np.ascontiguousarray(sigma2, dtype=np.float64).tobytes(),
            np.ascontiguousarray(np.broadcast_to(start, (self.N,)), dtype=np.float64).tobytes(),
            int(maxiter),
        )
        hit = self._optima.get(key)
        if hit is not None:
            self._optima.move_to_end(key)
            return hit[0].copy(), hit[1]
        found = self._optimise(sigma2, start, maxiter)
        self._optima[key] = (found[0].copy(), found[1])
        if len(self._optima) > OPTIMA_CACHE:
            self._optima.popitem(last=False)
        return found

    def _optimise(
        self, sigma2: np.ndarray, start: np.ndarray, maxiter: int
    ) -> tuple[np.ndarray, float]:
        """:meth:`optimal_gains` without its cache."""
        lo, hi = self.scenario.gain_range
        lo = max(lo, 1e-6)
        z0 = np.log(np.clip(np.broadcast_to(start, (self.N,)), lo, hi))
        f0 = self._log_cost_and_gradient(z0, sigma2)[0]
        res = optimize.minimize(
            self._log_cost_and_gradient,
            z0,
            args=(sigma2,),
            jac=True,
            method="L-BFGS-B",
            bounds=[(np.log(lo), np.log(hi))] * self.N,
            options={"maxiter": maxiter},
        )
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

    def _log_cost_and_gradient(
        self, z: np.ndarray, sigma2: np.ndarray
    ) -> tuple[float, np.ndarray]:
        """``log(-R)`` at gains ``k = exp(z)`` and its gradient ``k o dR/dk / R``
        (``1e3`` and a zero gradient past float range)."""
        s2 = np.ascontiguousarray(sigma2, dtype=np.float64)
        key = (np.ascontiguousarray(z, dtype=np.float64).tobytes(), s2.tobytes())
        if self._last_log_cost is not None and self._last_log_cost[0] == key:
            return self._last_log_cost[1], self._last_log_cost[2].copy()
        k = np.exp(z)
        r, grad = self.value_and_gradient(k, sigma2)
        if np.isfinite(r) and r < 0:
            value, dz = float(np.log(-r)), k * grad / r
        else:
            value, dz = 1e3, np.zeros(self.N)
        self._last_log_cost = (key, value, dz)
        return value, dz.copy()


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
