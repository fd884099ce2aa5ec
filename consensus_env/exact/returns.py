"""The one place for exact expected returns of a gain sequence.

An episode of ``K`` control steps applies gains ``k_1..k_K``; over step ``t``
a linear map carries the second-moment state ``v`` (``vec Q`` of recursion (EM)
of :mod:`consensus_env.exact.engine`, or a model's augmented moment) and the
reward is a linear readout of it.  The exact expected return is::

    R = - sum_{t=1}^{K} r(v_t),     v_t = M(k_t) v_{t-1},                    (R)

and ``-inf`` once a partial sum is not finite (the loop has left the m.s.
stable range).  :func:`accumulated_return` is (R) for any step map;
:func:`operator_return` is (R) with one matrix per distinct gain (built once
and reused); :func:`constant_return` is (R) of a constant gain, its one
interval matrix applied ``K`` times; :func:`em_schedule_return` is (R) for the
integrator's chain on a :class:`~consensus_env.exact.engine.MomentEngine`
(``substeps`` EM steps per control interval), dense or matrix-free;
:class:`ChannelIntervalOperators` gives the interval matrices for any
per-channel ``sigma_e^2`` without a new engine, and for a constant per-agent
gain the return with its exact gradient in the gains
(:meth:`ChannelIntervalOperators.constant_cost`, an adjoint sweep on the upper
triangle of the symmetric ``Q``).  Every exact return of the package (the
baselines, the adaptive and robust policies, the open-problem scenarios) is
one of these.  The gain effort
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
    "constant_return",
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


def constant_return(
    state: np.ndarray, readout: np.ndarray, interval: np.ndarray, steps: int
) -> float:
    """Equation (R) of a constant gain: ``v_t = M v_{t-1}`` with the one matrix ``M``.

    The same arithmetic as :func:`operator_return` of ``[k] * steps`` (so the
    same float), without building a schedule or keying its gains.
    """
    return accumulated_return(state, lambda _, v: interval @ v, readout, range(int(steps)))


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

        self._sym: tuple[np.ndarray, ...] | None = None  # the parts on vech(Q), built on use
        self._kept: dict[str, tuple[bytes, np.ndarray]] = {}

    def __call__(self, gains: Any, sigma2: np.ndarray) -> np.ndarray:
        """One control interval at gains ``k_i`` (scalar or (N,)) and channel ``sigma_e^2``."""
        k = np.repeat(np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,)), self.n)
        both = self._both(sigma2, "full", self._aa, self._noise)
        return em_interval_matrix(k, self._left, self._right, both, self.substeps)

    def _both(self, sigma2: Any, which: str, aa: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """``h^2 A_1 (x) A_1 + h sum_e sigma_e^2 N_e``, kept for the last ``sigma2``
        (an optimiser calls at one ``sigma2`` many times)."""
        s2 = np.ascontiguousarray(sigma2, dtype=np.float64)
        key = s2.tobytes()
        kept = self._kept.get(which)
        if kept is None or kept[0] != key:
            kept = (key, aa + np.tensordot(s2, noise, axes=1))
            self._kept[which] = kept
        return kept[1]

    def constant_cost(
        self, gains: Any, sigma2: np.ndarray, state: np.ndarray, readout: np.ndarray, steps: int
    ) -> tuple[float, np.ndarray]:
        """``J = sum_{t=1}^{T} w . v_t`` (minus (R) without effort) of the constant gains
        ``k_i`` held ``T = steps`` intervals, and its exact gradient ``dJ/dk_i``.

        On ``u = vech(Q)`` (upper triangle, ``m = D (D + 1) / 2`` entries) one EM
        step is ``S = I + r_1 o B_l + r_2 o B_r + (r_1 r_2) o B_b`` (row scalings
        by the gains of the row and column index of ``Q_ab``), the interval
        ``M = S^p`` and ``v_t = M v_{t-1}``.  With the adjoint ``mu_T = w``,
        ``mu_t = w + mu_{t+1} M`` and ``dM/dk_i = sum_j S^{p-1-j} (dS/dk_i) S^j``::

            dJ/dk_i = sum_t sum_{j<p} (mu_t S^{p-1-j}) (dS/dk_i) (S^j v_{t-1}),
            dS/dk_i = [agent(a) = i] o (B_l + r_2 o B_b) + [agent(b) = i] o (B_r + r_1 o B_b),

        one contraction ``C = sum lambda u^T`` of the ``T p`` adjoint and forward
        sub-steps against the gain-free parts.  ``J`` equals the
        :func:`constant_return` of :meth:`__call__`'s matrix up to rounding.

        Parameters
        ----------
        gains : float or array_like, shape (N,)
        sigma2 : ndarray, shape (E,)
            Channel intensities ``sigma_e^2``.
        state : ndarray, shape (D^2,)
            Row-major ``vec Q_0`` (symmetric ``Q_0``).
        readout : ndarray, shape (D^2,)
            ``w`` on row-major ``vec Q``.
        steps : int
            ``T >= 1``.

        Returns
        -------
        (J, grad)
            ``grad`` of shape (N,); ``J = inf`` and a zero gradient once the
            moments leave float range.
        """
        k = np.broadcast_to(np.asarray(gains, dtype=np.float64), (self.N,))
        left, right, aa, noise, agent_a, agent_b, rows, cols, cols_t, off = self._sym_parts()
        both = self._both(sigma2, "sym", aa, noise)
        r1, r2 = k[agent_a], k[agent_b]
        step = r1[:, None] * left + r2[:, None] * right + (r1 * r2)[:, None] * both
        step[np.diag_indices_from(step)] += 1.0
        w_full = np.asarray(readout, dtype=np.float64)
        w = w_full[cols] + w_full[cols_t] * off
        v0 = np.asarray(state, dtype=np.float64).reshape(-1)[rows]
        p, big_t = self.substeps, int(steps)
        zero = np.zeros(self.N)
        with np.errstate(over="ignore", invalid="ignore"):
            interval = np.linalg.matrix_power(step, p)
            vs = np.empty((big_t + 1, v0.size))  # v_0 .. v_T
            vs[0] = v0
            for t in range(big_t):
                vs[t + 1] = interval @ vs[t]
            total = float(np.sum(vs[1:] @ w))
            if not np.isfinite(total):
                return math.inf, zero
            mus = np.empty((big_t, w.size))  # mu_1 .. mu_T
            mu = w
            for t in range(big_t - 1, -1, -1):
                mus[t] = mu
                mu = w + mu @ interval
            # u_{t,j} = S^j v_{t-1} and lambda_{t,j} = mu_t S^{p-1-j}, j = 0..p-1.
            u = np.empty((p, big_t, v0.size))
            lam = np.empty((p, big_t, w.size))
            u[0], lam[p - 1] = vs[:-1], mus
            for j in range(1, p):
                u[j] = u[j - 1] @ step.T
                lam[p - 1 - j] = lam[p - j] @ step
            corr = lam.reshape(-1, w.size).T @ u.reshape(-1, v0.size)  # C_ab
            x_row = np.sum(corr * (left + r2[:, None] * both), axis=1)
            x_col = np.sum(corr * (right + r1[:, None] * both), axis=1)
            grad = np.bincount(agent_a, x_row, self.N) + np.bincount(agent_b, x_col, self.N)
            if not np.all(np.isfinite(grad)):
                return math.inf, zero
        return total, grad

    def _sym_parts(self) -> tuple[np.ndarray, ...]:
        """The gain-free parts restricted to symmetric ``Q`` (rows and columns
        ``Q_ab``, ``a <= b``) and the index maps between ``vec`` and ``vech``."""
        if self._sym is None:
            d_full = self.N * self.n
            a, b = np.triu_indices(d_full)
            rows, cols_t, off = a * d_full + b, b * d_full + a, (a != b).astype(np.float64)

            def reduce(m: np.ndarray) -> np.ndarray:
                sub = m[..., rows, :]
                return sub[..., rows] + sub[..., cols_t] * off

            agent = np.repeat(np.arange(self.N), self.n)
            self._sym = (
                reduce(self._left),
                reduce(self._right),
                reduce(self._aa),
                reduce(self._noise),
                agent[a],
                agent[b],
                rows,
                rows,
                cols_t,
                off,
            )
        return self._sym
