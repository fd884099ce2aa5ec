"""Compiled small-batch Euler-Maruyama interval (``ConsensusSDE(backend="numba")``).

For a handful of paths (one Gymnasium env, a small vector env) the numpy loop
is dominated by per-call overhead: a dozen array calls per substep on arrays
of a few hundred numbers.  This kernel runs the same substep, channel by
channel, in one compiled function per interval::

    r_e   = x_{j(e)} - x_{i(e)}
    m_e   = r_e h + s_b sigma_e sqrt(h) z_{c(e)} r_e          (scalar noise f_e = sigma_e r)
    x_i  += k_{b,i} sum_{e: i(e) = i} a_e m_e + v_i h

with the standard normals ``z`` drawn beforehand by
:meth:`~consensus_env.sim.dynamics.ConsensusSDE.draw_normals` from the same numpy
generators, so the random streams are the numpy path's, draw for draw; the
states agree with it to rounding (the sums run in another order than BLAS's).
Scalar (homogeneous or per-channel) intensities under either coupling and
scalar gains (common, per path, per agent) are covered; matrix intensities,
intensity functions and gain matrices raise an error naming the numpy and
torch back ends, which cover them.

:func:`episode_kernel` is that interval for one episode followed by every sum
the episode's bookkeeping needs (disagreement, drift, measured disagreement,
the noise-to-signal sums), taken in numpy's own summation order
(:func:`pairwise_sum`), so that the fused single-env step
(:mod:`consensus_env.envs.single_step`) reproduces the numpy bookkeeping of
:class:`~consensus_env.envs.episode_batch.EpisodeBatch` bit for bit.

numba compiles on first use and caches the machine code next to this module
(``cache=True``), so later processes load it instead of compiling.  numba is
an optional dependency (``pip install consensus-env[numba]``); numba itself is
imported only when the back end is made.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "episode_kernel",
    "episode_statistics",
    "interval_kernel",
    "load",
    "load_episode",
    "pairwise_sum",
]

_KERNEL: Any = None
_EPISODE: Any = None


def _numba() -> Any:
    try:
        import numba
    except ImportError as exc:
        raise ImportError(
            "backend='numba' needs numba (pip install 'consensus-env[numba]' or "
            f"'numba>=0.59'); importing it failed: {exc}"
        ) from exc
    return numba


def load() -> Any:
    """The compiled kernel (imports numba on first call; clear error without it)."""
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = _numba().njit(cache=True, fastmath=False, nogil=True)(interval_kernel)
    return _KERNEL


def load_episode() -> Any:
    """The compiled :func:`episode_kernel` (and the kernels it calls)."""
    global _EPISODE, _interval, _pairwise, _pairwise_tree, _pairwise_block, _stats
    if _EPISODE is None:
        jit = _numba().njit(cache=True, fastmath=False, nogil=True)
        # The kernels call each other through these module globals, so they must
        # be the compiled dispatchers before the callers compile.
        _interval = load()
        _pairwise_block = jit(_pairwise_block)
        _pairwise_tree = jit(_pairwise_tree)
        _pairwise = jit(pairwise_sum)
        _stats = jit(episode_statistics)
        _EPISODE = jit(episode_kernel)
    return _EPISODE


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


def pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:
    """``a[lo:lo + n].sum()`` in numpy's order (``0.0 +`` its pairwise sum).

    numpy reduces a contiguous float64 run of length ``n`` with ``n < 8``:
    left to right from ``-0.0``; ``8 <= n <= 128``: eight interleaved
    accumulators combined as ``((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))``,
    then the tail left to right; longer runs: the two halves (the first a
    multiple of 8 long) summed recursively; the reduction adds the result to
    its identity ``0.0``.  Reproducing the order makes the compiled
    bookkeeping of :func:`episode_kernel` bit-identical to the numpy
    bookkeeping of :class:`~consensus_env.envs.episode_batch.EpisodeBatch`.
    """
    return 0.0 + _pairwise_tree(a, lo, n)


def _pairwise_block(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of a run of at most 128 (a leaf of the tree)."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


def _pairwise_tree(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's recursive halving (``sum(left) + sum(right)``, the left half a
    multiple of 8 long) as an explicit post-order walk: numba's on-disk cache
    does not take recursive functions."""
    if n <= 128:
        return _pairwise_block(a, lo, n)
    # Nodes (lo, n, stage); stage 1 adds the two values on top of the value stack.
    nodes = np.empty((192, 3), dtype=np.int64)
    vals = np.empty(96, dtype=np.float64)
    top, nv = 1, 0
    nodes[0, 0], nodes[0, 1], nodes[0, 2] = lo, n, 0
    while top > 0:
        top -= 1
        s_lo, s_n, stage = nodes[top, 0], nodes[top, 1], nodes[top, 2]
        if stage == 1:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
        elif s_n <= 128:
            vals[nv] = _pairwise_block(a, s_lo, s_n)
            nv += 1
        else:
            n2 = s_n // 2
            n2 -= n2 % 8
            nodes[top, 0], nodes[top, 1], nodes[top, 2] = s_lo, s_n, 1
            nodes[top + 1, 0], nodes[top + 1, 1], nodes[top + 1, 2] = s_lo + n2, s_n - n2, 0
            nodes[top + 2, 0], nodes[top + 2, 1], nodes[top + 2, 2] = s_lo, n2, 0
            top += 3
    return vals[0]


