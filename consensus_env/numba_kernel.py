"""Compiled small-batch Euler-Maruyama interval (``ConsensusSDE(backend="numba")``).

For a handful of paths (one Gymnasium env, a small vector env) the numpy loop
is dominated by per-call overhead: a dozen array calls per substep on arrays
of a few hundred numbers.  This kernel runs the same substep, channel by
channel, in one compiled function per interval::

    r_e   = x_{j(e)} - x_{i(e)}
    m_e   = r_e h + s_b sigma_e sqrt(h) z_{c(e)} r_e          (scalar noise f_e = sigma_e r)
    x_i  += k_{b,i} sum_{e: i(e) = i} a_e m_e + v_i h

with the standard normals ``z`` drawn beforehand by
:meth:`~consensus_env.dynamics.ConsensusSDE.draw_normals` from the same numpy
generators, so the random streams are the numpy path's, draw for draw; the
states agree with it to rounding (the sums run in another order than BLAS's).
Scalar (homogeneous or per-channel) intensities under either coupling and
scalar gains (common, per path, per agent) are covered; matrix intensities,
intensity functions and gain matrices raise an error naming the numpy and
torch back ends, which cover them.

numba compiles on first use and caches the machine code next to this module
(``cache=True``), so later processes load it instead of compiling.  numba is
an optional dependency (``pip install consensus-env[numba]``); numba itself is
imported only when the back end is made.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["interval_kernel", "load"]

_KERNEL: Any = None


def load() -> Any:
    """The compiled kernel (imports numba on first call; clear error without it)."""
    global _KERNEL
    if _KERNEL is not None:
        return _KERNEL
    try:
        import numba
    except ImportError as exc:
        raise ImportError(
            "backend='numba' needs numba (pip install 'consensus-env[numba]' or "
            f"'numba>=0.59'); importing it failed: {exc}"
        ) from exc
    _KERNEL = numba.njit(cache=True, fastmath=False, nogil=True)(interval_kernel)
    return _KERNEL


def interval_kernel(
    x: np.ndarray,  # (B, N, n) state, updated in place
    normals: np.ndarray,  # (S, B, C)
    snd: np.ndarray,  # (E,) int64
    rcv: np.ndarray,  # (E,) int64
    weight: np.ndarray,  # (E,) a_e
    sigma: np.ndarray,  # (E,) sigma_e
    bidx: np.ndarray,  # (E,) Brownian motion of each channel
    gain: np.ndarray,  # (B, N) k_{b,i}
    scale: np.ndarray,  # (B,) noise scale s_b
    drive: np.ndarray,  # (B, N, n) v (zeros when none)
    h: float,
    meas: np.ndarray,  # (B, E, n) accumulator, zeroed by the caller
    measure: bool,
    blowup: float,
    diverged: np.ndarray,  # (B,) bool, output
) -> None:
    """One interval of ``S`` substeps for every path; see the module docstring."""
    n_sub, batch = normals.shape[0], normals.shape[1]
    n_agents, n = x.shape[1], x.shape[2]
    n_ch = snd.shape[0]
    sqrt_h = np.sqrt(h)
    v = np.empty((n_agents, n), dtype=x.dtype)
    start = np.empty((n_agents, n), dtype=x.dtype)
    r = np.empty(n, dtype=x.dtype)
    for b in range(batch):
        for i in range(n_agents):
            for a in range(n):
                start[i, a] = x[b, i, a]
        for s in range(n_sub):
            v[:, :] = 0.0
            for e in range(n_ch):
                j, i = snd[e], rcv[e]
                c = h + scale[b] * sigma[e] * sqrt_h * normals[s, b, bidx[e]]
                for a in range(n):
                    r[a] = (x[b, j, a] - x[b, i, a]) * c
                    v[i, a] += weight[e] * r[a]
                if measure:
                    for a in range(n):
                        meas[b, e, a] += r[a]
            for i in range(n_agents):
                k = gain[b, i]
                for a in range(n):
                    x[b, i, a] += k * v[i, a] + drive[b, i, a] * h
        peak = 0.0
        bad = False
        for i in range(n_agents):
            for a in range(n):
                val = x[b, i, a]
                if not np.isfinite(val):
                    bad = True
                elif abs(val) > peak:
                    peak = abs(val)
        if bad or peak > blowup:
            diverged[b] = True
            for i in range(n_agents):
                for a in range(n):
                    x[b, i, a] = start[i, a]
            if measure:
                meas[b, :, :] = 0.0
        else:
            diverged[b] = False
