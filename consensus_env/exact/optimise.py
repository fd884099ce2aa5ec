"""The one exact gain optimiser and the cost spec it minimises.

:func:`minimise_gains` is the search (a grid and bounded Brent for the best
constant gain, then L-BFGS-B for a vector of gains); :class:`CostSpec` says
what is minimised (the exact objective of :class:`~consensus_env.exact.engine.MomentEngine`,
its horizon, initial law and weights); :func:`optimise_gains` runs the search
on a spec for a constant gain, a piecewise-constant schedule or per-agent gains.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize as opt

from consensus_env.exact.engine import MomentEngine
from consensus_env.exact.results import GainOptimum

__all__ = ["OBJECTIVES", "CostSpec", "default_gain_bounds", "minimise_gains", "optimise_gains"]

#: What :class:`CostSpec` can minimise.
OBJECTIVES = ("rate", "cost", "consensus_error")

#: The gain shapes :func:`optimise_gains` searches over.
FORMS = ("constant", "schedule", "agents")


def minimise_gains(
    constant_cost: Callable[[float], float],
    bounds: tuple[float, float],
    *,
    grid: int = 41,
    xatol: float = 1e-9,
    vector_cost: Callable[[np.ndarray], float] | None = None,
    size: int = 0,
    maxiter: int | None = None,
    fallback: bool = True,
    objective: str = "cost",
    vector_jac: bool = False,
) -> GainOptimum:
    """The one gain optimiser: best constant gain, then (optionally) a vector of gains.

    1. Constant gain: ``constant_cost`` on ``grid`` equally spaced gains of
       ``[lo, hi]`` (non-finite values count as ``+inf``), then bounded Brent
       (``xatol``) between the neighbours of the best grid point; the better
       of the two is kept.
    2. With ``vector_cost`` (a schedule, per-agent gains): L-BFGS-B over
       ``size`` gains in ``[lo, hi]`` (``maxiter`` iterations at most) from the
       best constant; its result is kept unless it is worse than the constant
       and ``fallback`` is set.  With ``vector_jac``, ``vector_cost`` returns
       ``(cost, gradient)`` (an exact adjoint gradient, as in
       :mod:`consensus_env.exact.sparse`) instead of L-BFGS-B's finite differences.

    Every exact optimiser of the package -- :func:`optimal_constant_gain`,
    :func:`optimal_schedule`, :func:`optimal_agent_gains` and the
    exact-optimal baselines of ``agents.baselines`` -- is this function with a
    different cost.  scipy has both steps but not a global scalar search
    that survives the unstable (infinite-cost) part of a gain range, hence the grid.

    Returns
    -------
    GainOptimum
        ``gain`` a float (step 1 only) or an array of ``size``; ``value`` the
        minimal cost; ``success`` the L-BFGS-B flag (``True`` for step 1 only).
    """
    lo, hi = bounds
    xs = np.linspace(lo, hi, grid)
    vals = np.array([constant_cost(x) for x in xs])
    vals = np.where(np.isfinite(vals), vals, np.inf)
    i = int(np.argmin(vals))
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, grid - 1)]
    k, val = float(xs[i]), float(vals[i])
    if b > a:
        res = opt.minimize_scalar(
            constant_cost, bounds=(a, b), method="bounded", options={"xatol": xatol}
        )
        if res.fun <= vals[i]:
            k, val = float(res.x), float(res.fun)
    if vector_cost is None:
        return GainOptimum(gain=k, value=val, objective=objective, success=True)
    options = {} if maxiter is None else {"maxiter": maxiter}
    res = opt.minimize(
        vector_cost,
        np.full(size, k),
        method="L-BFGS-B",
        jac=vector_jac,
        bounds=[(lo, hi)] * size,
        options=options,
    )
    if res.fun <= val or not fallback:
        best, val = np.asarray(res.x), float(res.fun)
    else:
        best = np.full(size, k)
    return GainOptimum(gain=best, value=val, objective=objective, success=bool(res.success))


def default_gain_bounds(eng: MomentEngine) -> tuple[float, float]:
    """Gain search interval ``(1e-6, 2 N / ((N-1) sigma_min^2)]`` (twice Cor 4.1's bound)."""
    norms = np.linalg.norm(eng.sigmas, ord=2, axis=(1, 2))
    s_lo = float(norms[norms > 0].min()) if np.any(norms > 0) else 1.0
    return 1e-6, 2.0 * eng.N / ((eng.N - 1) * s_lo**2)


def _check_bounds(bounds: Any) -> tuple[float, float]:
    """``bounds`` as ``(lo, hi)`` with ``0 <= lo < hi < inf``, else a ``ValueError``."""
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be a pair (lo, hi) of numbers, found {bounds!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
        raise ValueError(f"bounds must satisfy 0 <= lo < hi < inf (gains), found {bounds!r}")
    return lo, hi


@dataclass(frozen=True)
class CostSpec:
    """What an exact gain optimiser minimises.

    Attributes
    ----------
    objective : {"rate", "cost", "consensus_error"}
        ``"rate"``: maximise the exact m.s. decay rate (minimise the spectral
        abscissa of the ``P`` generator); ``"cost"``: minimise the exact
        finite-horizon cost of :meth:`MomentEngine.schedule_cost`,
        ``J = int_0^T E||delta||^2 dt + terminal_weight E||delta(T)||^2
        + consensus_weight E||avg x(T) - avg x(0)||^2 + gain_penalty int mean_i ||K_i||_F^2``;
        ``"consensus_error"``: minimise ``int_0^inf E||delta||^2 dt +
        consensus_weight E||x* - avg x(0)||^2`` (infinite horizon).
    horizon : float
        ``T`` of ``"cost"`` (a schedule splits it into equal segments).
    x0 : array_like or None
        The initial law (:meth:`MomentEngine.initial_moment`; ``None``: i.i.d.
        standard normal states).
    terminal_weight, consensus_weight, gain_penalty : float
        The weights of ``J``.
    """

    objective: str = "cost"
    horizon: float = 10.0
    x0: Any = None
    terminal_weight: float = 0.0
    consensus_weight: float = 0.0
    gain_penalty: float = 0.0

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(
                f"objective must be 'rate', 'cost' or 'consensus_error', found {self.objective!r}"
            )
        for name in ("horizon", "terminal_weight", "consensus_weight", "gain_penalty"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise TypeError(f"{name} must be a real number, found {v!r}")
            low_ok = v > 0 if name == "horizon" else v >= 0
            if not (np.isfinite(v) and low_ok):
                expect = "> 0" if name == "horizon" else ">= 0"
                raise ValueError(f"{name} must be a finite number {expect}, found {v!r}")

    def schedule_cost(self, eng: MomentEngine, kmats: list[np.ndarray], durations: Any) -> float:
        """:meth:`MomentEngine.schedule_cost` of gains ``kmats`` held for ``durations``."""
        return eng.schedule_cost(
            kmats,
            durations,
            self.x0,
            terminal_weight=self.terminal_weight,
            consensus_weight=self.consensus_weight,
            gain_penalty=self.gain_penalty,
        )

    def gain_cost(self, eng: MomentEngine) -> Callable[[Any], float]:
        """The objective of a constant gain ``k`` or of per-agent gains ``(N,)``."""
        if self.objective == "rate":
            return lambda k: eng.stability(eng.gains(k)).abscissa
        if self.objective == "cost":
            return lambda k: self.schedule_cost(eng, [eng.gains(k)], [self.horizon])
        return lambda k: self._consensus_error(eng, eng.gains(k))

    def _consensus_error(self, eng: MomentEngine, kmat: np.ndarray) -> float:
        if not eng.stability(kmat).stable:
            return np.inf
        integral = eng.integrated_disagreement(kmat, self.x0)
        return integral + self.consensus_weight * eng.consensus_value_error(kmat, self.x0)


def optimise_gains(
    eng: MomentEngine,
    spec: CostSpec,
    *,
    form: str = "constant",
    segments: int = 1,
    bounds: tuple[float, float] | None = None,
) -> GainOptimum:
    """:func:`minimise_gains` of ``spec`` over one shape of gains.

    Parameters
    ----------
    eng : MomentEngine
    spec : CostSpec
    form : {"constant", "schedule", "agents"}
        A constant scalar gain ``K = k I_n``; a piecewise-constant scalar
        schedule ``k_1..k_segments`` on equal segments of ``spec.horizon``
        (objective ``"cost"``); constant per-agent gains ``K_i = k_i I_n``
        (L-BFGS-B from the best common gain).
    bounds : (lo, hi), optional
        Search interval (default :func:`default_gain_bounds`).

    Returns
    -------
    GainOptimum
        A decay rate is reported as the rate (to be maximised).
    """
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, found {form!r}")
    cost = spec.gain_cost(eng)
    interval = _check_bounds(bounds) if bounds is not None else default_gain_bounds(eng)
    if isinstance(segments, bool) or not isinstance(segments, int | np.integer) or segments < 1:
        raise ValueError(f"segments must be an integer >= 1, found {segments!r}")
    if form == "schedule":
        if spec.objective != "cost":
            raise ValueError(f"a schedule minimises objective 'cost', found {spec.objective!r}")
        tau = [spec.horizon / segments] * segments

        def schedule_cost(ks: np.ndarray) -> float:
            return spec.schedule_cost(eng, [eng.gains(k) for k in ks], tau)

        return minimise_gains(
            cost, interval, vector_cost=schedule_cost, size=segments, objective="schedule cost"
        )
    per_agent = form == "agents"
    best = minimise_gains(
        cost,
        interval,
        vector_cost=cost if per_agent else None,
        size=eng.N if per_agent else 0,
        objective=spec.objective,
    )
    if spec.objective == "rate":
        return GainOptimum(
            gain=best.gain, value=-best.value, objective="rate", success=best.success
        )
    return best
