"""Exact second moments of the closed loop for linear noise ``f_ji(x) = Sigma_ji x``.

:class:`MomentEngine` answers the queries of the moment equations of
:mod:`consensus_env.exact.operators` (which builds their operators): with
``X = x - 1 (x) avg x(0)`` and ``Q = E[X X^T]``::

    dQ/dt = A Q + Q A^T + sum_c G_c Q G_c^T,                           (M)

    Q <- (I + h A) Q (I + h A)^T + h sum_c G_c Q G_c^T,                (EM)

the second for the Euler-Maruyama twin at step ``h`` (the unbiased oracle for
Monte Carlo of :class:`~consensus_env.sim.dynamics.ConsensusSDE`).  It gives
``E||delta(t)||^2`` and the full moment, the exact m.s. verdict and decay rate
(the spectral abscissa of the generator ``L_P`` of ``P = E[delta_bar
delta_bar^T]``, settled by a Lyapunov solve and a Cholesky factorisation), the
consensus-value error ``E||x* - avg x(0)||^2`` and the cost of a
piecewise-constant gain schedule.

Size limits
-----------
* Dense (generator matrices, schedules, optimisers, consensus-value error):
  ``(N n)^2 <= DENSE_MOMENT_LIMIT`` (2500, i.e. ``N n <= 50``).
* Matrix-free (``expm_multiply`` / ``eigs`` on a ``LinearOperator`` acting on
  the ``(N n) x (N n)`` matrix ``Q``): E||delta(t)||^2, the decay rate and the
  EM recursion up to ``(N n)^2 <= MATRIX_FREE_MOMENT_LIMIT`` (4e6, ``N n <= 2000``).
Past a limit a :class:`ValueError` names it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from consensus_env.exact.operators import (
    INTERVAL_CACHE_BYTES,
    MomentOperators,
    em_interval_matrix,
)
from consensus_env.exact.reproducible import arpack_start, expm_multiply
from consensus_env.exact.results import EMMoments, MSStability
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel

#: Schedule costs one engine remembers (:meth:`MomentEngine.schedule_cost`).
SCHEDULE_COST_MEMORY = 4096

__all__ = ["INTERVAL_CACHE_BYTES", "MomentEngine", "cached_engine", "em_interval_matrix"]


class MomentEngine(MomentOperators):
    """Exact second moments of the closed loop (module docstring, (M) and (EM)).

    Parameters
    ----------
    network : Network
        Communication graph (connected for rates and consensus-value errors).
    noise : NoiseModel or BoundNoise
        A *linear* intensity model (scalar or matrix ``Sigma_ji``), either coupling.
    state_dim : int
        ``n``.

    Raises
    ------
    TypeError
        For a nonlinear intensity function (the moment equation (M) is closed
        only for linear ``f_ji``).
    ValueError
        Past :data:`~consensus_env.constants.MATRIX_FREE_MOMENT_LIMIT`.
    """

    def __init__(
        self, network: Network, noise: NoiseModel | BoundNoise, state_dim: int = 1
    ) -> None:
        super().__init__(network, noise, state_dim)
        # Schedule costs of the standard initial law, per (gains, durations, weights).
        self._costs: dict[tuple, float] = {}

    # ------------------------------------------------------ initial moments
    def initial_moment(self, x0: Any = None) -> np.ndarray:
        """Full-state ``Q(0) = E[X X^T]`` with ``X = x(0) - 1 (x) avg x(0)``.

        ``x0`` is an (N, n) state, a batch (B, N, n) (the empirical moment, so a
        Monte Carlo run with given initial states is compared conditionally), or
        ``None`` for i.i.d. standard normal states (``Q(0) = (I - J) (x) I_n``),
        the default of :func:`~consensus_env.sim.dynamics.simulate`.
        """
        big_n, n = self.N, self.n
        if x0 is None:
            proj = np.eye(big_n) - np.full((big_n, big_n), 1.0 / big_n)
            return np.kron(proj, np.eye(n))
        x = np.asarray(x0, dtype=np.float64)
        if x.shape == (big_n, n):
            x = x[None]
        if x.ndim != 3 or x.shape[1:] != (big_n, n):
            raise ValueError(
                f"x0 must have shape (N, n) = ({big_n}, {n}) or (B, N, n), found {x.shape}"
            )
        xc = (x - x.mean(axis=1, keepdims=True)).reshape(x.shape[0], self.D)
        return xc.T @ xc / x.shape[0]

    # ---------------------------------------------------------- EM recursion
    def em_moments(self, kmat: np.ndarray, x0: Any, h: float, steps: int) -> EMMoments:
        """Exact moments of the Euler-Maruyama chain, recursion (EM), any size."""
        moments, _ = self.em_propagate(kmat, self.initial_moment(x0), h, steps)
        return moments

    def em_propagate(
        self, kmat: np.ndarray, q: np.ndarray, h: float, steps: int
    ) -> tuple[EMMoments, np.ndarray]:
        """Run recursion (EM) ``steps`` times from the full-state moment ``q``.

        ``Q <- Phi Q Phi^T + h sum_c G_c Q G_c^T`` with ``Phi = I + h A``; the
        returned final ``Q`` lets piecewise-constant gain schedules chain
        segments exactly (see :meth:`initial_moment` for what ``Q`` is).
        """
        if not (h > 0 and np.isfinite(h)):
            raise ValueError(f"h must be finite and > 0, found {h}")
        a = self.drift_matrix(kmat)
        phi = (sp.eye(self.D, format="csr") + h * a).tocsr()
        big_n = self.N
        msd = np.empty(steps + 1)
        drift = np.empty(steps + 1)
        for k in range(steps + 1):
            q4 = q.reshape(big_n, self.n, big_n, self.n)
            blk = np.einsum("iaja->ij", q4)  # sum_a Q[(i,a),(j,a)]
            drift[k] = blk.sum() / big_n**2
            msd[k] = np.trace(blk) - blk.sum() / big_n
            if k == steps:
                break
            aq = phi @ q
            q = (phi @ aq.T).T + h * self.noise_action(q, kmat)
            q = 0.5 * (q + q.T)
        return EMMoments(times=h * np.arange(steps + 1), msd=msd, drift_ms=drift), q

    def readouts(self) -> tuple[np.ndarray, np.ndarray]:
        """Row-major ``vec`` weights ``w`` with ``E||delta||^2 = w_msd . vec(Q)`` and
        ``E||avg x - avg x(0)||^2 = w_drift . vec(Q)`` (see :meth:`em_propagate`)."""
        big_n = self.N
        proj = np.eye(big_n) - np.full((big_n, big_n), 1.0 / big_n)
        mean = np.full((big_n, big_n), 1.0 / big_n**2)
        eye_n = np.eye(self.n)
        return np.kron(proj, eye_n).ravel(), np.kron(mean, eye_n).ravel()

    # ------------------------------------------------------- continuous time
    def initial_z_moment(self, x0: Any = None) -> np.ndarray:
        """``E[z(0) z(0)^T]`` in the orthonormal coordinates ``z = U^T X`` (D, D).

        The first ``d`` rows/columns are ``P(0) = E[delta_bar delta_bar^T]``, the
        last ``n`` the (zero) drift of the average; ``x0`` as for
        :meth:`initial_moment`.
        """
        u = self.basis
        return u.T @ self.initial_moment(x0) @ u

    def integrated_disagreement(self, kmat: np.ndarray, x0: Any = None) -> float:
        """Exact ``int_0^inf E||delta(t)||^2 dt = tr S``, ``S = -L_P^{-1} P(0)`` (dense).

        Finite only for an m.s. stable loop (check :meth:`stability` first).
        """
        d = self.d
        p0 = self.initial_z_moment(x0)[:d, :d].reshape(-1)
        s = np.linalg.solve(self.generator(kmat, "dd"), -p0)
        return float(np.eye(d).reshape(-1) @ s)

    def msd(self, kmat: np.ndarray, times: Any, x0: Any = None) -> np.ndarray:
        """Exact ``E||delta(t)||^2`` at ``times`` (solution of (M))."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if np.any(t < 0):
            raise ValueError("times must be >= 0")
        # The dense route pays for building the generator (C d^4 flops) once and is
        # then cheap; for a one-off evaluation of a larger system the matrix-free
        # route is faster.
        if self.dense and (self.D <= 20 or self._key(kmat, "gendd") in self._cache):
            d = self.d
            p0 = self.initial_z_moment(x0)[:d, :d].reshape(-1)
            gen = self.generator(kmat, "dd")
            w = np.eye(d).reshape(-1)
            order = np.argsort(t)
            out = np.empty_like(t)
            prev, vec = 0.0, p0
            for idx in order:
                vec = expm_multiply(gen * (t[idx] - prev), vec) if t[idx] > prev else vec
                prev = t[idx]
                out[idx] = w @ vec
            return out
        return self.msd_matrix_free(kmat, t, x0)

    def second_moment(self, kmat: np.ndarray, times: Any, x0: Any = None) -> np.ndarray:
        """Exact full-state ``E[(x(t) - 1 (x) avg x(0)) (x(t) - 1 (x) avg x(0))^T]``.

        Shape (T, N n, N n), agent-major (index ``i n + a``).  This is what
        per-agent-gain users need: it holds the disagreement, the drift of the
        average (not preserved by per-agent gains) and their correlation.
        Dense regime only.
        """
        self._require_dense("the full second moment")
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if np.any(t < 0):
            raise ValueError("times must be >= 0")
        u = self.basis
        gen = self.generator(kmat, "z")
        vec0 = self.initial_z_moment(x0).reshape(-1)
        out = np.empty((t.size, self.D, self.D))
        for i, ti in enumerate(t):
            zz = (
                expm_multiply(gen * ti, vec0).reshape(self.D, self.D)
                if ti > 0
                else (vec0.reshape(self.D, self.D))
            )
            out[i] = u @ zz @ u.T
        return out

    def msd_expm(self, kmat: np.ndarray, horizon: float, x0: Any = None) -> float:
        """``E||delta(T)||^2`` through ``scipy.linalg.expm`` of the dense ``P`` generator.

        An independent second route to :meth:`msd` (dense regime), for cross-checks.
        """
        import scipy.linalg as sla

        d = self.d
        p0 = self.initial_z_moment(x0)[:d, :d].reshape(-1)
        return float(np.eye(d).reshape(-1) @ sla.expm(self.generator(kmat, "dd") * horizon) @ p0)

    def msd_matrix_free(self, kmat: np.ndarray, times: Any, x0: Any = None) -> np.ndarray:
        """``E||delta(t)||^2`` at ``times`` by ``expm_multiply`` of the matrix-free
        full-state operator (structured noise action), whatever the size regime.

        The route :meth:`msd` takes for large systems; for small ones an
        independent check of the dense route.
        """
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if np.any(t < 0):
            raise ValueError("times must be >= 0")
        op = self._linear_operator(kmat, project=False)
        q0 = self.initial_moment(x0).reshape(-1)
        order = np.argsort(t)
        out = np.empty_like(t)
        prev, vec = 0.0, q0
        tr = float(2 * self.D * self.drift_matrix(kmat).diagonal().sum())
        big_n, n = self.N, self.n
        for idx in order:
            if t[idx] > prev:
                vec = expm_multiply((t[idx] - prev) * op, vec, trace=(t[idx] - prev) * tr)
            prev = t[idx]
            q4 = vec.reshape(big_n, n, big_n, n)
            blk = np.einsum("iaja->ij", q4)
            out[idx] = np.trace(blk) - blk.sum() / big_n
        return out

    # ------------------------------------------------------------ stability
    def _vech_abscissa(self, kmat: np.ndarray) -> float:
        return float(np.linalg.eigvals(self.symmetric_generator(kmat)).real.max())

    def _lyapunov_verdict(self, kmat: np.ndarray) -> bool | None:
        """The m.s. verdict from the solution of ``L_P(P) = -I`` (no eigenvalues).

        ``L_P`` is resolvent positive, so (Schneider; Damm, *Rational Matrix
        Equations in Stochastic Control*, Thm 3.2.10) ``L_P`` is stable iff
        there is ``X >= 0`` with ``L_P(X) < 0``.  With ``P`` the computed
        solution and ``R = L_P(P) + I`` its residual, ``||R|| < 1`` gives:

        * if ``L_P`` is stable, ``P >= (1 - ||R||) (-L_P^{-1}(I)) > 0``
          (``-L_P^{-1}`` is a positive map), so a ``P`` that is not positive
          definite (Cholesky fails) proves instability;
        * if ``P > 0``, ``L_P(P) = -I + R < 0`` proves stability, and a Perron
          left eigenvector ``W >= 0`` gives ``-alpha >= (1 - ||R||) / lambda_max(P)
          >= 1 / (2 tr P)``.

        ``None`` (undecided) when the solve fails, ``||R||_F >= 1/2``, or
        ``tr P`` or ``max |P|`` exceeds ``1e8`` -- the abscissa is then within
        about ``1e-8`` of the eigenvalue test's tolerance band, or the numbers
        are not trustworthy -- so that :meth:`stability` falls back to the
        eigenvalues and its verdict is always that of the eigenvalue test
        (``alpha < -1e-10 max(1, |alpha|)``).
        """
        d = self.d
        off, upper = self._graph_op("vech")[3:]
        sym = self.symmetric_generator(kmat)
        rhs = off - 1.0  # vech(-I)
        try:
            x = np.linalg.solve(sym, rhs)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e8:
            return None
        residual = sym @ x - rhs  # vech(L_P(P) + I)
        if np.sum(residual**2 * (1.0 + off)) >= 0.25:  # ||R||_F^2 of the full matrix
            return None
        p = np.zeros((d, d))
        p[upper] = x
        p[upper[::-1]] = x
        try:
            np.linalg.cholesky(p)
        except np.linalg.LinAlgError:
            return False
        return True if np.trace(p) < 1e8 else None

    def stability(self, kmat: np.ndarray) -> MSStability:
        """Exact m.s. verdict: spectral abscissa ``alpha`` of the ``P`` generator.

        ``stable`` is ``alpha < -1e-10 max(1, |alpha|)``.  In the dense regime
        the verdict comes from the Lyapunov-type equation ``L_P(P) = -I``
        (:meth:`_lyapunov_verdict`: one ``m x m`` solve, ``m = d (d+1)/2``,
        and a Cholesky factorisation), and the abscissa is computed on first
        access from the eigenvalues of :meth:`symmetric_generator`; near the
        threshold (``|alpha|`` below about ``1e-8``) the verdict is that of
        the eigenvalues of the full ``d^2 x d^2`` generator.  Past the dense
        limit: ``eigs`` on the matrix-free operator.
        """
        if self.dense:
            verdict = self._lyapunov_verdict(kmat)
            if verdict is not None:
                kcopy = np.array(kmat, dtype=np.float64)
                return MSStability(stable=verdict, compute=lambda: self._vech_abscissa(kcopy))
            ev = np.linalg.eigvals(self.generator(kmat, "dd"))
            alpha = float(ev.real.max())
        else:
            op = self._linear_operator(kmat, project=True)
            ev = spla.eigs(
                op,
                k=2,
                which="LR",
                return_eigenvectors=False,
                tol=1e-10,
                v0=arpack_start(op.shape[0]),
            )
            alpha = float(ev.real.max())
        tol = 1e-10 * max(1.0, abs(alpha))
        return MSStability(stable=alpha < -tol, abscissa=alpha, rate=-alpha)

    def consensus_value_error(self, kmat: np.ndarray, x0: Any = None) -> float:
        """Exact ``E||x* - avg x(0)||^2 = lim E||avg x(t) - avg x(0)||^2``.

        With ``y = sqrt(N)(avg - avg0)``, ``S = int_0^inf P dt = -L_P^{-1} P(0)``,
        ``S_dy = -A_dd^{-1}(S A_yd^T + sum_c G_dd S G_yd^T)`` and
        ``E y y^T(inf) = A_yd S_dy + S_dy^T A_yd^T + sum_c G_yd S G_yd^T``
        (``A_yd = 0`` for a common gain: the average is then a martingale).

        Raises
        ------
        ValueError
            If the loop is not m.s. stable (the error is then infinite).
        """
        st = self.stability(kmat)
        if not st.stable:
            raise ValueError(
                f"the closed loop is not mean-square stable (abscissa {st.abscissa:.4g}); "
                "the consensus-value error is infinite"
            )
        d = self.d
        a, g = self.z_operators(kmat)
        z0 = self.initial_z_moment(x0)
        p0 = z0[:d, :d]
        s = np.linalg.solve(self.generator(kmat, "dd"), -p0.reshape(-1)).reshape(d, d)
        a_dd, a_yd = a[:d, :d], a[d:, :d]
        g_dd, g_yd = g[:, :d, :d], g[:, d:, :d]
        rhs = s @ a_yd.T + np.einsum("cpq,qr,csr->ps", g_dd, s, g_yd)
        s_dy = -np.linalg.solve(a_dd, rhs)
        yy = a_yd @ s_dy + s_dy.T @ a_yd.T + np.einsum("cpq,qr,csr->ps", g_yd, s, g_yd)
        return float(np.trace(yy)) / self.N

    # -------------------------------------------------------- schedule cost
    def schedule_cost(
        self,
        kmats: Sequence[np.ndarray],
        durations: Sequence[float],
        x0: Any = None,
        *,
        terminal_weight: float = 0.0,
        consensus_weight: float = 0.0,
        gain_penalty: float = 0.0,
    ) -> float:
        """Exact expected cost of a piecewise-constant gain schedule.

        ``J = int_0^T E||delta||^2 dt + terminal_weight E||delta(T)||^2
        + consensus_weight E||avg x(T) - avg x(0)||^2
        + gain_penalty sum_s tau_s mean_i ||K_i,s||_F^2``, propagating ``E[z z^T]``
        exactly through each segment with an augmented ``expm_multiply``.

        The costs of the standard initial law (``x0=None``) are remembered per
        schedule (:data:`SCHEDULE_COST_MEMORY` of them): the optimisers revisit
        the same gains (a schedule search starts from the constant-gain search).
        """
        self._require_dense("schedule costs")
        if len(kmats) != len(durations):
            raise ValueError("one duration per schedule segment is needed")
        weights = (terminal_weight, consensus_weight, gain_penalty)
        key = None
        if x0 is None and all(isinstance(v, float | int) for v in (*weights, *durations)):
            key = (
                tuple((np.shape(k), np.asarray(k, dtype=np.float64).tobytes()) for k in kmats),
                tuple((type(v), v) for v in (*weights, *durations)),
            )
            if key in self._costs:
                return self._costs[key]
        value = self._schedule_cost(kmats, durations, x0, *weights)
        if key is not None:
            if len(self._costs) >= SCHEDULE_COST_MEMORY:
                self._costs.clear()
            self._costs[key] = value
        return value

    def _schedule_cost(
        self,
        kmats: Sequence[np.ndarray],
        durations: Sequence[float],
        x0: Any,
        terminal_weight: float,
        consensus_weight: float,
        gain_penalty: float,
    ) -> float:
        """The body of :meth:`schedule_cost` (no memory)."""
        d, dim = self.d, self.D
        vec = self.initial_z_moment(x0).reshape(-1)
        w = np.zeros((dim, dim))
        w[:d, :d] = np.eye(d)
        w = w.reshape(-1)
        running = 0.0
        for kmat, tau in zip(kmats, durations, strict=True):
            if tau < 0:
                raise ValueError("durations must be >= 0")
            if tau == 0:
                continue
            gen = self.generator(kmat, "z")
            aug = np.zeros((dim * dim + 1, dim * dim + 1))
            aug[:-1, :-1] = gen
            aug[-1, :-1] = w
            with np.errstate(over="ignore", invalid="ignore"):
                out = expm_multiply(aug * tau, np.append(vec, 0.0))
            if not np.all(np.isfinite(out)):
                return np.inf
            running += out[-1]
            vec = out[:-1]
            running += gain_penalty * tau * float(np.mean(np.sum(kmat**2, axis=(1, 2))))
        zz = vec.reshape(dim, dim)
        term = float(np.trace(zz[:d, :d]))
        drift = float(np.trace(zz[d:, d:])) / self.N
        return float(running + terminal_weight * term + consensus_weight * drift)


