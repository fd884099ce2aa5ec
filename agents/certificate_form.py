"""The quadratic form of the closed-loop certificate and its positive-definiteness test.

In the disagreement coordinates of the moment engine (:mod:`agents.certificate`,
"Model"), ``L*_k(P) + h A(k)^T P A(k)`` is a quadratic function of the per-agent
gains ``k``: ``sum_i k_i S_i + sum_ij k_i k_j T_ij + h C(k)^T C(k)``
(:class:`QuadraticForm`), built from the unit-gain operators ``A_i``, ``H_{c,i}``
(:func:`unit_operators`).  :func:`positive_definite` is the batched Cholesky test
every certificate decision uses.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla

from consensus_env.exact.dense import MomentEngine

__all__ = [
    "CertifiedInterval",
    "NoCertifiedGain",
    "QuadraticForm",
    "positive_definite",
    "unit_operators",
]


class NoCertifiedGain(ValueError):
    """The scenario's action range contains no certified gain."""


@dataclass(frozen=True)
class CertifiedInterval:
    """Common gains ``k 1`` inside ``C_alpha(P)``: ``[low, high]`` (empty if ``low > high``)."""

    low: float
    high: float

    def __str__(self) -> str:
        if self.low > self.high:
            return "empty"
        return f"[{self.low:.6g}, {self.high:.6g}]"


