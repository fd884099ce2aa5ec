"""Exact cost of a gain sequence on the Euler-Maruyama moment chain, with its adjoint gradient.

For per-agent scalar gains ``K_i = k_i I_n`` one integrator step of recursion
(EM) of :mod:`consensus_env.exact.dense` is the linear map on ``v = vec(Q)``
(row-major, full state)::

    S(k) = I + r_1 o B_l + r_2 o B_r + (r_1 r_2) o B_b,

the row scalings (``r_1``: the gain of the row index of ``Q``, ``r_2``: of its
column index) of the gain-free matrices of
:meth:`~consensus_env.exact.dense.MomentEngine.em_unit_operators`.  A control
step ``t = 1..T`` holds the gains ``k_t`` for ``p`` integrator steps,
``v_t = S(k_t)^p v_{t-1}``, and the cost of the sequence is::

    J = sum_t w . v_t + c sum_t mean_i k_{t,i}^2,

(``w`` a readout, e.g. ``E||delta||^2 + drift_weight E||avg - avg_0||^2``, and
``c`` an effort weight): minus the exact expected return of an episode whose
reward is ``-(w . v_t) - c mean_i k_{t,i}^2``.  Its gradient comes from one
backward sweep over the stored sub-steps ``u_{t,j} = S(k_t)^j v_{t-1}``: with
``lambda_{t,p} = dJ/dv_t = w + lambda_{t+1,0}`` and
``lambda_{t,j} = lambda_{t,j+1} S(k_t)``::

    dJ/dk_{t,i} = sum_j lambda_{t,j+1} (dS/dk_i) u_{t,j} + 2 c k_{t,i} / N,
    dS/dk_i = [row agent = i] o (B_l + r_2 o B_b) + [column agent = i] o (B_r + r_1 o B_b).

A cost and its gradient cost about ``3 T p`` products of a ``(Nn)^2`` matrix
with a vector, against ``T_eff p`` cost evaluations for a finite-difference
gradient over ``T_eff`` free gains.  For a common gain per step
(``gains`` of shape ``(T,)``), ``S(k) = I + k B_1 + k^2 B_2`` and each distinct
gain's interval ``M = S^p`` and its derivative ``dM/dk`` come from one binary
powering with the product rule, so the sweeps take one product per step.
Everything runs on the upper triangle of the symmetric ``Q``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.exact.engine import MomentEngine

__all__ = ["em_sequence_cost"]


def em_sequence_cost(
    engine: MomentEngine,
    q0: np.ndarray,
    weight: np.ndarray,
    gains: Any,
    h: float,
    substeps: int,
    *,
    effort_weight: float = 0.0,
) -> tuple[float, np.ndarray]:
    """Exact ``J`` of the module docstring and ``dJ/dk``.

    Parameters
    ----------
    engine : MomentEngine
        Dense-regime engine of the network and noise.
    q0 : ndarray, shape (Nn, Nn)
        Full-state ``Q`` before the first control step.
    weight : ndarray, shape ((Nn)^2,)
        Readout ``w`` applied after every control step.
    gains : array_like, shape (T,) or (T, N)
        Common or per-agent gain of each control step.
    h : float
        Euler-Maruyama step.
    substeps : int
        ``p``, integrator steps per control step.
    effort_weight : float
        ``c``.

    Returns
    -------
    (J, grad)
        ``grad`` has the shape of ``gains``; ``J = inf`` (and a zero gradient)
        if the chain overflows.

    Raises
    ------
    ValueError
        For gains of another shape or not finite, or ``substeps < 1``.
    """
    ks = np.asarray(gains, dtype=np.float64)
    big_n, n = engine.N, engine.n
    if ks.ndim not in (1, 2) or (ks.ndim == 2 and ks.shape[1] != big_n) or ks.shape[0] < 1:
        raise ValueError(f"gains must have shape (T,) or (T, {big_n}), found {ks.shape}")
    if not np.all(np.isfinite(ks)):
        raise ValueError("gains must be finite, found NaN or inf")
    p = int(substeps)
    if p < 1:
        raise ValueError(f"substeps must be >= 1, found {substeps}")
    # Q stays symmetric: work on its upper triangle (m = D (D+1) / 2 entries).
    left, right, both = engine.em_unit_operators(h, symmetric=True)
    rows, cols, cols_t, off, (ia, ib) = engine._graph_op("vech_full")
    w_full = np.asarray(weight, dtype=np.float64)
    w = w_full[cols] + w_full[cols_t] * off  # w . vec(Q) in the upper-triangle coordinates
    v0 = np.asarray(q0, dtype=np.float64).reshape(-1)[rows]
    if ks.ndim == 1:
        return _common_gain_cost(ks, v0, w, left + right, both, p, effort_weight)
    per_agent = np.broadcast_to(ks.reshape(ks.shape[0], -1), (ks.shape[0], big_n))
    agent = np.repeat(np.arange(big_n), n)  # agent of each index of the state
    row_agent, col_agent = agent[ia], agent[ib]  # of Q_ab's row a and column b
    ops = _step_operators(per_agent, row_agent, col_agent, left, right, both)
    with np.errstate(over="ignore", invalid="ignore"):
        traj, total = _forward(ops, v0, w, p)
        effort = effort_weight * float(np.sum(np.mean(per_agent**2, axis=1)))
        if not np.isfinite(total):
            return np.inf, np.zeros(ks.shape)
        corr = np.matmul(_adjoint(ops, w, p).transpose(0, 2, 1), traj[:, :p])
        grad = _gradient(corr, ops, (left, right, both), row_agent, col_agent, big_n)
        if not np.all(np.isfinite(grad)):
            return np.inf, np.zeros(ks.shape)
    grad += effort_weight * 2.0 * per_agent / big_n
    value = total + effort
    if ks.ndim == 1:
        return value, grad.sum(axis=1)
    return value, grad


_StepOperator = tuple[np.ndarray, np.ndarray, np.ndarray]


def _step_operators(
    per_agent: np.ndarray,
    row_agent: np.ndarray,
    col_agent: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    both: np.ndarray,
) -> list[_StepOperator]:
    """Per control step: the one-step matrix ``S_t = I + r_1 o left + r_2 o right +
    (r_1 r_2) o both`` and the row and column gains ``(r_1, r_2)`` (one per distinct gain)."""
    cache: dict[bytes, _StepOperator] = {}
    ops = []
    for k in per_agent:
        key = k.tobytes()
        if key not in cache:
            r1, r2 = k[row_agent], k[col_agent]
            s = r1[:, None] * left + r2[:, None] * right + (r1 * r2)[:, None] * both
            s[np.diag_indices_from(s)] += 1.0
            cache[key] = (s, r1, r2)
        ops.append(cache[key])
    return ops


def _forward(
    ops: list[_StepOperator], v0: np.ndarray, w: np.ndarray, p: int
) -> tuple[np.ndarray, float]:
    """The forward sweep: ``u_{t,j}`` (T, p + 1, m) and ``sum_t w . u_{t,p}``."""
    traj = np.empty((len(ops), p + 1, v0.size))  # u_{t,j}, j = 0..p
    v = v0
    total = 0.0
    for t, op in enumerate(ops):
        s = op[0]
        traj[t, 0] = v
        for j in range(p):
            v = s @ v
            traj[t, j + 1] = v
        total += float(w @ v)
    return traj, total


def _gradient(
    corr: np.ndarray,
    ops: list[_StepOperator],
    parts: tuple[np.ndarray, np.ndarray, np.ndarray],
    row_agent: np.ndarray,
    col_agent: np.ndarray,
    big_n: int,
) -> np.ndarray:
    """``dJ/dk_{t,i}`` (T, N) without the effort term, from ``C_t = sum_j
    lambda_{t,j+1}^T u_{t,j}`` (``corr``, (T, m, m)): ``sum_j lambda_{t,j+1} (r o B)
    u_{t,j} = sum_r r_r sum_s B_rs C_t,rs`` for each gain-scaled part ``B``."""
    left, right, both = parts
    s_l = np.sum(corr * left, axis=2)
    s_r = np.sum(corr * right, axis=2)
    s_b = np.sum(corr * both, axis=2)
    r1s = np.stack([op[1] for op in ops])
    r2s = np.stack([op[2] for op in ops])
    x_row = s_l + r2s * s_b  # (T, size): derivative through the row gain
    x_col = s_r + r1s * s_b
    onehot = np.eye(big_n)
    return x_row @ onehot[row_agent] + x_col @ onehot[col_agent]


def _adjoint(ops: list[_StepOperator], w: np.ndarray, p: int) -> np.ndarray:
    """The backward sweep: ``lambda_{t,j+1}`` (T, p, m), with ``lambda_{T,0} = 0`` and
    ``lambda_{t,p} = w + lambda_{t+1,0}``."""
    steps = len(ops)
    lam = np.empty((steps, p, w.size))  # lambda_{t,j+1}, j = 0..p-1
    lam_next = np.zeros(w.size)  # lambda_{t+1,0}
    for t in range(steps - 1, -1, -1):
        s = ops[t][0]
        cur = w + lam_next
        for j in range(p - 1, -1, -1):
            lam[t, j] = cur
            cur = cur @ s
        lam_next = cur
    return lam


def _power_with_derivative(s: np.ndarray, ds: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """``(S^p, d(S^p))`` by binary powering with the product rule
    ``(A, dA) (B, dB) = (A B, dA B + A dB)``."""
    result: tuple[np.ndarray, np.ndarray] | None = None
    base = (s, ds)
    while True:
        if p & 1:
            if result is None:
                result = base
            else:
                result = (result[0] @ base[0], result[1] @ base[0] + result[0] @ base[1])
        p >>= 1
        if not p:
            return result
        base = (base[0] @ base[0], base[1] @ base[0] + base[0] @ base[1])


def _common_gain_cost(
    ks: np.ndarray,
    v0: np.ndarray,
    w: np.ndarray,
    b1: np.ndarray,
    b2: np.ndarray,
    p: int,
    effort_weight: float,
) -> tuple[float, np.ndarray]:
    """:func:`em_sequence_cost` for a common gain per step: ``S(k) = I + k B_1 + k^2 B_2``,
    one interval ``M(k) = S(k)^p`` with its derivative ``M'(k)`` per distinct gain, so
    ``v_t = M_t v_{t-1}``, ``mu_t = w + mu_{t+1} M_{t+1}`` and
    ``dJ/dk_t = mu_t M'_t v_{t-1} + 2 c k_t``."""
    size = v0.size
    eye = np.eye(size)
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    with np.errstate(over="ignore", invalid="ignore"):
        ops = []
        for k in ks.tolist():
            if k not in cache:
                cache[k] = _power_with_derivative(
                    eye + k * b1 + (k * k) * b2, b1 + (2 * k) * b2, p
                )
            ops.append(cache[k])
        steps = ks.size
        vs = np.empty((steps + 1, size))
        vs[0] = v0
        v = v0
        for t in range(steps):
            v = ops[t][0] @ v
            vs[t + 1] = v
        total = float(np.sum(vs[1:] @ w))
        if not np.isfinite(total):
            return np.inf, np.zeros(ks.shape)
        grad = np.empty(steps)
        mu = w
        for t in range(steps - 1, -1, -1):
            m, dm = ops[t]
            grad[t] = mu @ (dm @ vs[t])
            mu = w + mu @ m
        if not np.all(np.isfinite(grad)):
            return np.inf, np.zeros(ks.shape)
    value = total + effort_weight * float(np.sum(ks * ks))
    return value, grad + 2.0 * effort_weight * ks