# ----------------------------------------------------------------- helpers
_ENGINES: dict[tuple, MomentEngine] = {}


def cached_engine(network: Network, noise: Any, state_dim: int) -> MomentEngine:
    """One engine per network and noise (by content), so that the module's functions
    reuse its graph operators across calls; the 4 most recent with ``N n <= 20`` are
    kept (an engine keeps its per-gain generators: larger ones are not held on to)."""
    if not isinstance(network, Network) or not isinstance(noise, NoiseModel | BoundNoise):
        return MomentEngine(network, noise, state_dim)  # its own errors
    if network.num_agents * int(state_dim) > 20:
        return MomentEngine(network, noise, state_dim)
    bound = noise.bind(network, state_dim) if isinstance(noise, NoiseModel) else noise
    if not bound.is_linear:
        return MomentEngine(network, bound, state_dim)
    key = (
        network.num_agents,
        network.receivers.tobytes(),
        network.senders.tobytes(),
        np.asarray(network.weights, dtype=np.float64).tobytes(),
        int(state_dim),
        bound.state_dim,
        bound.brownian_index.tobytes(),
        np.asarray(bound.linear_matrices(), dtype=np.float64).tobytes(),
    )
    eng = _ENGINES.pop(key, None)
    if eng is None:
        eng = MomentEngine(network, bound, state_dim)
    _ENGINES[key] = eng  # most recent last
    while len(_ENGINES) > 4:
        _ENGINES.pop(next(iter(_ENGINES)))
    return eng