def positive_definite(m: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Batched Cholesky test: whether each ``m[b] - tol I`` is positive definite.

    NumPy's batched Cholesky kernel (the gufunc behind ``np.linalg.cholesky``)
    returns NaN factors for the matrices that are not positive definite when
    its floating-point error is ignored, so one call tests the whole stack;
    where that kernel is unavailable, a column-by-column Cholesky vectorised
    over the batch records a non-positive pivot instead of raising.
    """
    d = m.shape[-1]
    a = np.ascontiguousarray(m - tol * np.eye(d) if tol else m, dtype=np.float64)
    if _CHOLESKY is not None:
        with np.errstate(invalid="ignore"):
            low = _CHOLESKY(a, signature="d->d")
        return np.isfinite(low[:, -1, -1])
    b = a.shape[0]
    low = np.zeros_like(a)
    ok = np.ones(b, dtype=bool)
    for j in range(d):
        piv = a[:, j, j] - np.einsum("bk,bk->b", low[:, j, :j], low[:, j, :j])
        ok &= piv > 0
        root = np.sqrt(np.where(piv > 0, piv, 1.0))
        low[:, j, j] = root
        if j + 1 < d:
            col = a[:, j + 1 :, j] - np.einsum("bik,bk->bi", low[:, j + 1 :, :j], low[:, j, :j])
            low[:, j + 1 :, j] = col / root[:, None]
    return ok


try:  # the batched kernel of np.linalg.cholesky (NaN factors where not definite)
    from numpy.linalg import _umath_linalg

    _CHOLESKY: Any = _umath_linalg.cholesky_lo
except (ImportError, AttributeError):  # pragma: no cover - other NumPy builds
    _CHOLESKY = None


class QuadraticForm:
    """``L*_k(P) (+ h A(k)^T P A(k))`` as ``sum_i k_i S_i + sum_ij k_i k_j T_ij + h C(k)^T C(k)``.

    ``S_i = A_i^T P + P A_i``; ``T_ij = sum_c H_{c,i}^T P H_{c,j}`` kept only for the
    pairs ``(i, j)`` that share a Brownian motion (``i = j`` under independent
    channels, also the two ends of a link under the symmetric coupling);
    ``C(k) = sum_i k_i C_i`` with ``C_i = R_P^T A_i`` (``P = R_P R_P^T``), so that
    ``C(k)^T C(k) = A(k)^T P A(k)`` costs two small matrix products per row.
    """

    def __init__(self, a: np.ndarray, hh: np.ndarray, p: np.ndarray, h: float) -> None:
        big_n, d = a.shape[0], a.shape[1]
        s = np.einsum("iqp,qr->ipr", a, p)
        self.s = s + s.transpose(0, 2, 1)
        t = np.einsum("icqp,qr,jcrs->ijps", hh, p, hh, optimize=True)
        mask = np.abs(t).reshape(big_n, big_n, -1).max(axis=2) > 0
        self.pairs = np.argwhere(mask)
        self.t = np.ascontiguousarray(t[self.pairs[:, 0], self.pairs[:, 1]])
        self.h = float(h)
        self.c = np.einsum("qp,iqr->ipr", np.linalg.cholesky(p), a)  # R_P^T A_i
        self.p, self.n, self.d = p, big_n, d

    def lstar(self, k: np.ndarray) -> np.ndarray:
        """The form for a batch ``k`` (B, N), shape (B, d, d), symmetrised."""
        b, d = k.shape[0], self.d
        m = k @ self.s.reshape(self.n, -1)
        m += (k[:, self.pairs[:, 0]] * k[:, self.pairs[:, 1]]) @ self.t.reshape(
            len(self.pairs), -1
        )
        m = m.reshape(b, d, d)
        if self.h:
            ck = (k @ self.c.reshape(self.n, -1)).reshape(b, d, d)
            m += self.h * (ck.transpose(0, 2, 1) @ ck)
        return 0.5 * (m + m.transpose(0, 2, 1))

    def rate(self, k: np.ndarray) -> np.ndarray:
        """``r_P(k) = -lambda_max(L*_k(P), P)`` (generalised eigenvalue) per row of ``k``."""
        return -np.array([sla.eigh(mi, self.p, eigvals_only=True)[-1] for mi in self.lstar(k)])

    def extent(self, u: np.ndarray, alpha: float) -> CertifiedInterval:
        r"""``{s >= 0 : alpha P + L*_{s u}(P) <= 0}`` from ``det(alpha P + s S_u + s^2 T_u) = 0``.

        ``S_u = sum u_i S_i``, ``T_u = sum u_i u_j T_ij + h C(u)^T C(u)``, linearised
        as the generalised eigenproblem ``[[0, I], [-alpha P, -S_u]] v = s [[I, 0],
        [0, T_u]] v``; the certified set lies between two consecutive real roots
        (checked at their midpoint), shrunk inside by a relative ``1e-9``.
        """
        d = self.d
        u = np.asarray(u, dtype=np.float64).reshape(1, -1)
        s1 = (u @ self.s.reshape(self.n, -1)).reshape(d, d)
        t1 = self.lstar(u)[0] - s1
        s1 = 0.5 * (s1 + s1.T)
        m0 = alpha * self.p
        z, eye = np.zeros((d, d)), np.eye(d)
        ev = sla.eigvals(np.block([[z, eye], [-m0, -s1]]), np.block([[eye, z], [z, t1]]))
        ok = np.isfinite(ev) & (np.abs(ev.imag) <= 1e-8 * np.maximum(1.0, np.abs(ev)))
        real = np.sort(ev.real[ok])
        real = real[real > 0]
        if real.size:  # merge repeated roots (symmetric graphs repeat eigenvalues)
            real = real[np.concatenate([[True], np.diff(real) > 1e-9 * real[1:]])]
        roots = np.concatenate([[0.0], real, [np.inf]])
        for a, b in itertools.pairwise(roots):
            mid = 0.5 * (a + b) if np.isfinite(b) else 2.0 * a + 1.0
            if positive_definite(-(m0 + mid * s1 + mid**2 * t1)[None])[0]:
                return CertifiedInterval(a * (1 + 1e-9), b * (1 - 1e-9))
        return CertifiedInterval(np.inf, -np.inf)


def unit_operators(engine: MomentEngine) -> tuple[np.ndarray, np.ndarray]:
    """``A_i`` (N, d, d) and ``H_{c,i}`` (N, C, d, d): the engine's disagreement blocks
    ``A_dd``, ``G_dd,c`` at the unit gain of agent ``i`` (``K_i = I_n``, others 0).

    Both blocks are linear in the gains, so ``A_dd(k) = sum_i k_i A_i`` and
    ``G_dd,c(k) = sum_i k_i H_{c,i}``.
    """
    big_n, d = engine.N, engine.d
    a_list, h_list = [], []
    for i in range(big_n):
        k = np.zeros(big_n)
        k[i] = 1.0
        a, g = engine.z_operators(engine.gains(k))
        a_list.append(a[:d, :d])
        h_list.append(g[:, :d, :d])
    return np.array(a_list), np.array(h_list)
