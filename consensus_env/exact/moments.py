"""Exact moments of the closed loop as functions of a network and a noise model.

Each function is one method of :class:`~consensus_env.exact.engine.MomentEngine` on
the engine of its network and noise (:func:`~consensus_env.exact.engine.cached_engine`,
so repeated calls reuse the graph operators): recursion (EM) and the moment ODE (M)
of :mod:`consensus_env.exact.engine`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from consensus_env.exact.engine import MomentEngine, cached_engine
from consensus_env.exact.optimise import CostSpec
from consensus_env.exact.results import EMMoments, MSStability
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel

__all__ = [
    "consensus_value_error",
    "em_second_moment",
    "expected_cost",
    "expected_disagreement",
    "ms_decay_rate",
]


_GAIN_OPTIONS = frozenset({"gain_matrix", "state_dim"})


def _query(
    function: str, network: Network, noise: Any, gain: Any, options: dict[str, Any], x0: bool
) -> tuple[MomentEngine, np.ndarray, Any]:
    """The engine, the gains ``K_i`` (N, n, n) and ``x0`` of one call of ``function``.

    ``options`` holds ``gain_matrix`` (instead of ``gain``), ``state_dim``
    (default 1) and, where ``x0`` is taken, the initial states (default
    ``None``: i.i.d. standard normal, as in :func:`~consensus_env.sim.dynamics.simulate`).
    """
    allowed = _GAIN_OPTIONS | {"x0"} if x0 else _GAIN_OPTIONS
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise TypeError(
            f"{function}() got unexpected keyword arguments {unknown}; it takes {sorted(allowed)}"
        )
    eng = cached_engine(network, noise, options.get("state_dim", 1))
    return eng, eng.gains(gain, options.get("gain_matrix")), options.get("x0")


def em_second_moment(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any = None,
    *,
    h: float,
    steps: int,
    **options: Any,
) -> EMMoments:
    """Exact ``E||delta_k||^2`` and ``E||avg_k - avg_0||^2`` of the Euler-Maruyama chain.

    Recursion (EM) of :mod:`consensus_env.exact.engine`: the expectation of exactly what
    :func:`~consensus_env.sim.dynamics.simulate` computes with ``dt = h``.
    ``**options``: ``gain_matrix``, ``state_dim``, ``x0`` (:func:`_query`).
    """
    eng, kmat, x0 = _query("em_second_moment", network, noise, gain, options, x0=True)
    return eng.em_moments(kmat, x0, float(h), int(steps))


def expected_disagreement(
    network: Network, noise: NoiseModel | BoundNoise, times: Any, gain: Any = None, **options: Any
) -> np.ndarray:
    """Exact ``E||delta(t)||^2`` of the SDE at ``times``, from (M).

    ``**options``: ``gain_matrix``, ``state_dim``, ``x0`` (:func:`_query`).
    """
    eng, kmat, x0 = _query("expected_disagreement", network, noise, gain, options, x0=True)
    return eng.msd(kmat, times, x0)


def ms_decay_rate(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any = None, **options: Any
) -> MSStability:
    """Exact m.s. stability and decay rate (spectral abscissa of the ``P`` generator).

    ``**options``: ``gain_matrix``, ``state_dim`` (:func:`_query`).
    """
    eng, kmat, _ = _query("ms_decay_rate", network, noise, gain, options, x0=False)
    return eng.stability(kmat)


def consensus_value_error(
    network: Network, noise: NoiseModel | BoundNoise, gain: Any = None, **options: Any
) -> float:
    """Exact ``E||x* - avg x(0)||^2`` (see :meth:`MomentEngine.consensus_value_error`).

    ``**options``: ``gain_matrix``, ``state_dim``, ``x0`` (:func:`_query`).
    """
    eng, kmat, x0 = _query("consensus_value_error", network, noise, gain, options, x0=True)
    return eng.consensus_value_error(kmat, x0)


def expected_cost(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gains: Sequence[Any],
    durations: Sequence[float],
    *,
    per_agent: bool = False,
    state_dim: int = 1,
    x0: Any = None,
    terminal_weight: float = 0.0,
    consensus_weight: float = 0.0,
    gain_penalty: float = 0.0,
) -> float:
    """Exact expected cost of a piecewise-constant schedule of scalar or per-agent gains.

    ``gains[s]`` is ``k_s`` (scalar) or, with ``per_agent=True``, ``(N,)`` gains
    ``k_{i,s}`` held for ``durations[s]``; see :meth:`MomentEngine.schedule_cost`.
    """
    eng = cached_engine(network, noise, state_dim)
    kmats = [eng.gains(np.asarray(g, dtype=float)) for g in gains]
    if not per_agent and any(np.ndim(g) for g in gains):
        raise ValueError("gains must be scalars unless per_agent=True")
    spec = CostSpec(
        x0=x0,
        terminal_weight=terminal_weight,
        consensus_weight=consensus_weight,
        gain_penalty=gain_penalty,
    )
    return spec.schedule_cost(eng, kmats, durations)
