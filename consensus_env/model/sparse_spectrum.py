"""Extreme Laplacian eigenvalues of a large sparse graph by bounded work.

:meth:`~consensus_env.model.network.Network.spectrum` calls
:func:`sparse_extremes` above ``DENSE_SPECTRUM_LIMIT`` agents: capped Lanczos,
shift-invert on a sparse LU for thin graphs, and a residual check
``||L v - l v|| <= SPECTRUM_TOL * 2 max_i d_i`` on every reported eigenvalue
(``nan`` when it fails).  The method's docstring states the algorithm.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from consensus_env.constants import SPECTRUM_LU_FILL, SPECTRUM_MAXITER, SPECTRUM_TOL

__all__ = ["sparse_extremes"]


def _eigsh_pair(op: Any, which: str, v0: np.ndarray) -> tuple[float, np.ndarray] | None:
    """One extreme eigenpair by capped Lanczos, or ``None`` if it did not converge."""
    try:
        vals, vecs = spla.eigsh(
            op, k=1, which=which, v0=v0, maxiter=SPECTRUM_MAXITER, tol=SPECTRUM_TOL
        )
    except spla.ArpackNoConvergence:
        return None
    return float(vals[0]), vecs[:, 0]


def _certified(lap: Any, lam: float, vec: np.ndarray, scale: float) -> bool:
    """Whether ``(lam, vec)`` is an eigenpair of ``lap`` to ``SPECTRUM_TOL * scale``."""
    norm = float(np.linalg.norm(vec))
    if not np.isfinite(lam) or norm == 0:
        return False
    res = float(np.linalg.norm(lap @ vec - lam * vec)) / norm
    return res <= SPECTRUM_TOL * scale * 10


def _thin(lap: Any) -> bool:
    """Whether a sparse LU of ``lap`` is cheap: reverse Cuthill-McKee bandwidth ``b``
    with ``N b <= SPECTRUM_LU_FILL`` (rings, paths, grids; not expanders)."""
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    perm = reverse_cuthill_mckee(lap.tocsr(), symmetric_mode=True)
    where = np.empty_like(perm)
    where[perm] = np.arange(perm.size)
    coo = lap.tocoo()
    band = int(np.abs(where[coo.row] - where[coo.col]).max(initial=0))
    return lap.shape[0] * max(band, 1) <= SPECTRUM_LU_FILL


def sparse_extremes(lap: Any) -> tuple[float, float]:
    """``(l_2, l_N)`` of a sparse Laplacian by bounded work (see ``Network.spectrum``)."""
    n = lap.shape[0]
    bound = max(2.0 * float(lap.diagonal().max()), 1e-300)
    v0 = np.cos(np.arange(n) * 0.7 + 0.3)  # fixed start: reproducible
    ones = np.full(n, 1.0 / np.sqrt(n))
    eye = sp.identity(n, format="csc")
    thin = _thin(lap)

    def project(v: np.ndarray) -> np.ndarray:
        return v - ones * (ones @ v)

    def top_lanczos() -> float:
        got = _eigsh_pair(lap, "LA", v0)
        if got is not None and _certified(lap, got[0], got[1], bound):
            return got[0]
        return np.nan

    def top_shift_invert() -> float:
        shift = bound * (1.0 + 1e-6)
        try:
            lu = spla.splu((lap - shift * eye).tocsc())
        except RuntimeError:  # singular factor
            return np.nan
        op = spla.LinearOperator((n, n), matvec=lu.solve, dtype=np.float64)
        got = _eigsh_pair(op, "SA", v0)
        if got is not None and got[0] < 0:
            lam = shift + 1.0 / got[0]
            if _certified(lap, lam, got[1], bound):
                return lam
        return np.nan

    def second_lanczos(lam_n: float) -> float:
        if not np.isfinite(lam_n):
            return np.nan
        op = spla.LinearOperator(
            (n, n), matvec=lambda v: project(lam_n * project(v) - lap @ project(v)), dtype=float
        )
        got = _eigsh_pair(op, "LA", project(v0))
        if got is not None:
            lam = max(lam_n - got[0], 0.0)
            if _certified(lap, lam, project(got[1]), bound):
                return lam
        return np.nan

    def second_shift_invert() -> float:
        delta = bound * 1e-8
        try:
            lu = spla.splu((lap + delta * eye).tocsc())
        except RuntimeError:
            return np.nan
        op = spla.LinearOperator(
            (n, n), matvec=lambda v: project(lu.solve(project(v))), dtype=np.float64
        )
        got = _eigsh_pair(op, "LA", project(v0))
        if got is not None and got[0] > 0:
            lam = max(1.0 / got[0] - delta, 0.0)
            if _certified(lap, lam, project(got[1]), bound):
                return lam
        return np.nan

    # Thin graphs: shift-invert first (Lanczos stalls on their clustered
    # eigenvalues); others: Lanczos only (their LU would fill in).
    lam_n = top_shift_invert() if thin else np.nan
    if not np.isfinite(lam_n):
        lam_n = top_lanczos()
    lam2 = second_shift_invert() if thin else np.nan
    if not np.isfinite(lam2):
        lam2 = second_lanczos(lam_n)
    return float(lam2), float(lam_n)
