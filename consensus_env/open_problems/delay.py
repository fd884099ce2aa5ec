"""Measurement delay: agents act on measurements ``tau`` integrator steps old.

Chain (the integrator's Euler-Maruyama step, with the measurement taken at
step ``t - tau`` and used at step ``t``)::

    x_i(t+1) = x_i(t) + k sum_j a_ij r_ji(t - tau) (h + sigma_ji dW_ji(t - tau)),
    r_ji = x_j - x_i,   dW ~ N(0, h),

with a constant history ``x(-j) = x(0)`` (agents at rest before time 0).  The
increment ``k sum_j a_ij m_ji(t - tau)`` is the integrator's own step applied
to the delayed state (:meth:`DelayedConsensus.simulate` calls
:meth:`~consensus_env.sim.dynamics.ConsensusSDE.integrate` on ``x(t - tau)`` and
adds its increment to ``x(t)``), so one normal per Brownian motion and step is
drawn whatever the gain.

Exact second moments through the augmented state
------------------------------------------------
``dW(t - tau)`` enters ``x`` first at step ``t + 1``, so it is independent of
``X_t = (delta(t), delta(t-1), .., delta(t-tau))``.  With the unit
operators ``A``, ``G_c`` of :mod:`consensus_env.open_problems.operators`::

    X_{t+1} = F X_t + sqrt(h) k sum_c H_c X_t z_c,
    F = [[I, 0, .., 0, h k A], [I, 0, ..], .., [.., I, 0]]   (I + h k A if tau = 0),
    H_c X = (G_c delta(t - tau), 0, .., 0),

and ``S = E[X X^T]`` obeys ``S <- F S F^T + h k^2 sum_c H_c S H_c^T`` exactly
(size ``((tau + 1)(N - 1) n)^2``, applied matrix-free).  m.s. stable iff the
spectral radius of this map is ``< 1``.

Known closed form (checked in the tests): without noise each Laplacian mode is
``y(t+1) = y(t) - a y(t - tau)`` with ``a = h k lambda_m``, asymptotically stable
iff ``0 < a < 2 cos(tau pi / (2 tau + 1))`` (Levin and May, "A note on
difference-delay equations", Theoretical Population Biology 9, 1976), so the
noise-free gain limit is ``2 cos(tau pi / (2 tau + 1)) / (h lambda_N)``.

Wang and Elia's trade-off (small gains are robust to fading and delay but
slow) is :func:`delay_tradeoff`: the gain limit and the best m.s. rate as
functions of ``tau``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla

from consensus_env.exact.bisection import stability_edge
from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise, NoiseModel
from consensus_env.open_problems.base import OpenProblemModel, check_positive, disagreement_sq
from consensus_env.open_problems.checks import check_delay
from consensus_env.open_problems.operators import spectral_radius
from consensus_env.open_problems.paths import DisagreementPaths

__all__ = ["DelayRun", "DelayedConsensus", "check_delay", "delay_tradeoff", "noise_free_limit"]

#: Largest augmented dimension ``(tau + 1)(N - 1) n`` of the exact moments.
MAX_AUGMENTED_DIM = 400


@dataclass(frozen=True)
class DelayRun(DisagreementPaths):
    """Monte Carlo result: ``steps`` (T,) and ``disagreement`` (paths, T)."""

    steps: np.ndarray
    disagreement: np.ndarray


class DelayedConsensus(OpenProblemModel):
    """The delayed chain of the module docstring.

    Parameters
    ----------
    network : Network
        Connected graph.
    noise : NoiseModel or BoundNoise
        Scalar linear noise.
    tau : int
        Delay in integrator steps (``>= 0``).
    h : float
        Integrator step.
    state_dim : int
        ``n``.
    """

    def __init__(
        self,
        network: Network,
        noise: NoiseModel | BoundNoise,
        tau: int,
        *,
        h: float = 0.05,
        state_dim: int = 1,
    ) -> None:
        self._bind(network, noise, state_dim, model="delayed consensus")
        self.tau = check_delay(tau)
        self.h = check_positive("h", h)
        self.ops = self.unit_operators()
        self.d = self.ops.d
        self.dim = (self.tau + 1) * self.d

    # ---------------------------------------------------------- simulation
    def simulate(
        self,
        k: float,
        steps: int,
        *,
        paths: int = 2000,
        x0: np.ndarray | None = None,
        seed: int | None = 0,
        record_every: int = 1,
    ) -> DelayRun:
        """Monte Carlo: the integrator's step on the delayed state, added to the current one."""
        rng, sde, x = self._start(paths, x0, seed)
        hist = [x] * (self.tau + 1)  # hist[-1] = x(t), hist[0] = x(t - tau)
        rec, dis = [0], [disagreement_sq(x)]
        for t in range(1, int(steps) + 1):
            z = sde.draw_normals(rng, paths, 1)
            old = hist[0]
            incr = sde.integrate(old, self.h, z, gain=k).state - old
            new = hist[-1] + incr
            hist = [*hist[1:], new]
            if t % record_every == 0 or t == steps:
                rec.append(t)
                dis.append(disagreement_sq(new))
        return DelayRun(np.asarray(rec), np.stack(dis, axis=1))

    # -------------------------------------------------------------- moments
    def _apply(self, k: float, s: np.ndarray) -> np.ndarray:
        """``F S F^T + h k^2 sum_c H_c S H_c^T`` for ``S`` (dim, dim)."""
        d, tau, h = self.d, self.tau, self.h
        b = s.reshape(tau + 1, d, tau + 1, d)
        a = h * k * self.ops.a
        # (F S)_0 = S_0 + hkA S_tau ; (F S)_j = S_{j-1}
        fs = np.empty_like(b)
        if tau == 0:
            fs[0] = b[0] + np.einsum("pq,qjr->pjr", a, b[0])
        else:
            fs[0] = b[0] + np.einsum("pq,qjr->pjr", a, b[tau])
            fs[1:] = b[:tau]
        out = np.empty_like(b)
        if tau == 0:
            out[:, :, 0] = fs[:, :, 0] + np.einsum("ipr,qr->ipq", fs[:, :, 0], a)
        else:
            out[:, :, 0] = fs[:, :, 0] + np.einsum("ipr,qr->ipq", fs[:, :, tau], a)
            out[:, :, 1:] = fs[:, :, :tau]
        g = self.ops.g
        out[0, :, 0] += h * k * k * np.einsum("cpq,qr,csr->ps", g, b[tau, :, tau], g)
        return out.reshape(s.shape)

    def initial_moment(self, x0: Any = None) -> np.ndarray:
        """``S(0)`` for a constant history: i.i.d. standard normal states (``P_0 = I``)
        or a given (N, n) state."""
        p0 = self.initial_disagreement(x0)
        return np.kron(np.ones((self.tau + 1, self.tau + 1)), p0)

    def second_moment(self, k: float, steps: int, x0: Any = None) -> np.ndarray:
        """Exact ``E||delta(t)||^2`` for ``t = 0..steps``."""
        s = self.initial_moment(x0)
        out = [float(np.trace(s[: self.d, : self.d]))]
        for _ in range(int(steps)):
            s = self._apply(k, s)
            out.append(float(np.trace(s[: self.d, : self.d])))
        return np.asarray(out)

    def spectral_radius(self, k: float) -> float:
        """Spectral radius of the augmented moment map (stable iff ``< 1``)."""
        if self.dim > MAX_AUGMENTED_DIM:
            raise ValueError(
                f"augmented dimension (tau + 1)(N - 1) n = {self.dim} exceeds "
                f"MAX_AUGMENTED_DIM = {MAX_AUGMENTED_DIM}"
            )
        size = self.dim * self.dim

        def mv(v: np.ndarray) -> np.ndarray:
            return self._apply(k, v.reshape(self.dim, self.dim)).ravel()

        if size <= 128:
            return spectral_radius(np.column_stack([mv(e) for e in np.eye(size)]))
        return spectral_radius(spla.LinearOperator((size, size), matvec=mv, dtype=np.float64))

    def rate(self, k: float) -> float:
        """Exact m.s. decay rate per unit time ``-ln rho / h``."""
        return -math.log(self.spectral_radius(k)) / self.h

    def threshold(self, rtol: float = 1e-6) -> float:
        """First gain ``k_c`` at which m.s. stability is lost (doubling scan from the
        noise-free limit's 1/64, then bisection)."""
        top = noise_free_limit(self.network, self.tau, self.h)
        return stability_edge(lambda k: self.spectral_radius(k) < 1.0, 0.0, top / 64.0, rtol=rtol)

    def optimal_gain(self, k_c: float | None = None) -> tuple[float, float]:
        """Gain of the largest exact m.s. rate in ``(0, k_c)`` and that rate."""
        top = self.threshold(1e-4) if k_c is None else k_c
        import scipy.optimize as opt  # on first use: keeps `import consensus_env` light

        res = opt.minimize_scalar(
            lambda k: -self.rate(k),
            bounds=(1e-3 * top, top),
            method="bounded",
            options={"xatol": 1e-4 * top},
        )
        return float(res.x), float(-res.fun)


def noise_free_limit(network: Network, tau: int, h: float) -> float:
    """Levin-May gain limit ``2 cos(tau pi / (2 tau + 1)) / (h lambda_N)`` without noise."""
    tau = check_delay(tau)
    lam_max = float(network.spectrum().eigenvalues[-1])
    return 2.0 * math.cos(tau * math.pi / (2 * tau + 1)) / (h * lam_max)


def delay_tradeoff(
    network: Network, noise: NoiseModel | BoundNoise, taus: Any, *, h: float = 0.05
) -> list[dict[str, float]]:
    """Gain limit, noise-free limit, best gain and best rate for each delay ``tau``."""
    rows = []
    for tau in taus:
        dc = DelayedConsensus(network, noise, tau, h=h)
        kc = dc.threshold(1e-5)
        k_opt, r_opt = dc.optimal_gain(kc)
        rows.append(
            {
                "tau": int(tau),
                "delay_time": int(tau) * h,
                "k_threshold": kc,
                "k_noise_free": noise_free_limit(network, tau, h),
                "k_rate_optimal": k_opt,
                "rate": r_opt,
            }
        )
    return rows
