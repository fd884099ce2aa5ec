"""Exact Euler-Maruyama second moments and gain optimisers for large sparse networks.

The dense moment engine (:mod:`consensus_env.exact.dense`) builds generators on
``vec(Q)``, ``(N n)^2 x (N n)^2``, and stops at ``N n = 50``.  For scalar
states (``n = 1``) and scalar intensities ``f_ji(x) = sigma_ji x`` this module
propagates the full second moment ``Q_t = E[X_t X_t^T]`` (``X = x - 1 avg x(0)``,
``N x N``) of the Euler-Maruyama chain with sparse operators only::

    Q_{t+1} = Phi Q_t Phi^T + h D M(Q_t) D,     Phi = I - h D L,  D = diag(k_1..k_N),
    M(Q)_{i(e) i(f)} += a_e sigma_e a_f sigma_f (Q_{j j'} - Q_{j i'} - Q_{i j'} + Q_{i i'})

over the pairs of channels ``e = (i <- j)``, ``f = (i' <- j')`` that share a
Brownian motion (``e = f`` under independent coupling, where ``M(Q)`` is
diagonal; the two directions of a link under symmetric coupling).  This is
recursion (EM) of :mod:`consensus_env.exact.dense` written for per-agent scalar
gains: ``G_c Q G_c^T`` has exactly these entries.  A step costs two sparse
products with an ``N x N`` dense matrix (``O(|E| N)``), no ``N^4`` object is
ever formed, and memory is ``O(N^2)`` per stored step.

Cost and gradient
-----------------
For gains held constant over ``S`` steps of length ``h``::

    J(k) = h sum_{t<S} E||delta_t||^2 + w_T E||delta_S||^2 + w_c E||avg_S - avg_0||^2
           + gain_penalty h S mean_i k_i^2,

the left-point sum of the running cost of
:meth:`~consensus_env.exact.dense.MomentEngine.schedule_cost` on the chain itself.
Its gradient in all ``k_i`` comes from one adjoint (backward) sweep,
``Lambda_t = C_t + Phi^T Lambda_{t+1} Phi + h M^*(D Lambda_{t+1} D)``, and::

    dJ/dk_i = sum_t [ -2 h sum_j (Lambda_{t+1} o L Q_t Phi^T)_ij
                      + 2 h sum_j (Lambda_{t+1})_ij M(Q_t)_ij k_j ] + (penalty term),

so a gradient costs about twice a cost evaluation, whatever ``N``.
scipy's L-BFGS-B then finds exact-optimal per-agent gains; the best constant
gain is the same problem on the line ``k_i = k``; a piecewise-constant
schedule (per segment ``s``: ``D_s``, ``Phi_s``) sums the same terms over its
segment's steps, which gives the exact-optimal open-loop schedule.

Scope: ``n = 1``, scalar (homogeneous or per-channel) intensities, either
coupling; the chain's step ``h`` is that of the simulator being matched.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from consensus_env.exact.optimise import minimise_gains
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel, bind_noise

__all__ = ["LargeGainOptimum", "SparseEMMoments"]


@dataclass(frozen=True)
class LargeGainOptimum:
    """Result of the optimisers of :class:`SparseEMMoments`.

    Attributes
    ----------
    gain : float or ndarray
        Optimal common gain ``k``, per-agent gains ``k_i`` (N,) or schedule ``k_s``
        (segments,).
    value : float
        Exact cost ``J`` at the optimum.
    success : bool
        L-BFGS-B's convergence flag.
    evaluations : int
        Cost-and-gradient evaluations.
    seconds : float
        Wall time of the optimisation.
    """

    gain: Any
    value: float
    success: bool
    evaluations: int
    seconds: float


def _whole_steps(steps: Any, *, minimum: int) -> int:
    """``steps`` as an ``int >= minimum``; a fraction, a bool or a smaller number is refused."""
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer):
        if not (isinstance(steps, float | np.floating) and float(steps).is_integer()):
            raise ValueError(f"steps must be a whole number >= {minimum}, found {steps!r}")
    if steps < minimum:
        raise ValueError(f"steps must be a whole number >= {minimum}, found {steps!r}")
    return int(steps)


class SparseEMMoments:
    """Exact EM second moments, cost and adjoint gradient for per-agent scalar gains.

    Parameters
    ----------
    network : Network
        Communication graph (any size; sparse).
    noise : NoiseModel or BoundNoise
        Scalar intensities ``sigma_ji`` (homogeneous or per channel), either coupling.
    h : float
        Euler-Maruyama step of the chain.

    Raises
    ------
    TypeError
        For matrix or function intensities, or a network that is not a Network.
    ValueError
        For a bad ``h``.
    """

    def __init__(self, network: Network, noise: NoiseModel | BoundNoise, h: float) -> None:
        bound = bind_noise(network, noise, 1)
        if bound.kind != "scalar" or bound.state_dim != 1:
            raise TypeError(
                "SparseEMMoments needs scalar states (n = 1) and scalar intensities "
                f"sigma_ji; found kind={bound.kind!r}, n={bound.state_dim} (use "
                "consensus_env.exact.dense.MomentEngine)"
            )
        if bound.num_channels != network.num_channels:
            raise ValueError("noise was bound for another network")
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"h must be finite and > 0, found {h}")
        self.network, self.noise, self.h = network, bound, float(h)
        self.N = n_ag = network.num_agents
        self.L = network.laplacian(sparse=True).tocsr().astype(np.float64)
        rcv, snd = network.receivers, network.senders
        amp = network.weights * bound.sigma  # a_e sigma_e
        bidx = bound.brownian_index
        order = np.argsort(bidx, kind="stable")
        pe, pf = [], []
        starts = np.flatnonzero(np.r_[True, np.diff(bidx[order]) != 0])
        for lo, hi in zip(starts, [*starts[1:], len(order)], strict=True):
            members = order[lo:hi]
            for e in members:
                for f in members:
                    pe.append(e)
                    pf.append(f)
        pe_a, pf_a = np.asarray(pe, dtype=np.int64), np.asarray(pf, dtype=np.int64)
        self._w = amp[pe_a] * amp[pf_a]
        self._ri, self._rj = rcv[pe_a], rcv[pf_a]  # row / column of M's entry
        self._si, self._sj = snd[pe_a], snd[pf_a]
        self._eye = sp.eye(n_ag, format="csr")

    # -------------------------------------------------------------- pieces
    def initial_moment(self, x0: Any = None) -> np.ndarray:
        """``Q_0``: ``(I - J)`` for i.i.d. standard normal states (``simulate``'s default),
        or the centred moment of a given ``(N, 1)`` state or ``(B, N, 1)`` batch."""
        n_ag = self.N
        if x0 is None:
            return np.eye(n_ag) - np.full((n_ag, n_ag), 1.0 / n_ag)
        x = np.asarray(x0, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise ValueError("x0 must be finite, found NaN or inf")
        if x.shape == (n_ag, 1):
            x = x[None]
        if x.ndim != 3 or x.shape[1:] != (n_ag, 1):
            raise ValueError(
                f"x0 must have shape (N, 1) = ({n_ag}, 1) or (B, N, 1), found {x.shape}"
            )
        xc = (x - x.mean(axis=1, keepdims=True))[:, :, 0]
        return xc.T @ xc / x.shape[0]

    def noise_matrix(self, q: np.ndarray) -> sp.csr_matrix:
        """``M(Q)`` (sparse, symmetric): ``sum_c G_c Q G_c^T`` at unit gain."""
        s = q[self._si, self._sj] - q[self._si, self._rj] - q[self._ri, self._sj]
        s += q[self._ri, self._rj]
        return sp.csr_matrix((self._w * s, (self._ri, self._rj)), shape=(self.N, self.N))

    def _gains(self, gain: Any) -> np.ndarray:
        k = np.asarray(gain, dtype=np.float64)
        if k.ndim == 0:
            k = np.full(self.N, float(k))
        if k.shape != (self.N,) or not np.all(np.isfinite(k)):
            raise ValueError(
                f"gain must be finite, a scalar or shape ({self.N},); found {k.shape}"
            )
        return k

    def _phi(self, k: np.ndarray) -> sp.csr_matrix:
        return (self._eye - self.h * sp.diags(k) @ self.L).tocsr()

    def step(self, q: np.ndarray, gain: Any) -> np.ndarray:
        """One step of the recursion: ``Phi Q Phi^T + h D M(Q) D``."""
        k = self._gains(gain)
        phi = self._phi(k)
        y = phi @ q
        out = (phi @ y.T).T
        m = self.noise_matrix(q)
        out += self.h * (sp.diags(k) @ m @ sp.diags(k)).toarray()
        return 0.5 * (out + out.T)

    @staticmethod
    def msd(q: np.ndarray) -> float:
        """``E||delta||^2 = tr Q - 1^T Q 1 / N``."""
        return float(np.trace(q) - q.sum() / q.shape[0])

    @staticmethod
    def drift(q: np.ndarray) -> float:
        """``E||avg x - avg x(0)||^2 = 1^T Q 1 / N^2``."""
        return float(q.sum() / q.shape[0] ** 2)

    def moments(self, gain: Any, steps: int, x0: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``E||delta_t||^2`` and ``E||avg_t - avg_0||^2`` for ``t = 0..steps``.

        ``steps`` is a whole number ``>= 0``.  Once the chain overflows (a
        gain far past the stable range) both moments are ``inf`` from that
        step on, never ``nan`` (as :meth:`cost` returns ``J = inf``).
        """
        steps = _whole_steps(steps, minimum=0)
        self._gains(gain)
        q = self.initial_moment(x0)
        msd, drift = [self.msd(q)], [self.drift(q)]
        with np.errstate(over="ignore", invalid="ignore"):
            for t in range(steps):
                q = self.step(q, gain)
                if not np.isfinite(q).all():
                    left = steps - t
                    msd.extend([np.inf] * left)
                    drift.extend([np.inf] * left)
                    break
                msd.append(self.msd(q))
                drift.append(self.drift(q))
        return np.array(msd), np.array(drift)

    # --------------------------------------------------------- cost + grad
    def _schedule(self, gain: Any, steps: int) -> np.ndarray:
        """Gains as a ``(segments, N)`` schedule of equal segments covering ``steps``."""
        g = np.asarray(gain, dtype=np.float64)
        if g.ndim == 2:
            if g.shape[1] != self.N or g.shape[0] < 1 or steps % g.shape[0]:
                raise ValueError(
                    f"a gain schedule must have shape (segments, N) = (S, {self.N}) with "
                    f"segments dividing steps = {steps}; found {g.shape}"
                )
            if not np.all(np.isfinite(g)):
                raise ValueError("gain must be finite, found NaN or inf")
            return g
        return self._gains(g)[None, :]

    def cost(
        self,
        gain: Any,
        steps: int,
        x0: Any = None,
        *,
        terminal_weight: float = 0.0,
        consensus_weight: float = 0.0,
        gain_penalty: float = 0.0,
        gradient: bool = True,
    ) -> tuple[float, np.ndarray | None]:
        """Exact cost ``J`` of the module docstring and (optionally) its gradient.

        Parameters
        ----------
        gain : float, array (N,) or array (segments, N)
            Common gain, per-agent gains, or a piecewise-constant schedule of
            per-agent gains over equal segments (``segments`` divides ``steps``;
            the gain penalty then sums ``h * steps/segments * mean_i k_{s,i}^2``).
        steps : int
            ``S``, steps of the chain.

        Returns
        -------
        (J, grad)
            ``grad`` has the shape of the per-agent gains, ``(N,)`` or
            ``(segments, N)`` (``None`` without ``gradient``); ``J = inf`` if
            the chain overflows.
        """
        steps = _whole_steps(steps, minimum=1)
        for name, value in (
            ("terminal_weight", terminal_weight),
            ("consensus_weight", consensus_weight),
            ("gain_penalty", gain_penalty),
        ):
            if isinstance(value, bool) or not np.isfinite(np.float64(value)):
                raise ValueError(f"{name} must be a finite number, found {value!r}")
        sched = self._schedule(gain, steps)
        per = steps // sched.shape[0]
        w = self._w
        phis = [self._phi(k) for k in sched]
        kks = [w * k[self._ri] * k[self._rj] for k in sched]  # a_e sigma_e a_f sigma_f k_i k_i'
        stored: list[tuple[np.ndarray, np.ndarray]] | None = [] if gradient else None
        running, q = self._forward(phis, kks, per, steps, self.initial_moment(x0), stored)
        if q is None:
            return np.inf, (np.full(sched.shape, np.nan) if gradient else None)
        value = (
            running
            + terminal_weight * self.msd(q)
            + consensus_weight * self.drift(q)
            + gain_penalty * self.h * per * float(np.sum(np.mean(sched**2, axis=1)))
        )
        if stored is None:
            return float(value), None
        n_ag = self.N
        lam = terminal_weight * (np.eye(n_ag) - 1.0 / n_ag) + consensus_weight / n_ag**2
        grad = self._adjoint_gradient(sched, phis, kks, per, stored, lam)
        grad += gain_penalty * self.h * per * 2.0 * sched / n_ag
        return float(value), (grad if np.ndim(gain) == 2 else grad[0])

    def _forward(
        self,
        phis: list[sp.csr_matrix],
        kks: list[np.ndarray],
        per: int,
        steps: int,
        q: np.ndarray,
        stored: list[tuple[np.ndarray, np.ndarray]] | None,
    ) -> tuple[float, np.ndarray | None]:
        """The chain ``Q_0..Q_S`` with the running cost ``h sum_{t<S} E||delta_t||^2``;
        ``((Phi Q_t)^T, s(Q_t))`` of every step appended to ``stored`` (for the
        adjoint sweep).  ``Q_S`` is ``None`` if the chain overflows."""
        h, ri, rj, si, sj = self.h, self._ri, self._rj, self._si, self._sj
        running = 0.0
        with np.errstate(over="ignore", invalid="ignore"):
            for t in range(steps):
                phi, kk = phis[t // per], kks[t // per]
                running += h * self.msd(q)
                # Q symmetric: Phi Q Phi^T = Phi (Phi Q)^T, both products on C-ordered arrays
                y_t = np.ascontiguousarray((phi @ q).T)
                pair = q[si, sj] - q[si, rj] - q[ri, sj] + q[ri, rj]
                if stored is not None:
                    stored.append((y_t, pair))
                q = phi @ y_t
                np.add.at(q, (ri, rj), h * kk * pair)  # + h D M(Q) D
                if not np.isfinite(q).all():
                    return running, None
        return running, q

    def _adjoint_gradient(
        self,
        sched: np.ndarray,
        phis: list[sp.csr_matrix],
        kks: list[np.ndarray],
        per: int,
        stored: list[tuple[np.ndarray, np.ndarray]],
        lam: np.ndarray,
    ) -> np.ndarray:
        """``dJ/dk`` without the penalty term by the adjoint sweep from
        ``Lambda_S = lam`` (``w_T (I - J) + w_c 11^T / N^2``):
        ``Lambda_t = C_t + F_t^*(Lambda_{t+1})``."""
        h, n_ag, lap = self.h, self.N, self.L
        ri, rj, si, sj, w = self._ri, self._rj, self._si, self._sj, self._w
        grad = np.zeros(sched.shape)
        phis_t = [phi.T.tocsr() for phi in phis]
        diag = np.arange(n_ag)
        for t in range(len(stored) - 1, -1, -1):
            seg = t // per
            k, kk, g = sched[seg], kks[seg], grad[seg]
            y_t, pair = stored[t]
            x = lap @ y_t  # L Q Phi^T
            g -= 2.0 * h * np.einsum("ij,ij->i", lam, x)
            # sum_j Lambda_ij M_ij k_j over M's pattern
            np.add.at(g, ri, 2.0 * h * w * pair * lam[ri, rj] * k[rj])
            if t == 0:
                break
            # Lambda_t = h (I - J) + Phi^T Lambda Phi + h M^*(D Lambda D), Phi, D of step t
            phi_t = phis_t[seg]
            z = np.ascontiguousarray((phi_t @ lam).T)
            new = phi_t @ z
            c = h * kk * lam[ri, rj]
            np.add.at(new, (si, sj), c)
            np.add.at(new, (si, rj), -c)
            np.add.at(new, (ri, sj), -c)
            np.add.at(new, (ri, rj), c)
            new[diag, diag] += h
            new -= h / n_ag
            lam = new
        return grad

    # ---------------------------------------------------------- optimisers
    def default_bounds(self) -> tuple[float, float]:
        """``(1e-6, 1 / (h d_max))``: gains for which ``Phi = I - h D L`` is a contraction-
        safe Euler step (``h k lambda_max(L) <= 2``, since ``lambda_max <= 2 d_max``)."""
        d_max = float(self.L.diagonal().max())
        return 1e-6, 1.0 / (self.h * max(d_max, 1e-12))

    def _minimise(
        self,
        steps: int,
        x0: Any,
        bounds: tuple[float, float] | None,
        weights: dict[str, float],
        *,
        size: int = 0,
        expand: Any = None,
        reduce: Any = None,
        maxiter: int | None = None,
    ) -> LargeGainOptimum:
        """:func:`consensus_env.exact.dense.minimise_gains` on this exact cost.

        Step 1 (best common gain) uses cost evaluations only, on a 6-point grid
        and bounded Brent; step 2 (``size`` gains, ``expand`` maps them to the
        cost's gain argument and ``reduce`` the cost's gradient back) uses the
        adjoint gradient.
        """

        lo, hi = bounds if bounds is not None else self.default_bounds()
        t0, count = time.perf_counter(), [0]

        def constant(v: float) -> float:
            count[0] += 1
            val = self.cost(float(v), steps, x0, gradient=False, **weights)[0]
            return val if np.isfinite(val) else np.inf

        def vector(v: np.ndarray) -> tuple[float, np.ndarray]:
            count[0] += 1
            val, g = self.cost(expand(v), steps, x0, **weights)
            if not np.isfinite(val):
                return 1e300, np.zeros(size)
            return val, reduce(g)

        res = minimise_gains(
            constant,
            (lo, hi),
            grid=6,
            xatol=1e-5,
            vector_cost=vector if size else None,
            size=size,
            maxiter=maxiter,
            vector_jac=True,
        )
        return LargeGainOptimum(
            gain=res.gain,
            value=float(res.value),
            success=bool(res.success),
            evaluations=count[0],
            seconds=time.perf_counter() - t0,
        )

    def optimal_constant_gain(
        self,
        steps: int,
        x0: Any = None,
        *,
        bounds: tuple[float, float] | None = None,
        **weights: float,
    ) -> LargeGainOptimum:
        """Exact-optimal common gain ``k`` (grid and bounded Brent on the exact cost)."""
        return self._minimise(steps, x0, bounds, weights)

    def optimal_agent_gains(
        self,
        steps: int,
        x0: Any = None,
        *,
        bounds: tuple[float, float] | None = None,
        maxiter: int = 200,
        **weights: float,
    ) -> LargeGainOptimum:
        """Exact-optimal per-agent gains ``k_i``: the best common gain, then L-BFGS-B
        with the adjoint gradient from it; never worse than the common gain."""
        return self._minimise(
            steps,
            x0,
            bounds,
            weights,
            size=self.N,
            expand=lambda v: v,
            reduce=lambda g: g,
            maxiter=maxiter,
        )

    def optimal_schedule(
        self,
        steps: int,
        segments: int,
        x0: Any = None,
        *,
        bounds: tuple[float, float] | None = None,
        maxiter: int = 200,
        **weights: float,
    ) -> LargeGainOptimum:
        """Exact-optimal open-loop schedule of common gains ``k_1..k_segments``.

        Equal segments of ``steps / segments`` steps; the best common gain, then
        L-BFGS-B with the adjoint gradient ``dJ/dk_s = sum_i dJ/dk_{s,i}``;
        never worse than the common gain.
        """
        if isinstance(segments, bool) or not isinstance(segments, int) or segments < 1:
            raise ValueError(f"segments must be a positive integer, found {segments!r}")
        if steps % segments:
            raise ValueError(f"segments = {segments} must divide steps = {steps}")
        n_ag = self.N
        return self._minimise(
            steps,
            x0,
            bounds,
            weights,
            size=segments,
            expand=lambda v: np.repeat(np.asarray(v)[:, None], n_ag, axis=1),
            reduce=lambda g: g.sum(axis=1),
            maxiter=maxiter,
        )
