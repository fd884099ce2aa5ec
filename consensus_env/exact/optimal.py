"""The exact-optimal gains of a network and noise model, by name.

Each function builds a :class:`~consensus_env.exact.optimise.CostSpec` from its
keywords and runs the one optimiser
(:func:`~consensus_env.exact.optimise.optimise_gains`) on the engine of the
network and noise; :func:`ms_gain_threshold` bisects the m.s. verdict.

The cost keywords (``horizon``, ``x0``, ``terminal_weight``, ``consensus_weight``,
``gain_penalty``) are the fields of :class:`~consensus_env.exact.optimise.CostSpec`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from consensus_env.exact.bisection import stability_edge
from consensus_env.exact.engine import MomentEngine, cached_engine
from consensus_env.exact.optimise import CostSpec, default_gain_bounds, optimise_gains
from consensus_env.exact.results import GainOptimum
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel

__all__ = ["ms_gain_threshold", "optimal_agent_gains", "optimal_constant_gain", "optimal_schedule"]

_COST_KEYWORDS = frozenset(f.name for f in dataclasses.fields(CostSpec)) - {"objective"}
_OPTIONS = _COST_KEYWORDS | {"state_dim", "bounds"}


def _request(
    function: str, network: Network, noise: Any, objective: str, options: dict[str, Any]
) -> tuple[MomentEngine, CostSpec, tuple[float, float] | None]:
    """The engine, the :class:`CostSpec` and the bounds of one call of ``function``.

    ``options`` holds ``state_dim`` (default 1), ``bounds`` (default
    :func:`~consensus_env.exact.optimise.default_gain_bounds`) and the cost
    keywords (the fields of :class:`CostSpec` other than ``objective``).
    """
    unknown = sorted(set(options) - _OPTIONS)
    if unknown:
        raise TypeError(
            f"{function}() got unexpected keyword arguments {unknown}; it takes {sorted(_OPTIONS)}"
        )
    cost = {k: v for k, v in options.items() if k in _COST_KEYWORDS}
    eng = cached_engine(network, noise, options.get("state_dim", 1))
    return eng, CostSpec(objective=objective, **cost), options.get("bounds")


def optimal_constant_gain(
    network: Network, noise: NoiseModel | BoundNoise, *, objective: str = "rate", **options: Any
) -> GainOptimum:
    """Best constant scalar gain ``K = k I_n`` from the exact moments.

    Parameters
    ----------
    objective : {"rate", "cost", "consensus_error"}
        ``"rate"``: maximise the exact m.s. decay rate (minus the spectral
        abscissa); ``"cost"``: minimise the exact finite-horizon cost of
        :meth:`~consensus_env.exact.engine.MomentEngine.schedule_cost` over ``horizon`` (with
        ``consensus_weight`` for the consensus-value error term);
        ``"consensus_error"``: minimise ``int_0^inf E||delta||^2 dt +
        consensus_weight E||x* - avg x(0)||^2`` (infinite horizon).
    **options
        ``state_dim`` (default 1); ``bounds``, the search interval (default
        :func:`~consensus_env.exact.optimise.default_gain_bounds`); the cost
        keywords ``horizon`` (default 10), ``x0``, ``terminal_weight``,
        ``consensus_weight``, ``gain_penalty`` (:class:`~consensus_env.exact.optimise.CostSpec`).
    """
    eng, spec, bounds = _request("optimal_constant_gain", network, noise, objective, options)
    return optimise_gains(eng, spec, form="constant", bounds=bounds)


def optimal_schedule(
    network: Network,
    noise: NoiseModel | BoundNoise,
    *,
    horizon: float,
    segments: int,
    **options: Any,
) -> GainOptimum:
    """Best open-loop piecewise-constant scalar schedule ``k_1..k_S`` (equal segments).

    Minimises the exact cost of
    :meth:`~consensus_env.exact.engine.MomentEngine.schedule_cost` over ``horizon``
    (L-BFGS-B from the best constant gain); ``value`` is the optimal cost.
    ``**options`` as for :func:`optimal_constant_gain`.
    """
    options = {**options, "horizon": horizon}
    eng, spec, bounds = _request("optimal_schedule", network, noise, "cost", options)
    return optimise_gains(eng, spec, form="schedule", segments=segments, bounds=bounds)


def optimal_agent_gains(
    network: Network, noise: NoiseModel | BoundNoise, *, objective: str = "rate", **options: Any
) -> GainOptimum:
    """Best constant per-agent gains ``K_i = k_i I_n`` (L-BFGS-B from the best common gain).

    Per-agent gains do not preserve the network average (the drift of the
    average is ``(1/N) sum_i k_i (L x)_i`` in the mean); the cost includes it
    through ``consensus_weight`` exactly (full-state moments).

    Parameters
    ----------
    objective : {"rate", "cost"}
        Maximise the exact m.s. decay rate, or minimise the finite-horizon cost.
    **options
        As for :func:`optimal_constant_gain`.
    """
    if objective not in ("rate", "cost"):
        raise ValueError(f"objective must be 'rate' or 'cost', found {objective!r}")
    eng, spec, bounds = _request("optimal_agent_gains", network, noise, objective, options)
    return optimise_gains(eng, spec, form="agents", bounds=bounds)


def ms_gain_threshold(
    network: Network,
    noise: NoiseModel | BoundNoise,
    *,
    state_dim: int = 1,
    direction: Any = None,
    rtol: float = 1e-10,
) -> float:
    """Exact upper end ``k_c`` of the m.s.-stable gains ``k in (0, k_c)`` (bisection).

    Scans the scalar gain ``K = k D`` (``D = I`` by default, or the per-agent
    pattern ``direction`` of shape (N,)) upward from a small stable gain until
    the spectral abscissa of the ``P`` generator changes sign, then bisects.
    Corollary 4.1 claims ``k_c = N / ((N-1) sigma^2)`` for homogeneous
    independent noise.

    Raises
    ------
    ValueError
        If no small positive gain is m.s. stable.
    """
    eng = cached_engine(network, noise, state_dim)
    pattern = np.ones(()) if direction is None else np.asarray(direction, dtype=float)

    def stable(k: float) -> bool:
        return eng.stability(eng.gains(k * pattern)).stable

    lo = 1e-6
    if not stable(lo):
        raise ValueError("the closed loop is not m.s. stable even for a tiny positive gain")
    return stability_edge(stable, lo, 2.0 * default_gain_bounds(eng)[1], rtol=rtol, limit=1e12)
