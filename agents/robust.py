"""Open-loop gains that are exact-optimal on average over an unknown ``sigma``.

For a scenario whose ``sigma`` is redrawn every episode from ``U[a, b]`` and
never observed, the best *open-loop* policy maximises the expected return
averaged over ``sigma``,

    J(k_1..k_K) = E_sigma[ E[R | sigma] ] = (1/(b-a)) int_a^b E[R | sigma] d sigma,

and for the ``ms`` reward each ``E[R | sigma]`` is exact (the moment
recursion (EM), :class:`~agents.exact_return.ExactAgentReturn`).  The integral
is a Gauss-Legendre quadrature over ``sigma`` (``nodes`` points; the
integrand is smooth in ``sigma`` for stable gains).  This is the bar a
closed-loop policy has to clear: it sees measurements from which ``sigma``
can be inferred, an open-loop schedule does not.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

from agents.base import ConstantGain, GainSchedule
from agents.exact_return import ExactAgentReturn, best_log_gain
from consensus_env.scenario.spec import Scenario

__all__ = ["averaged_return", "exact_optimal_averaged_schedule"]


def _quadrature(sc: Scenario, nodes: int) -> tuple[np.ndarray, np.ndarray]:
    if sc.sigma_range is None:
        raise ValueError(f"scenario {sc.name!r} has a fixed sigma (no sigma_range)")
    a, b = sc.sigma_range
    x, w = np.polynomial.legendre.leggauss(int(nodes))
    return 0.5 * (b - a) * x + 0.5 * (a + b), 0.5 * w


def averaged_return(
    exact: ExactAgentReturn, schedule: np.ndarray, sigmas: np.ndarray, weights: np.ndarray
) -> float:
    """``sum_q w_q E[R | sigma_q]`` for a common-gain schedule of shape (K,)."""
    sc = exact.scenario
    ks = np.asarray(schedule, dtype=np.float64)
    e = exact.network.num_channels
    total = 0.0
    for s, w in zip(sigmas, weights, strict=True):
        ret = exact.schedule_return(ks, np.full(e, s * s))
        if not np.isfinite(ret):
            return -np.inf
        total += w * ret
    effort = sc.effort_weight * float(np.sum(ks**2))
    return total - effort


def exact_optimal_averaged_schedule(
    scenario: Scenario, *, segments: int = 10, nodes: int = 8
) -> tuple[ConstantGain, GainSchedule]:
    """The constant gain and the ``segments``-piece schedule maximising the
    ``sigma``-averaged exact return (module docstring), as open-loop policies.

    Raises
    ------
    ValueError
        Without ``sigma_range``, or for a reward that is not ``ms``.
    """
    if scenario.reward != "ms" or scenario.reward_clip is not None:
        raise ValueError(
            "the averaged exact return needs the 'ms' reward without reward_clip, found "
            f"{scenario.reward!r}"
        )
    sig, w = _quadrature(scenario, nodes)
    exact = ExactAgentReturn(scenario)
    steps = scenario.max_steps
    lo, hi = scenario.gain_range
    lo = max(lo, 1e-6)

    def cost(ks: np.ndarray) -> float:
        r = averaged_return(exact, ks, sig, w)
        return float(np.log(-r)) if np.isfinite(r) and r < 0 else 1e3

    z_const = best_log_gain(lambda z: cost(np.full(steps, np.exp(z))), lo, hi)[0]
    const = ConstantGain(scenario, float(np.exp(z_const)), name="exact-optimal constant (σ-avg)")
    const.exact_value = averaged_return(exact, np.full(steps, const.gain), sig, w)
    segments = max(1, min(int(segments), steps))
    idx = np.minimum((np.arange(steps) * segments) // steps, segments - 1)
    out = optimize.minimize(
        lambda z: cost(np.exp(z)[idx]),
        np.full(segments, z_const),
        method="L-BFGS-B",
        bounds=[(np.log(lo), np.log(hi))] * segments,
        options={"maxiter": 60},
    )
    z = out.x if out.fun <= cost(np.full(steps, const.gain)) else np.full(segments, z_const)
    sched = GainSchedule(scenario, np.exp(z)[idx], name="exact-optimal schedule (σ-avg)")
    sched.exact_value = averaged_return(exact, sched.values, sig, w)
    return const, sched
