r"""A closed-loop mean-square certificate: one quadratic Lyapunov function for every switching.

Model
-----
Per-agent scalar gains ``K_i = k_i I_n`` and linear noise ``f_ji(x) = Sigma_ji x``
(:mod:`consensus_env.exact.dense`).  In the disagreement coordinates of the moment
engine, ``delta_bar = (phi (x) I_n)^T x`` (``||delta_bar|| = ||delta||``, ``d = (N-1) n``
components), the closed loop is the Ito SDE

.. math::

    d\bar\delta = A(k)\,\bar\delta\,dt + \sum_c G_c(k)\,\bar\delta\,dw_c,\qquad
    A(k) = \sum_i k_i A_i,\qquad G_c(k) = \sum_i k_i H_{c,i},

where ``A_i`` and ``H_{c,i}`` are the ``d x d`` blocks of the engine's operators
(:meth:`~consensus_env.exact.dense.MomentEngine.z_operators`) at the unit gain of
agent ``i`` (``A_dd`` and ``G_dd,c`` of the engine are linear in the ``k_i``:
``A = -blkdiag(K_i)(L (x) I_n)``, ``G_c = sum_{e in c} a_e e_i(e)(e_j(e) - e_i(e))^T (x)
K_i(e) Sigma_e``).  The two channels of a link share ``w_c`` under the symmetric
coupling, so ``G_c`` then mixes the gains of both end agents.

Certificate
-----------
Fix ``P`` symmetric positive definite and ``V = E[\bar\delta^T P \bar\delta]``.
Ito's formula gives, for any gain process ``k(t)`` adapted to the past (any
policy acting on past observations, switching at any times),

.. math::

    \frac{d}{dt} E[\bar\delta^T P \bar\delta]
        = E[\bar\delta^T \mathcal{L}^*_{k(t)}(P)\,\bar\delta],
    \qquad \mathcal{L}^*_k(P) = A(k)^T P + P A(k) + \sum_c G_c(k)^T P G_c(k)

(``L*_k`` is the adjoint of the generator of ``E[delta_bar delta_bar^T]``, i.e. the
transpose of :meth:`~consensus_env.exact.dense.MomentEngine.generator`; writing the
drift as ``-L_K = A`` it reads ``-L_K^T P - P L_K + sum_c G_c^T P G_c``).  So if
every gain the loop uses lies in

.. math::

    C_\alpha(P) = \{k : M_\alpha(k) = \mathcal{L}^*_k(P) + \alpha P \preceq 0\},

then ``dV/dt <= -alpha V`` along the closed loop, ``V(t) <= e^{-alpha t} V(0)`` and
``E||delta(t)||^2 <= cond(P) e^{-alpha t} E||delta(0)||^2``, whatever the switching.
Expanding,

.. math::

    M_\alpha(k) = \alpha P + \sum_i k_i S_i + \sum_{i,j} k_i k_j T_{ij},\qquad
    S_i = A_i^T P + P A_i,\qquad T_{ij} = \sum_c H_{c,i}^T P H_{c,j},

an affine function of ``k`` plus the quadratic form ``sum_c G_c(k)^T P G_c(k)``,
which is matrix-convex in ``k`` (``x^T M x`` is a convex function of ``k`` for every
``x``).  So ``C_alpha(P)`` is convex: an intersection of convex sublevel sets.

The simulator integrates by Euler-Maruyama at step ``h``
(:class:`~consensus_env.sim.dynamics.ConsensusSDE`):
``E[\bar\delta_{m+1}^T P \bar\delta_{m+1} | past] = \bar\delta_m^T [(I + hA)^T P (I + hA)
+ h sum_c G_c^T P G_c] \bar\delta_m``.
With ``step=h`` the certificate uses ``M_alpha^h(k) = M_alpha(k) + h A(k)^T P A(k)``
(``T_ij += h A_i^T P A_j``), still convex, and then ``E[V_{m+1}] <= (1 - h alpha) E[V_m]``
for the chain the envs run; since ``M^h >= M`` it certifies the SDE as well.

Choice of ``P``
---------------
:meth:`ClosedLoopCertificate.for_scenario` (:mod:`agents.certificate_design`) scores
a documented family of candidates against *anchor* gains (the paper's ``k*``, the
exact rate-optimal common gain, for per-agent gains the paper's rule at each agent's own
channels, and the caller's gains such as an exact per-agent optimum or a
policy's constant gains; each clipped to the action range and kept only if
frozen m.s. stable):

* ``P = I`` (``V = E||delta||^2``, the function behind Theorem 3.2; for
  homogeneous noise it certifies the whole of Corollary 4.1's interval as
  ``alpha -> 0``);
* for each anchor ``k_a`` the Lyapunov solution ``L*_{k_a}(P_a) + h A^T P_a A = -I``
  (the moment engine's generator, transposed, plus the Euler-Maruyama term;
  ``P_a`` is a Lyapunov function of the frozen chain at ``k_a``) and the mixture
  ``(P_a / tr P_a + I / d) / 2``;
* a common Lyapunov function of all anchors found by mirror descent
  (:func:`common_lyapunov`, a documented stand-in for the SDP).

The *certified rate* of ``P`` at ``k`` is
``r_P(k) = -lambda_max(P^{-1/2} L*_k(P) P^{-1/2})`` (``k in C_alpha`` iff
``r_P(k) >= alpha``).  The candidate that certifies the most anchors, and
then reaches furthest along them (:func:`~agents.certificate_design.design_certificate`,
Notes) wins; ``alpha = rate_fraction * min_a r_P(k_a)`` over the anchors it
certifies, so they lie in ``C_alpha``, and the centre of the projection is the certified
anchor of the largest exact frozen-gain rate (the best gains the set holds).

Projection
----------
A gain vector ``k`` (in the action box ``[lo, hi]^N``) outside ``C_alpha`` is moved
along the ray to the certified centre ``k_c``: ``k_c + t (k - k_c)`` with the
largest ``t in [0, 1]`` inside ``C_alpha`` (convexity makes the feasible ``t`` an
interval ``[0, t_max]``; the box is convex and holds ``k_c``, so the result is in
the box).  With ``-M(k_c) = R R^T`` (Cholesky, once), ``t`` is feasible iff
``I - t N_1 - t^2 N_2`` is positive definite,
``N_1 = R^{-1} D_1 R^{-T}``, ``N_2 = R^{-1} D_2 R^{-T}`` (``M(k_c + t u) = M(k_c) + t D_1
+ t^2 D_2``); a vectorised bisection on ``t`` with a batched Cholesky test
returns the feasible end of the final bracket.  A common gain is projected
onto the certified interval ``[k_lo, k_hi]`` of common gains (computed once
from the quadratic eigenvalue problem ``det M(s 1) = 0``), which is the same
ray projection in one dimension.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.certificate_design import common_lyapunov, design_certificate, local_k_star
from agents.certificate_form import (
    CertifiedInterval,
    NoCertifiedGain,
    QuadraticForm,
    positive_definite,
    unit_operators,
)
from consensus_env.exact.dense import MomentEngine
from consensus_env.scenario.spec import Scenario

__all__ = [
    "CertifiedInterval",
    "ClosedLoopCertificate",
    "NoCertifiedGain",
    "common_lyapunov",
    "local_k_star",
    "unit_operators",
]


class ClosedLoopCertificate:
    r"""The convex certified set ``C_alpha(P)`` of the module docstring and its projection.

    Parameters
    ----------
    engine : MomentEngine
        Exact moment engine of the scenario (dense regime, ``(N n)^2 <= 2500``).
    p : ndarray, shape (d, d)
        Symmetric positive definite ``P`` in the disagreement coordinates
        ``delta_bar`` (``d = (N-1) n``).
    rate : float
        ``alpha >= 0``, the certified decay rate of ``V = E[delta_bar^T P delta_bar]``.
    step : float
        ``h >= 0``: certify the Euler-Maruyama chain at step ``h`` (``0``: the SDE).
    gain_range : (float, float)
        The action box ``[lo, hi]`` of each agent's gain.
    centre : array_like, shape (N,)
        A certified gain vector in the box: the ray projection's target.

    Attributes
    ----------
    interval : CertifiedInterval
        The certified common gains ``{k : k 1 in C_alpha}`` (before the action range).

    Raises
    ------
    NoCertifiedGain
        If ``centre`` is not in ``C_alpha`` and the box (no certified gain is known).
    ValueError
        For a ``P`` that is not symmetric positive definite, a negative ``rate``
        or ``step``, or shapes that do not match the engine.
    """

    def __init__(
        self,
        engine: MomentEngine,
        p: np.ndarray,
        rate: float,
        *,
        step: float = 0.0,
        gain_range: tuple[float, float] = (0.0, np.inf),
        centre: Any,
    ) -> None:
        if not isinstance(engine, MomentEngine):
            raise TypeError(f"engine must be a MomentEngine, found {type(engine).__name__}")
        engine._require_dense("the closed-loop certificate")
        d, big_n = engine.d, engine.N
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (d, d) or not np.allclose(p, p.T, rtol=0, atol=1e-10 * np.abs(p).max()):
            raise ValueError(f"p must be a symmetric ({d}, {d}) matrix, found shape {p.shape}")
        if not positive_definite(p[None])[0]:
            raise ValueError("p must be positive definite, found a matrix that is not")
        for what, val in (("rate", rate), ("step", step)):
            if isinstance(val, bool) or not (isinstance(val, int | float) and val >= 0):
                raise ValueError(f"{what} must be a number >= 0, found {val!r}")
        lo, hi = (float(v) for v in gain_range)
        if not lo <= hi:
            raise ValueError(f"gain_range must be (lo, hi) with lo <= hi, found {gain_range!r}")
        self.engine = engine
        self.p = 0.5 * (p + p.T)
        self.rate = float(rate)
        self.step = float(step)
        self.gain_range = (lo, hi)
        self.num_agents = big_n
        a_unit, h_unit = unit_operators(engine)
        self._form = QuadraticForm(a_unit, h_unit, self.p, self.step)
        self._ap = self.rate * self.p
        c = np.asarray(centre, dtype=np.float64).reshape(-1)
        if c.shape != (big_n,):
            raise ValueError(f"centre must have shape ({big_n},), found {c.shape}")
        self.interval = self._form.extent(np.ones(big_n), self.rate)
        if not (np.all(c >= lo) and np.all(c <= hi) and self.contains(c[None])[0]):
            raise NoCertifiedGain(
                f"the centre {np.round(c, 6).tolist()} is not a certified gain in the action "
                f"range [{lo:g}, {hi:g}] (certified common-gain interval {self.interval}, rate "
                f"alpha = {self.rate:.4g})"
            )
        self.centre = c
        # Whitened ray operators (module docstring, "Projection"):
        # M(k_c + t u) = M(k_c) + t D_1(u) + t^2 D_2(u), D_1 linear and D_2 quadratic in u.
        f = self._form
        w = np.linalg.inv(np.linalg.cholesky(-self.matrices(c[None])[0]))  # R^{-1}
        lin = f.s.copy()
        pi, pj = f.pairs[:, 0], f.pairs[:, 1]
        np.add.at(lin, pi, c[pj, None, None] * f.t)
        np.add.at(lin, pj, c[pi, None, None] * f.t.transpose(0, 2, 1))
        lin = 0.5 * (lin + lin.transpose(0, 2, 1))
        self._n1 = np.einsum("pq,iqr,sr->ips", w, lin, w).reshape(big_n, -1)
        self._n2 = np.einsum("pq,iqr,sr->ips", w, f.t, w).reshape(len(f.pairs), -1)
        self._b = np.einsum("iqr,sr->iqs", f.c, w).reshape(big_n, -1)  # C_i R^{-T}
        self._bc = (c @ self._b).reshape(d, d)

    # ----------------------------------------------------------- operators
    def matrices(self, gains: np.ndarray) -> np.ndarray:
        """``M_alpha(k)`` for a batch of gain vectors ``(B, N)``, shape ``(B, d, d)``."""
        return self._form.lstar(np.asarray(gains, dtype=np.float64)) + self._ap

    def certified_rate(self, gains: np.ndarray) -> np.ndarray:
        """``r_P(k) = -lambda_max(P^{-1/2} L*_k(P) P^{-1/2})`` per row of ``gains``:
        ``k in C_alpha`` iff ``r_P(k) >= alpha``."""
        return self._form.rate(np.array(self._full(gains)))

    def contains(self, gains: np.ndarray) -> np.ndarray:
        """Whether each gain vector ``(B, N)`` (or common gain ``(B, 1)``) is in ``C_alpha``."""
        return positive_definite(-self.matrices(np.array(self._full(gains))))

    def _full(self, gains: Any) -> np.ndarray:
        k = np.asarray(gains, dtype=np.float64)
        if k.ndim != 2 or k.shape[1] not in (1, self.num_agents):
            raise ValueError(
                f"gains must have shape (B, {self.num_agents}) or (B, 1), found {k.shape}"
            )
        return np.broadcast_to(k, (k.shape[0], self.num_agents))

    def interval_in_range(self) -> CertifiedInterval:
        """The certified common-gain interval intersected with the action range."""
        lo, hi = self.gain_range
        return CertifiedInterval(max(lo, self.interval.low), min(hi, self.interval.high))

    # ---------------------------------------------------------- projection
    def project(self, gains: Any, *, iterations: int = 16) -> np.ndarray:
        """Project gains onto ``C_alpha`` (module docstring, "Projection").

        Parameters
        ----------
        gains : array_like, shape (B, N) or (B, 1)
            Gain vectors, or common gains; first clipped to the action box
            (as the env would).
        iterations : int
            Bisection steps on the ray parameter (accuracy ``2^-iterations`` of the ray).

        Returns
        -------
        ndarray
            Same shape; rows already in ``C_alpha`` are returned unchanged.
        """
        k = np.array(gains, dtype=np.float64)
        self._full(k)
        lo, hi = self.gain_range
        k = np.clip(k, lo, hi)
        if k.shape[1] == 1 and self.num_agents > 1:
            box = self.interval_in_range()
            return np.clip(k, box.low, box.high)
        inside = self.contains(k)
        if inside.all():
            return k
        rows = np.flatnonzero(~inside)
        u = k[rows] - self.centre
        t = self.max_step(u, iterations=iterations)
        k[rows] = self.centre + t[:, None] * u
        return k

    def max_step(self, directions: np.ndarray, *, iterations: int = 16) -> np.ndarray:
        """Largest ``t in [0, 1]`` with ``k_c + t u`` certified, for each row ``u`` of
        ``directions`` (B, N): vectorised bisection, the feasible end of the bracket."""
        u = np.asarray(directions, dtype=np.float64)
        b, d = u.shape[0], self.p.shape[0]
        f = self._form
        n1 = (u @ self._n1).reshape(b, d, d)
        n2 = ((u[:, f.pairs[:, 0]] * u[:, f.pairs[:, 1]]) @ self._n2).reshape(b, d, d)
        if f.h:
            bu = (u @ self._b).reshape(b, d, d)
            cross = self._bc.T @ bu
            n1 += f.h * (cross + cross.transpose(0, 2, 1))
            n2 += f.h * (bu.transpose(0, 2, 1) @ bu)
        n1 = 0.5 * (n1 + n1.transpose(0, 2, 1))
        n2 = 0.5 * (n2 + n2.transpose(0, 2, 1))
        diag = np.arange(d)
        lo_t = np.zeros(b)
        hi_t = np.ones(b)
        x = np.empty_like(n1)
        for _ in range(iterations):
            mid = 0.5 * (lo_t + hi_t)
            m3 = mid[:, None, None]
            np.multiply(n2, m3, out=x)  # x = -mid (n1 + mid n2) + I
            x += n1
            x *= -m3
            x[:, diag, diag] += 1.0
            ok = positive_definite(x)
            lo_t = np.where(ok, mid, lo_t)
            hi_t = np.where(ok, hi_t, mid)
        return lo_t

    # -------------------------------------------------------- construction
    @classmethod
    def for_scenario(cls, scenario: Scenario, **options: Any) -> ClosedLoopCertificate:
        """Build the certificate of a scenario (module docstring, "Choice of P").

        Parameters
        ----------
        scenario : Scenario
            Fixed graph, linear noise, no open-problem model.
        **options
            ``anchors``, ``per_agent``, ``rate_fraction``, ``step`` and ``engine``
            of :func:`~agents.certificate_design.design_certificate`, which
            chooses ``P``, ``alpha`` and the centre.

        Raises
        ------
        NoCertifiedGain
            If no anchor in the action range is m.s. stable, or no candidate
            ``P`` certifies them.
        """
        c = design_certificate(scenario, **options)
        return cls(c.engine, c.p, c.rate, step=c.step, gain_range=c.gain_range, centre=c.centre)