def episode_kernel(
    x: np.ndarray,  # (1, N, n) state, updated in place
    normals: np.ndarray,  # (S, 1, C)
    index: np.ndarray,  # (4, E) int64: senders, receivers, Brownian index, reverse channel
    channel: np.ndarray,  # (2, E): weights a_e, intensities sigma_e
    gain: np.ndarray,  # (1, N) k_i
    meas: np.ndarray,  # (1, E, n) output: interval-averaged measurements
    avg: np.ndarray,  # (n,) output: network average at the end
    avg0: np.ndarray,  # (n,) network average at reset
    par: np.ndarray,  # (4,): h, D, blow-up bound, noise scale s
    out: np.ndarray,  # (6,) output: ||delta||^2, drift^2, q, nsr numerator, denominator, diverged
) -> None:
    """One control interval of one episode and the statistics its bookkeeping needs.

    :func:`interval_kernel` for a batch of one (measurements on), then, in
    numpy's summation order (:func:`pairwise_sum`; ``mean`` over the agents
    left to right when ``n > 1``, as numpy reduces a non-contiguous axis):

    * ``avg = mean_i x_i``, ``||delta||^2 = sum_i ||x_i - avg||^2``,
      ``||avg - avg(0)||^2``;
    * ``q = mean_e ||m_e||^2`` (the measured disagreement);
    * ``sum_e ||m_ji + m_ij||^2`` and ``sum_e ||m_ji - m_ij||^2`` (the
      noise-to-signal ratio's numerator and denominator).

    :meth:`consensus_env.envs.episode_batch.EpisodeBatch.step` computes the same
    quantities with numpy calls; the single-env fast path
    (:mod:`consensus_env.envs.single`) gets them from here in one call.
    """
    n, n_ch = x.shape[2], index.shape[1]
    for e in range(n_ch):
        for a in range(n):
            meas[0, e, a] = 0.0
    diverged = np.zeros(1, dtype=np.bool_)
    _interval(
        x,
        normals,
        index[0],
        index[1],
        channel[0],
        channel[1],
        index[2],
        gain,
        par[3:4],
        np.zeros_like(x),
        par[0],
        meas,
        True,
        par[2],
        diverged,
    )
    _stats(x, index, meas, avg, avg0, par[1], out)
    out[5] = 1.0 if diverged[0] else 0.0


def episode_statistics(
    x: np.ndarray,  # (1, N, n) state at the end of the interval
    index: np.ndarray,  # (4, E) int64: senders, receivers, Brownian index, reverse channel
    meas: np.ndarray,  # (1, E, n) measurement sums, divided by dt here
    avg: np.ndarray,  # (n,) output: network average
    avg0: np.ndarray,  # (n,) network average at reset
    dt: float,
    out: np.ndarray,  # (6,) output: the first five statistics of episode_kernel
) -> None:
    """The bookkeeping sums of :func:`episode_kernel` after its interval, in numpy's
    summation order: ``meas /= dt``; ``avg``; ``||delta||^2``; the drift of the
    average; ``q``; the noise-to-signal numerator and denominator."""
    n_agents, n = x.shape[1], x.shape[2]
    n_ch = index.shape[1]
    for e in range(n_ch):
        for a in range(n):
            meas[0, e, a] /= dt
    work = np.empty(max(n_agents, n_ch) * n, dtype=x.dtype)
    flat_x = x.reshape(n_agents * n)
    for a in range(n):
        if n == 1:
            s = _pairwise(flat_x, 0, n_agents)
        else:
            s = 0.0
            for i in range(n_agents):
                s += x[0, i, a]
        avg[a] = s / n_agents
    for i in range(n_agents):
        for a in range(n):
            d = x[0, i, a] - avg[a]
            work[i * n + a] = d * d
    out[0] = _pairwise(work, 0, n_agents * n)
    for a in range(n):
        d = avg[a] - avg0[a]
        work[a] = d * d
    out[1] = _pairwise(work, 0, n)
    # q: per channel sum over components, then the mean over channels.
    sq = np.empty(n, dtype=x.dtype)
    for e in range(n_ch):
        for a in range(n):
            sq[a] = meas[0, e, a] * meas[0, e, a]
        work[e] = _pairwise(sq, 0, n)
    out[2] = _pairwise(work, 0, n_ch) / n_ch
    rev = index[3]
    for e in range(n_ch):
        for a in range(n):
            s = meas[0, e, a] + meas[0, rev[e], a]
            work[e * n + a] = s * s
    out[3] = _pairwise(work, 0, n_ch * n)
    for e in range(n_ch):
        for a in range(n):
            s = meas[0, e, a] - meas[0, rev[e], a]
            work[e * n + a] = s * s
    out[4] = _pairwise(work, 0, n_ch * n)


# The compiled callees of episode_kernel (set by load_episode; the Python
# functions until then, so that episode_kernel also runs uncompiled).
_interval: Any = interval_kernel
_pairwise: Any = pairwise_sum
_stats: Any = episode_statistics
