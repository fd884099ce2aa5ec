"""SciPy's randomised sparse solvers, made reproducible and free of side effects.

Two solvers of :mod:`scipy.sparse.linalg` the exact moments use draw random
numbers that no argument of theirs seeds (SciPy 1.17):

* ``expm_multiply(A, B)`` (Al-Mohy and Higham, *Computing the action of the
  matrix exponential*, SIAM J. Sci. Comput. 33 (2011)) picks its Taylor degree
  ``m*`` and scaling ``s`` from 1-norm estimates ``||A||_1`` (of a
  ``LinearOperator``) and ``d_p = ||A^p||_1^(1/p)`` (Higham and Tisseur's block
  estimator ``onenormest``, Alg. 2.4 of SIAM J. Matrix Anal. Appl. 21 (2000)),
  whose random +-1 starting columns come from numpy's *global* generator.  So an
  unseeded call may pick another ``(m*, s)``, hence other last bits, from one run
  to the next, and it advances the caller's ``np.random`` stream.
  :func:`expm_multiply` runs it with the global generator seeded by
  :data:`NORM_ESTIMATE_SEED` and restores the caller's state afterwards.
* ARPACK (``eigs`` / ``eigsh``) starts its Arnoldi / Lanczos iteration from a
  vector drawn from fresh OS entropy unless it is given ``v0``;
  :func:`arpack_start` is the one fixed start of every ARPACK call of the exact
  moments and the open-problem models.

With these, the same call gives the same result, bit for bit, in every process.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla

#: Seed of numpy's global generator while ``expm_multiply`` estimates 1-norms.
NORM_ESTIMATE_SEED = 0
#: Seed of ARPACK's starting vector (:func:`arpack_start`).
ARPACK_SEED = 0

__all__ = [
    "ARPACK_SEED",
    "NORM_ESTIMATE_SEED",
    "arpack_start",
    "expm_multiply",
    "seeded_global_rng",
]

# One seeded section at a time: two threads of this package never interleave
# their saves and restores of the global state.
_GLOBAL_RNG_LOCK = threading.Lock()


@contextmanager
def seeded_global_rng(seed: int) -> Iterator[None]:
    """numpy's global generator seeded by ``seed`` inside the block, the caller's state after it.

    For library code that draws from ``np.random`` and takes no generator.  Another
    thread drawing from the global generator while the block runs would see the
    seeded stream (and change what the block draws): numpy has no per-thread
    global state.
    """
    with _GLOBAL_RNG_LOCK:
        state = np.random.get_state()  # noqa: NPY002 -- SciPy draws from it
        np.random.seed(seed)  # noqa: NPY002
        try:
            yield
        finally:
            np.random.set_state(state)  # noqa: NPY002


def expm_multiply(a: Any, b: np.ndarray, *, trace: float | None = None) -> np.ndarray:
    """``exp(A) B`` by ``scipy.sparse.linalg.expm_multiply``, reproducible (module docstring).

    Parameters
    ----------
    a : ndarray, sparse matrix or LinearOperator
        Square ``A``.
    b : ndarray
        ``B`` (a vector or a matrix with ``A.shape[0]`` rows).
    trace : float, optional
        ``tr A``, needed for a ``LinearOperator`` (SciPy would otherwise estimate
        it with an unseeded generator).

    Returns
    -------
    ndarray
        ``exp(A) B``: the same bits in every call and every process; numpy's
        global generator is left as it was.

    Raises
    ------
    ValueError
        For a ``LinearOperator`` without ``trace``.
    """
    if trace is None and isinstance(a, spla.LinearOperator):
        raise ValueError(
            "trace: expected tr A (a float) for a LinearOperator A, found None "
            "(SciPy would estimate it from unseeded random draws)"
        )
    with seeded_global_rng(NORM_ESTIMATE_SEED):
        return spla.expm_multiply(a, b, traceA=trace)


def arpack_start(size: int) -> np.ndarray:
    """The fixed starting vector ``v0`` of ARPACK: ``size`` draws of ``U(-1, 1)``
    from ``default_rng(ARPACK_SEED)`` (a generic start, as SciPy's own, but the same
    in every call)."""
    return np.random.default_rng(ARPACK_SEED).uniform(-1.0, 1.0, int(size))
