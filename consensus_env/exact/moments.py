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

from consensus_env.exact.engine import cached_engine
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


def em_second_moment(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any = None,
    *,
    gain_matrix: Any = None,
    state_dim: int = 1,
    x0: Any = None,
    h: float,
    steps: int,
) -> EMMoments:
    """Exact ``E||delta_k||^2`` and ``E||avg_k - avg_0||^2`` of the Euler-Maruyama chain.

    Recursion (EM) of the module docstring: the expectation of exactly what
    :func:`~consensus_env.sim.dynamics.simulate` computes with ``dt = h``
    (``x0=None``: i.i.d. standard normal initial states as in ``simulate``).
    """
    eng = cached_engine(network, noise, state_dim)
    return eng.em_moments(eng.gains(gain, gain_matrix), x0, float(h), int(steps))


def expected_disagreement(
    network: Network,
    noise: NoiseModel | BoundNoise,
    times: Any,
    gain: Any = None,
    *,
    gain_matrix: Any = None,
    state_dim: int = 1,
    x0: Any = None,
) -> np.ndarray:
    """Exact ``E||delta(t)||^2`` of the SDE at ``times``, from (M)."""
    eng = cached_engine(network, noise, state_dim)
    return eng.msd(eng.gains(gain, gain_matrix), times, x0)


def ms_decay_rate(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any = None,
    *,
    gain_matrix: Any = None,
    state_dim: int = 1,
) -> MSStability:
    """Exact m.s. stability and decay rate (spectral abscissa of the ``P`` generator)."""
    eng = cached_engine(network, noise, state_dim)
    return eng.stability(eng.gains(gain, gain_matrix))


def consensus_value_error(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: Any = None,
    *,
    gain_matrix: Any = None,
    state_dim: int = 1,
    x0: Any = None,
) -> float:
    """Exact ``E||x* - avg x(0)||^2`` (see :meth:`MomentEngine.consensus_value_error`)."""
    eng = cached_engine(network, noise, state_dim)
    return eng.consensus_value_error(eng.gains(gain, gain_matrix), x0)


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
