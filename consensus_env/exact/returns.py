"""The one place for exact expected returns of a gain sequence.

An episode of ``K`` control steps applies gains ``k_1..k_K``; over step ``t``
a linear map carries the second-moment state ``v`` (``vec Q`` of recursion (EM)
of :mod:`consensus_env.exact.engine`, or a model's augmented moment) and the
reward is a linear readout of it.  The exact expected return is::

    R = - sum_{t=1}^{K} r(v_t),     v_t = M(k_t) v_{t-1},                    (R)

and ``-inf`` once a partial sum is not finite (the loop has left the m.s.
stable range).  :func:`accumulated_return` is (R) for any step map;
:func:`operator_return` is (R) with one matrix per distinct gain (built once
and reused); :func:`em_schedule_return` is (R) for the integrator's chain on a
:class:`~consensus_env.exact.engine.MomentEngine` (``substeps`` EM steps per
control interval), dense or matrix-free; :class:`ChannelIntervalOperators`
gives the interval matrices for any per-channel ``sigma_e^2`` without a new
engine.  Every exact return of the package (the baselines, the adaptive and
robust policies, the open-problem scenarios) is one of these.  The gain effort
term is the caller's (each environment sums it in its own order).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from consensus_env.exact.engine import MomentEngine, em_interval_matrix
from consensus_env.model.network import Network
from consensus_env.model.noise import ChannelNoise

__all__ = [
    "ChannelIntervalOperators",
    "accumulated_return",
    "em_schedule_return",
    "operator_return",
]


def accumulated_return(
    state: Any,
    advance: Callable[[Any, Any], Any],
    readout: np.ndarray | Callable[[Any], float],
    gains: Iterable[Any],
) -> float:
    """Equation (R): ``-sum_t r(v_t)`` with ``v_t = advance(k_t, v_{t-1})``.

    Parameters
    ----------
    state : array_like
        ``v_0``.
    advance : callable ``(k, v) -> v``
        One control step at gain ``k``.
    readout : ndarray or callable ``v -> float``
        ``r(v) = readout @ v`` for a weight vector, else ``readout(v)``.
    gains : iterable
        ``k_1..k_K``.

    Returns
    -------
    float
        ``R``, or ``-inf`` as soon as a partial sum is not finite.
    """
    read = (lambda v: float(readout @ v)) if isinstance(readout, np.ndarray) else readout
    total = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in gains:
            state = advance(k, state)
            total -= read(state)
            if not np.isfinite(total):
                return -math.inf
    return total


def operator_return(
    state: np.ndarray,
    readout: np.ndarray,
    gains: Iterable[Any],
    operator: Callable[[Any], np.ndarray],
) -> float:
    """Equation (R) with ``M(k) = operator(k)``, one matrix per distinct gain ``k``."""
    ops: dict[bytes, np.ndarray] = {}

    def advance(k: Any, v: np.ndarray) -> np.ndarray:
        key = np.atleast_1d(k).tobytes()
        if key not in ops:
            ops[key] = operator(k)
        return ops[key] @ v

    return accumulated_return(state, advance, readout, gains)


def em_schedule_return(
    eng: MomentEngine,
    q0: np.ndarray,
    drift_weight: float,
    h: float,
    substeps: int,
    gains: Iterable[Any],
) -> float:
    """Equation (R) for the Euler-Maruyama chain: ``r = E||delta||^2 + drift_weight
    E||avg - avg_0||^2`` after each control interval of ``substeps`` steps of ``h``.

    ``q0`` is the full-state ``Q_0`` (:meth:`MomentEngine.initial_moment`);
    ``gains`` scalars or ``(N,)`` per-agent gains.  Dense regime: one interval
    matrix per distinct gain (:meth:`MomentEngine.em_interval_operator`);
    beyond it the matrix-free recursion (:meth:`MomentEngine.em_propagate`).
    """
    if eng.dense:
        w_msd, w_drift = eng.readouts()
        weight = w_msd + drift_weight * w_drift
        return operator_return(
            q0.ravel(), weight, gains, lambda k: eng.em_interval_operator(k, h, substeps)
        )

    def advance(k: Any, q: np.ndarray) -> tuple[np.ndarray, float]:
        moments, q = eng.em_propagate(eng.gains(k), q, h, substeps)
        return q, moments.msd[-1] + drift_weight * moments.drift_ms[-1]

    return accumulated_return((q0, 0.0), lambda k, s: advance(k, s[0]), lambda s: s[1], gains)


class ChannelIntervalOperators:
    """Interval matrices of recursion (EM) for per-agent gains and any channel ``sigma_e^2``.

    The one-step map of
    :meth:`~consensus_env.exact.engine.MomentEngine.em_interval_operator`,
    ``vec Q -> [Phi (x) Phi + h sum_e sigma_e^2 (D G_e) (x) (D G_e)] vec Q``
    with ``Phi = I + h D A_1``, ``D = diag(k) (x) I_n``, assembled from
    unit-gain, unit-intensity channel operators ``N_e = G_e (x) G_e`` computed
    once: a new ``sigma_e^2`` costs one ``(Nn)^2``-square matrix power, not a
    new engine.  Scalar intensities, independent channels, dense
    (``(N n)^2 <= 400``).

    Parameters
    ----------
    network : Network
    state_dim : int
    h : float
        Euler-Maruyama step.
    substeps : int
        Steps per control interval.
    """

    def __init__(self, network: Network, state_dim: int, h: float, substeps: int) -> None:
        n_agents, n = network.num_agents, int(state_dim)
        d_full = n_agents * n
        if d_full > 20:
            raise ValueError(
                f"ChannelIntervalOperators is dense in (N n)^2 = {d_full**2}; at most 400 "
                "is supported"
            )
        self.engine = MomentEngine(network, ChannelNoise(np.ones(network.num_channels)), n)
        unit = np.broadcast_to(np.eye(n), (n_agents, n, n))
        self.h, self.substeps, self.n, self.N = h, int(substeps), n, n_agents
        a1 = self.engine.drift_matrix(unit).toarray()
        g = self.engine.diffusion_tensor(unit)  # (E, D, D) unit gain, unit sigma
        eye = np.eye(d_full)
        self._left = h * np.kron(a1, eye)
        self._right = h * np.kron(eye, a1)
        self._aa = h * h * np.kron(a1, a1)
        self._noise = h * np.stack([np.kron(ge, ge) for ge in g])  # (E, D^2, D^2)

    def __call__(self, gains: Any, sigma2: np.ndarray) -> np.ndarray:
        """One control interval at gains ``k_i`` (scalar or (N,)) and channel ``sigma_e^2``."""
        k = np.repeat(np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,)), self.n)
        both = self._aa + np.tensordot(np.asarray(sigma2, dtype=np.float64), self._noise, axes=1)
        return em_interval_matrix(k, self._left, self._right, both, self.substeps)
