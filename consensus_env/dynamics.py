"""The one batched Euler-Maruyama integrator of the closed-loop SDE.

Closed loop of section II (protocol (3) applied to (1)-(2))::

    dx_i = K_i sum_j a_ij (x_j - x_i) dt + K_i sum_j a_ij f_ji(x_j - x_i) dw_ji,

i.e. ``dx = -(L (x) K) x dt + sum_ij a_ij [e_i (x) K f_ji(x_j - x_i)] dw_ji``
for a common gain ``K_i = K``.  One Euler-Maruyama substep of length ``h``
with increments ``dW_c ~ N(0, h)`` (one per Brownian motion ``c``; channel
``e`` uses ``c = brownian_index[e]``) is::

    r_e   = x_{j(e)} - x_{i(e)}                                (gather)
    m_e   = r_e h + f_e(r_e) dW_{c(e)}                         (measurement increment)
    x_i  += K_i sum_{e: i(e) = i} a_e m_e                      (scatter)

``m_e`` is the increment of ``int (y_ji - x_i) dt`` over the substep, so the
interval-averaged noisy relative measurement that agent ``i`` can observe over
a control interval of length ``D`` is ``(1/D) sum m_e``, built from
the very increments that drive the state.  This is the only integrator of the
project; environments, Monte Carlo and verification all call it.

Layout and randomness
---------------------
States are ``(batch, N, n)`` at the interface.  Internally an interval runs on
one of two layouts: up to ``DENSE_AGENTS`` (32) agents -- every preset -- a
batch-major copy whose gather and scatter are dense matrix products (BLAS);
above it an agent-major copy ``(N, n, batch)`` whose gather is a row copy and
whose scatter is one sparse-times-dense product.  Nothing of size
``batch x N x E`` is ever built.  Standard normals for an interval are drawn up front with
:meth:`ConsensusSDE.draw_normals` from one or several
:class:`numpy.random.Generator`: each generator owns a contiguous block of
rows and draws ``(substeps, rows, C)`` in one call, which is the same stream as
drawing ``(rows, C)`` substep by substep.  Hence a path's increments depend only
on its generator, not on how intervals or batches are split, and the number of
draws never depends on the gain (common random numbers).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from consensus_env.gains import parse_gain
from consensus_env.network import Network
from consensus_env.noise import BoundNoise, NoiseModel

__all__ = [
    "MAX_SIMULATION_STEPS",
    "ConsensusSDE",
    "IntervalResult",
    "SimulationResult",
    "disagreement",
    "network_average",
    "simulate",
]

GainLike = float | np.ndarray

#: Default bound on Euler-Maruyama steps per path in :func:`simulate`.
MAX_SIMULATION_STEPS = 10**7


@dataclass(frozen=True)
class IntervalResult:
    """Result of one control interval.

    Attributes
    ----------
    state : ndarray, shape (batch, N, n)
        State at the end of the interval.  A diverged path keeps its state
        from the start of the interval (finite), and is flagged.
    measurements : ndarray, shape (batch, E, n) or None
        ``(1/D) int (y_ji - x_i) dt`` of each channel ``e = (i, j)`` over the
        interval (network channel order), when requested; zero for a diverged
        path.
    diverged : ndarray of bool, shape (batch,)
        Paths that became non-finite or exceeded the blow-up threshold.
    """

    state: np.ndarray
    measurements: np.ndarray | None
    diverged: np.ndarray


def disagreement(x: np.ndarray) -> np.ndarray:
    """``delta = [(I_N - J_N) (x) I_n] x``: states minus their network average."""
    return x - x.mean(axis=-2, keepdims=True)


def network_average(x: np.ndarray) -> np.ndarray:
    """Network average ``(1/N) sum_i x_i``, shape (..., n)."""
    return x.mean(axis=-2)


class ConsensusSDE:
    """Batched Euler-Maruyama integrator of the noisy consensus network.

    Parameters
    ----------
    network : Network
        Communication graph.
    noise : NoiseModel or BoundNoise
        Intensity model and Brownian coupling.
    state_dim : int
        ``n``, the dimension of each agent's state.
    dtype : {numpy.float64, numpy.float32}
        Working precision (float64 by default).
    blowup : float, optional
        A path whose ``max |x|`` exceeds this is flagged as diverged
        (default ``finfo(dtype).max ** 0.25``, so that squared norms of
        flagged states still fit in the dtype).
    """

    def __init__(
        self,
        network: Network,
        noise: NoiseModel | BoundNoise,
        state_dim: int = 1,
        *,
        dtype: Any = np.float64,
        blowup: float | None = None,
    ) -> None:
        if not isinstance(network, Network):
            raise TypeError(f"network must be a Network, found {type(network).__name__}")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"dtype must be float64 or float32, found {self.dtype}")
        if isinstance(noise, NoiseModel):
            noise = noise.bind(network, state_dim)
        elif not isinstance(noise, BoundNoise):
            raise TypeError(
                f"noise must be a NoiseModel or BoundNoise, found {type(noise).__name__}"
            )
        if noise.num_channels != network.num_channels or noise.state_dim != state_dim:
            raise ValueError(
                f"noise is bound for E={noise.num_channels}, n={noise.state_dim}; the "
                f"network has E={network.num_channels} and state_dim={state_dim}"
            )
        self.network = network
        self.noise = noise
        self.state_dim = int(state_dim)
        self.blowup = (
            float(blowup) if blowup is not None else float(np.finfo(self.dtype).max ** 0.25)
        )
        if not self.blowup > 0:
            raise ValueError(f"blowup must be > 0, found {blowup}")
        self._buffer: np.ndarray | None = None  # normals chunk of step(), reused
        self._layout: _Layout = (
            _DenseLayout(network, noise, self.dtype)
            if network.num_agents <= DENSE_AGENTS
            else _SparseLayout(network, noise, self.dtype)
        )

    # ---------------------------------------------------------------- noise
    @property
    def num_brownian(self) -> int:
        """Brownian motions ``C`` drawn per substep and path."""
        return self.noise.num_brownian

    def draw_normals(
        self,
        rngs: np.random.Generator | Sequence[np.random.Generator],
        batch: int,
        substeps: int,
        *,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Standard normals for one interval, shape (substeps, batch, C).

        Parameters
        ----------
        rngs : Generator or sequence of Generators
            One generator for the whole batch, or ``G`` generators that own
            ``batch / G`` consecutive rows each (``G`` must divide ``batch``).
        batch, substeps : int
            Paths and Euler-Maruyama substeps of the interval.
        out : ndarray, optional
            A C-contiguous buffer of that shape and the integrator's dtype to
            fill (saves allocating, and page-faulting, a fresh array per interval).
        """
        c = self.num_brownian
        if isinstance(rngs, np.random.Generator):
            rngs = (rngs,)
        groups = len(rngs)
        if groups == 0 or batch % groups:
            raise ValueError(f"{groups} generators cannot split a batch of {batch} rows evenly")
        rows = batch // groups
        shape = (substeps, batch, c)
        if out is None:
            out = np.empty(shape, dtype=self.dtype)
        elif out.shape != shape or out.dtype != self.dtype or not out.flags.c_contiguous:
            raise ValueError(
                f"out must be a C-contiguous {self.dtype} array of shape {shape}, found "
                f"{out.dtype} {out.shape}"
            )
        if groups == 1:
            rngs[0].standard_normal(out=out, dtype=self.dtype)
            return out
        buf = np.empty((substeps, rows, c), dtype=self.dtype)
        for g, rng in enumerate(rngs):
            rng.standard_normal(out=buf, dtype=self.dtype)
            out[:, g * rows : (g + 1) * rows, :] = buf
        return out

    # ----------------------------------------------------------------- gain
    def _gain(
        self, gain: GainLike | None, gain_matrix: np.ndarray | None, batch: int
    ) -> tuple[str, np.ndarray]:
        """Normalise a gain (checked by :func:`~consensus_env.gains.parse_gain`) to
        internal agent-major broadcasting form."""
        form, g = parse_gain(
            gain,
            gain_matrix,
            num_agents=self.network.num_agents,
            state_dim=self.state_dim,
            batch=batch,
        )
        if form == "path_agent":
            return "scalar", np.ascontiguousarray(g.T[:, None, :], dtype=self.dtype)
        if form in ("scalar", "path"):
            return "scalar", g.astype(self.dtype)  # (batch,) broadcasts over (N, n, B)
        if form == "path_agent_matrix":
            return "agent_matrix", g.astype(self.dtype)
        return form, g.astype(self.dtype)  # "matrix" or "path_matrix"

    # ------------------------------------------------------------ integrate
    def integrate(
        self,
        x: np.ndarray,
        dt: float,
        normals: np.ndarray,
        *,
        gain: GainLike | None = None,
        gain_matrix: np.ndarray | None = None,
        noise_scale: np.ndarray | None = None,
        drive: np.ndarray | None = None,
        measure: bool = False,
    ) -> IntervalResult:
        """Advance one control interval of length ``dt`` with given normals.

        Parameters
        ----------
        x : ndarray, shape (batch, N, n)
            State at the start of the interval (not modified).
        dt : float
            Interval length ``D``; the substep is ``h = D / substeps``.
        normals : ndarray, shape (substeps, batch, C)
            Standard normals from :meth:`draw_normals`.
        gain : float or ndarray, optional
            ``K = k I_n`` with ``k`` a scalar, per path ``(batch,)`` or per
            agent ``(batch, N)`` (``K_i = k_i I_n``).
        gain_matrix : ndarray, optional
            ``K`` as ``(n, n)``, per path ``(batch, n, n)`` or per agent
            ``(batch, N, n, n)``.
        noise_scale : ndarray, shape (batch,), optional
            Per-path factor ``s_b >= 0`` on every intensity, ``f -> s_b f``
            (a noise level redrawn per episode).
        drive : ndarray, shape (batch, N, n), optional
            Exogenous input ``v_i`` held over the interval, ``dx_i += v_i dt``
            (agents that set their control input directly; use ``gain=0``).
        measure : bool
            Also return the interval-averaged measurements of every channel.

        Returns
        -------
        IntervalResult
        """
        x = np.asarray(x)
        net, n = self.network, self.state_dim
        if x.ndim != 3 or x.shape[1:] != (net.num_agents, n):
            raise ValueError(
                f"state must have shape (batch, N, n) = (batch, {net.num_agents}, {n}), "
                f"found {x.shape}"
            )
        batch = x.shape[0]
        if isinstance(normals, _NormalStream):
            substeps, chunks = normals.substeps, iter(normals)
        else:
            normals = np.asarray(normals)
            if normals.ndim != 3 or normals.shape[1:] != (batch, self.num_brownian):
                raise ValueError(
                    f"normals must have shape (substeps, batch, C) = (S, {batch}, "
                    f"{self.num_brownian}), found {normals.shape}"
                )
            substeps, chunks = normals.shape[0], iter((normals,))
        if not dt > 0:
            raise ValueError(f"dt must be > 0, found {dt}")
        kind, k = self._gain(gain, gain_matrix, batch)
        if noise_scale is not None:
            noise_scale = np.asarray(noise_scale, dtype=self.dtype)
            if noise_scale.shape != (batch,) or not np.all(np.isfinite(noise_scale)):
                raise ValueError(
                    f"noise_scale must be finite with shape (batch,) = ({batch},), found "
                    f"{noise_scale.shape}"
                )
        if drive is not None:
            drive = np.asarray(drive, dtype=np.float64)
            if drive.shape != x.shape or not np.all(np.isfinite(drive)):
                raise ValueError(
                    f"drive must be finite with the state's shape {x.shape}, found {drive.shape}"
                )
        h = float(dt) / substeps
        sqrt_h = np.sqrt(h)
        dtype = self.dtype

        lay = self._layout
        state = lay.to_internal(x)
        start = state.copy()
        acc = np.zeros(lay.channel_shape(batch, n), dtype=dtype) if measure else None
        rel = np.empty(lay.channel_shape(batch, n), dtype=dtype)
        coef = np.empty(lay.coef_shape(batch), dtype=dtype)
        v = np.empty_like(state)
        k_int = lay.gain(kind, k)
        if noise_scale is not None and np.all(noise_scale == 1):
            noise_scale = None
        scale = None if noise_scale is None else lay.path_vector(noise_scale)
        push = None if drive is None else lay.to_internal(drive) * h
        noise_kind = self.noise.kind
        # A common scalar gain is folded into the operators (one pass less).
        folded = kind == "scalar" and np.ndim(k) == 0
        kf = float(k) if folded else 1.0
        # Without measurements, scalar noise uses the split form of the same step,
        #   sum_e a_e r_e (h + sigma_e dW_e) = -h (L x)_i + sum_e a_e sigma_e r_e dW_e,
        # with h, sigma_e sqrt(h) and a common k folded into two fixed operators.
        split = noise_kind == "scalar" and acc is None and scale is None
        if split:
            noise_op = lay.scatter_operator(kf * sqrt_h, self.noise.sigma)
            flow_op = lay.flow_operator(kf * h)
            flow = np.empty_like(state)
        else:
            scat = lay.scatter_operator(kf)
        # sigma_e sqrt(h): a scalar for homogeneous noise, else laid out like coef
        # (broadcasting a short per-channel vector inside the loop is slow).
        sig = lay.channel_scale(sqrt_h, batch) if noise_kind == "scalar" else None
        # Overflow is possible only on paths that blow up; they are flagged below.
        with np.errstate(over="ignore", invalid="ignore"):
            for chunk in chunks:
                for slab in chunk:
                    z = lay.channel_normals(slab)  # dW_c(e) / sqrt(h), coef layout
                    lay.gather(state, rel)  # r_e = x_j - x_i
                    if split:
                        rel *= lay.expand(z)
                        lay.scatter(rel, v, noise_op)  # sum_e a_e sigma_e sqrt(h) r_e z_e (k)
                        lay.scatter(state, flow, flow_op)  # -h L x (k)
                        v += flow
                    else:
                        if noise_kind == "scalar":
                            # m_e = r_e (h + sigma_e dW_e)
                            np.multiply(z, sig, out=coef)
                            if scale is not None:
                                coef *= scale
                            coef += h
                            rel *= lay.expand(coef)
                            incr = rel
                        else:
                            f = lay.intensity(rel, self.noise)
                            np.multiply(z, sqrt_h, out=coef)
                            if scale is not None:
                                coef *= scale
                            f *= lay.expand(coef)
                            incr = rel
                            incr *= h
                            incr += f
                        if acc is not None:
                            acc += incr
                        lay.scatter(incr, v, scat)  # sum_e a_e m_e into receivers (k)
                    state += v if folded else lay.apply_gain(kind, k_int, v)
                    if push is not None:
                        state += push
            peak = lay.peak(state)
        diverged = ~(peak <= self.blowup)  # NaN compares False -> diverged
        if diverged.any():
            lay.restore(state, start, diverged)
            if acc is not None:
                lay.zero_paths(acc, diverged)
        measurements = None
        if acc is not None:
            acc /= dt
            measurements = lay.from_internal(acc)
        return IntervalResult(
            state=lay.from_internal(state), measurements=measurements, diverged=diverged
        )

    def step(
        self,
        x: np.ndarray,
        dt: float,
        substeps: int,
        rngs: np.random.Generator | Sequence[np.random.Generator],
        *,
        gain: GainLike | None = None,
        gain_matrix: np.ndarray | None = None,
        noise_scale: np.ndarray | None = None,
        drive: np.ndarray | None = None,
        measure: bool = False,
    ) -> IntervalResult:
        """Draw the interval's normals from ``rngs`` and :meth:`integrate`.

        Normals are drawn a few substeps at a time into a small reused buffer
        and consumed while they are still in cache; the streams are the same as
        one :meth:`draw_normals` call for the whole interval.
        """
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer):
            raise TypeError(f"substeps must be an integer, found {substeps!r}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, found {substeps}")
        normals = _NormalStream(self, rngs, np.shape(x)[0], int(substeps))
        return self.integrate(
            x,
            dt,
            normals,
            gain=gain,
            gain_matrix=gain_matrix,
            noise_scale=noise_scale,
            drive=drive,
            measure=measure,
        )


#: Normals drawn per chunk by :meth:`ConsensusSDE.step` (about 1 MB of float64).
CHUNK_NORMALS = 1 << 17


class _NormalStream:
    """The normals of one interval, drawn in cache-sized chunks of substeps.

    Each generator draws its rows substep-major, so the concatenated chunks
    equal one :meth:`ConsensusSDE.draw_normals` call for the whole interval.
    """

    def __init__(
        self,
        sde: ConsensusSDE,
        rngs: np.random.Generator | Sequence[np.random.Generator],
        batch: int,
        substeps: int,
    ) -> None:
        self.sde, self.rngs, self.batch, self.substeps = sde, rngs, batch, substeps
        per = max(1, batch * sde.num_brownian)
        self.chunk = max(1, min(substeps, CHUNK_NORMALS // per))

    def __iter__(self):
        sde, shape = self.sde, (self.chunk, self.batch, self.sde.num_brownian)
        buf = sde._buffer
        if buf is None or buf.shape != shape:
            buf = sde._buffer = np.empty(shape, dtype=sde.dtype)
        done = 0
        while done < self.substeps:
            m = min(self.chunk, self.substeps - done)
            yield sde.draw_normals(self.rngs, self.batch, m, out=buf[:m])
            done += m


#: Up to this many agents the integrator runs batch-major with dense
#: difference/scatter operators (BLAS products); above it, agent-major with a
#: sparse scatter.  Both layouts evaluate the same arithmetic.
DENSE_AGENTS = 32


class _Layout:
    """Memory layout of one interval: how to gather, scatter and broadcast.

    ``_DenseLayout`` keeps states as ``(B, n, N)`` and channels as
    ``(B, n, E)``; ``_SparseLayout`` keeps ``(N, n, B)`` and ``(E, n, B)``.
    In both, the channel axis of a per-channel coefficient array is where
    :meth:`expand` broadcasts it against the ``n`` axis.
    """

    #: Axis permutation from the interface ``(B, N, n)`` to the internal layout.
    to_axes: tuple[int, int, int]
    #: Axis of the paths in the internal layout.
    path_axis: int

    def __init__(self, network: Network, noise: BoundNoise, dtype: np.dtype) -> None:
        self.n_agents = network.num_agents
        self.n_channels = network.num_channels
        self.bidx = None if noise.coupling == "independent" else noise.brownian_index
        self.dtype = dtype
        self._sigma = noise.sigma.astype(dtype) if noise.kind == "scalar" else None
        self._homogeneous = noise.kind == "scalar" and noise.is_homogeneous
        self._mats = noise.matrices.astype(dtype) if noise.kind == "matrix" else None
        self.from_axes = tuple(int(a) for a in np.argsort(self.to_axes))

    def to_internal(self, x: np.ndarray) -> np.ndarray:
        """A C-contiguous *copy* of ``x`` (B, N, n) in the internal layout."""
        return np.array(np.asarray(x).transpose(self.to_axes), dtype=self.dtype, order="C")

    def from_internal(self, internal: np.ndarray) -> np.ndarray:
        """States (or channel arrays) back to ``(B, N or E, n)``."""
        return np.ascontiguousarray(internal.transpose(self.from_axes))

    def _paths(self, paths: np.ndarray) -> np.ndarray:
        shape = [1, 1, 1]
        shape[self.path_axis] = -1
        return paths.reshape(shape)

    def peak(self, state: np.ndarray) -> np.ndarray:
        """``max |x|`` per path."""
        axes = tuple(a for a in range(3) if a != self.path_axis)
        return np.abs(state).max(axis=axes)

    def restore(self, state: np.ndarray, start: np.ndarray, paths: np.ndarray) -> None:
        """Put the flagged paths back to their state at the interval start."""
        np.copyto(state, start, where=self._paths(paths))

    def zero_paths(self, acc: np.ndarray, paths: np.ndarray) -> None:
        """Zero the flagged paths of a channel accumulator."""
        np.copyto(acc, 0.0, where=self._paths(paths))

    @staticmethod
    def expand(coef: np.ndarray) -> np.ndarray:
        """Broadcast a per-channel coefficient against the ``n`` axis."""
        return coef.reshape(coef.shape[0], 1, coef.shape[1])  # a view with plain strides


class _DenseLayout(_Layout):
    to_axes = (0, 2, 1)  # states (B, n, N), channels (B, n, E)
    path_axis = 0

    def __init__(self, network: Network, noise: BoundNoise, dtype: np.dtype) -> None:
        super().__init__(network, noise, dtype)
        e = np.arange(network.num_channels)
        diff = np.zeros((network.num_agents, network.num_channels), dtype=dtype)
        np.add.at(diff, (network.senders, e), 1.0)
        np.add.at(diff, (network.receivers, e), -1.0)
        self._diff = diff  # rel = x @ diff
        scat = np.zeros((network.num_channels, network.num_agents), dtype=dtype)
        scat[e, network.receivers] = network.weights
        self._scat = scat  # v = incr @ scat
        self._lap = network.laplacian(sparse=False).astype(dtype)

    def channel_shape(self, batch: int, n: int) -> tuple[int, ...]:
        return (batch, n, self.n_channels)

    def coef_shape(self, batch: int) -> tuple[int, ...]:
        return (batch, self.n_channels)

    def channel_normals(self, slab: np.ndarray) -> np.ndarray:
        return slab if self.bidx is None else slab[:, self.bidx]

    def channel_scale(self, sqrt_h: float, batch: int) -> float | np.ndarray:
        if self._homogeneous:
            return float(self._sigma[0]) * sqrt_h
        return np.tile(self._sigma * sqrt_h, (batch, 1))  # (B, E)

    def path_vector(self, values: np.ndarray) -> np.ndarray:
        return values[:, None]

    def gather(self, state: np.ndarray, out: np.ndarray) -> None:
        b, n, _ = state.shape
        np.matmul(state.reshape(b * n, -1), self._diff, out=out.reshape(b * n, -1))

    def scatter_operator(self, scale: float, channel: np.ndarray | None = None) -> np.ndarray:
        """``scale * a_e (* channel_e)``: channels -> receivers, ``v = incr @ op``."""
        if channel is None:
            return self._scat * scale if scale != 1.0 else self._scat
        return self._scat * (scale * channel.astype(self.dtype))[:, None]

    def flow_operator(self, scale: float) -> np.ndarray:
        """``-scale L`` (symmetric), applied as ``v = x @ op``."""
        return -scale * self._lap

    @staticmethod
    def scatter(incr: np.ndarray, out: np.ndarray, op: np.ndarray) -> None:
        b, n, _ = incr.shape
        np.matmul(incr.reshape(b * n, -1), op, out=out.reshape(b * n, -1))

    def intensity(self, rel: np.ndarray, noise: BoundNoise) -> np.ndarray:
        if self._mats is not None:
            return np.einsum("eij,bje->bie", self._mats, rel)
        f = np.asarray(noise.function(rel.transpose(0, 2, 1)))
        return np.array(f.transpose(0, 2, 1), dtype=self.dtype)

    def gain(self, kind: str, k: np.ndarray) -> np.ndarray:
        if kind == "scalar" and k.ndim == 1:
            return k[:, None, None]
        if kind == "scalar" and k.ndim == 3:  # (N, 1, B) agent-major from _gain
            return np.ascontiguousarray(k.transpose(2, 1, 0))
        return k

    @staticmethod
    def apply_gain(kind: str, k: np.ndarray, v: np.ndarray) -> np.ndarray:
        if kind == "scalar":
            v *= k
            return v
        if kind in ("matrix", "path_matrix"):
            return np.matmul(k, v)
        return np.einsum("bNij,bjN->biN", k, v)


class _SparseLayout(_Layout):
    to_axes = (1, 2, 0)  # states (N, n, B), channels (E, n, B)
    path_axis = 2

    def __init__(self, network: Network, noise: BoundNoise, dtype: np.dtype) -> None:
        super().__init__(network, noise, dtype)
        self._snd = network.senders
        self._rcv = network.receivers
        self._scat = sp.csr_matrix(
            (network.weights.astype(dtype), (network.receivers, np.arange(network.num_channels))),
            shape=(network.num_agents, network.num_channels),
        )
        self._lap = network.laplacian(sparse=True).astype(dtype)

    def channel_shape(self, batch: int, n: int) -> tuple[int, ...]:
        return (self.n_channels, n, batch)

    def coef_shape(self, batch: int) -> tuple[int, ...]:
        return (self.n_channels, batch)

    def channel_normals(self, slab: np.ndarray) -> np.ndarray:
        return slab.T if self.bidx is None else slab.T[self.bidx]

    def channel_scale(self, sqrt_h: float, batch: int) -> float | np.ndarray:
        if self._homogeneous:
            return float(self._sigma[0]) * sqrt_h
        return np.repeat((self._sigma * sqrt_h)[:, None], batch, axis=1)  # (E, B)

    @staticmethod
    def path_vector(values: np.ndarray) -> np.ndarray:
        return values

    def gather(self, state: np.ndarray, out: np.ndarray) -> None:
        np.subtract(state[self._snd], state[self._rcv], out=out)

    def scatter_operator(self, scale: float, channel: np.ndarray | None = None) -> sp.csr_matrix:
        """``scale * a_e (* channel_e)``: channels -> receivers, ``v = op @ incr``."""
        if channel is None:
            return self._scat * scale if scale != 1.0 else self._scat
        return (self._scat @ sp.diags(scale * channel.astype(self.dtype))).tocsr()

    def flow_operator(self, scale: float) -> sp.csr_matrix:
        """``-scale L``, applied as ``v = op @ x``."""
        return (-scale * self._lap).tocsr()

    @staticmethod
    def scatter(incr: np.ndarray, out: np.ndarray, op: sp.csr_matrix) -> None:
        e, n, b = incr.shape
        out[...] = (op @ incr.reshape(e, n * b)).reshape(out.shape)

    def intensity(self, rel: np.ndarray, noise: BoundNoise) -> np.ndarray:
        if self._mats is not None:
            return np.matmul(self._mats, rel)
        f = np.asarray(noise.function(rel.transpose(2, 0, 1)))
        return np.array(f.transpose(1, 2, 0), dtype=self.dtype)

    @staticmethod
    def gain(kind: str, k: np.ndarray) -> np.ndarray:
        return k

    @staticmethod
    def apply_gain(kind: str, k: np.ndarray, v: np.ndarray) -> np.ndarray:
        if kind == "scalar":
            v *= k
            return v
        if kind == "matrix":
            return np.matmul(k, v)
        if kind == "path_matrix":
            return np.einsum("bij,njb->nib", k, v)
        return np.einsum("bnij,njb->nib", k, v)


# ---------------------------------------------------------------- Monte Carlo
@dataclass(frozen=True)
class SimulationResult:
    """Monte Carlo result of :func:`simulate`.

    Attributes
    ----------
    times : ndarray, shape (T,)
        Recorded times (``0`` first).
    disagreement : ndarray, shape (paths, T)
        Per-path ``||delta(t)||^2``.
    average : ndarray, shape (paths, T, n)
        Per-path network average ``(1/N) sum_i x_i(t)``.
    diverged_time : ndarray, shape (paths,)
        Recorded time at which a path was first flagged diverged (``inf``
        if never); after it the path's records are frozen.
    """

    times: np.ndarray
    disagreement: np.ndarray
    average: np.ndarray
    diverged_time: np.ndarray

    @property
    def paths(self) -> int:
        """Number of Monte Carlo paths."""
        return int(self.disagreement.shape[0])

    @property
    def diverged(self) -> np.ndarray:
        """Per-path divergence flag, shape (paths,)."""
        return np.isfinite(self.diverged_time)

    @property
    def diverged_fraction(self) -> np.ndarray:
        """Fraction of paths diverged by each recorded time, shape (T,)."""
        return (self.diverged_time[:, None] <= self.times[None, :]).mean(axis=0)

    @property
    def msd(self) -> np.ndarray:
        """Monte Carlo ``E ||delta(t)||^2``, shape (T,); ``inf`` once a path diverged."""
        m = self.disagreement.mean(axis=0)
        return np.where(self.diverged_fraction > 0, np.inf, m)

    @property
    def msd_se(self) -> np.ndarray:
        """Standard error of :attr:`msd`, shape (T,)."""
        return self.disagreement.std(axis=0, ddof=1) / np.sqrt(self.paths)

    @property
    def average_drift(self) -> np.ndarray:
        """Per-path drift of the network average from its start, shape (paths, T, n)."""
        return self.average - self.average[:, :1, :]

    @property
    def drift_ms(self) -> np.ndarray:
        """``E ||avg x(t) - avg x(0)||^2``, shape (T,)."""
        return (self.average_drift**2).sum(axis=-1).mean(axis=0)


def simulate(
    network: Network,
    noise: NoiseModel | BoundNoise,
    gain: GainLike | Callable[[float], GainLike] | None = None,
    *,
    gain_matrix: np.ndarray | Callable[[float], np.ndarray] | None = None,
    state_dim: int = 1,
    x0: np.ndarray | None = None,
    paths: int = 1000,
    horizon: float = 10.0,
    dt: float = 1e-2,
    record_every: int | None = None,
    seed: int | None = 0,
    dtype: Any = np.float64,
    block_paths: int = 256,
    chunk_paths: int | None = None,
    max_normals: int = 1 << 22,
    max_steps: int = MAX_SIMULATION_STEPS,
) -> SimulationResult:
    """Monte Carlo of the closed loop with memory bounded by what is recorded.

    Parameters
    ----------
    network, noise :
        The model.
    gain, gain_matrix :
        As in :meth:`ConsensusSDE.integrate` (per-path forms need shape
        ``(paths, ...)``), or a callable ``t -> gain`` giving a schedule that
        is piecewise constant between recorded times.
    state_dim : int
        ``n``.
    x0 : ndarray, optional
        Initial state ``(N, n)`` shared by all paths or ``(paths, N, n)``;
        by default i.i.d. standard normal, drawn per path.
    paths : int
        Number of paths.
    horizon, dt : float
        Final time and Euler-Maruyama step, ``0 < dt <= horizon``
        (``horizon / dt`` is rounded to an integer number of steps).
    record_every : int, optional
        Record every this many steps (default: about 100 records).
    seed : int or None
        Path block ``b`` (rows ``b*block_paths ...``) draws from
        ``Generator(PCG64(SeedSequence(seed, spawn_key=(b,))))``, so results
        do not depend on ``chunk_paths`` or ``record_every``.
    dtype : {float64, float32}
        Working precision.
    block_paths : int
        Rows per random stream.
    chunk_paths : int, optional
        Paths integrated together (rounded to a multiple of ``block_paths``;
        default: all).  Bounds memory with ``max_normals``.
    max_normals : int
        Largest noise buffer (``substeps x C x chunk``) drawn at once.
    max_steps : int
        Refuse runs of more than this many steps per path (default
        :data:`MAX_SIMULATION_STEPS`; the CLI's ``--max-steps``).

    Returns
    -------
    SimulationResult
    """
    for name, val in (("paths", paths), ("block_paths", block_paths)):
        if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < 1:
            raise ValueError(f"{name} must be a positive integer, found {val!r}")
    if not (np.isfinite(horizon) and horizon > 0 and np.isfinite(dt) and dt > 0):
        raise ValueError(f"horizon and dt must be finite and > 0, found {horizon}, {dt}")
    if dt > horizon:
        raise ValueError(
            f"dt must be <= horizon (one step would overshoot it), found dt={dt}, "
            f"horizon={horizon}"
        )
    if horizon / dt > max_steps:
        raise ValueError(
            f"horizon / dt = {horizon / dt:.3g} steps per path exceeds max_steps={max_steps}; "
            "pass a larger max_steps (CLI: --max-steps) to run it anyway"
        )
    sde = ConsensusSDE(network, noise, state_dim, dtype=dtype)
    n_agents, n = network.num_agents, state_dim
    steps = max(1, round(horizon / dt))
    if record_every is None:
        record_every = max(1, steps // 100)
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, found {record_every}")
    record_steps = [*range(0, steps, record_every), steps]
    times = np.array(record_steps, dtype=np.float64) * dt
    if x0 is not None:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape not in ((n_agents, n), (paths, n_agents, n)):
            raise ValueError(
                f"x0 must have shape (N, n) = ({n_agents}, {n}) or (paths, N, n), found {x0.shape}"
            )
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite")
    if chunk_paths is None:
        chunk_paths = paths
    chunk_paths = max(block_paths, (int(chunk_paths) // block_paths) * block_paths)

    n_rec = len(record_steps)
    dis = np.empty((paths, n_rec))
    avg = np.empty((paths, n_rec, n))
    dtime = np.full(paths, np.inf)
    n_blocks = -(-paths // block_paths)
    root = np.random.SeedSequence(seed)
    rngs = [
        np.random.Generator(
            np.random.PCG64(np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, b)))
        )
        for b in range(n_blocks)
    ]

    def chunk_gain(g: Any, is_matrix: bool, t_now: float, lo: int, hi: int, rows: int) -> Any:
        """The gain at time ``t_now`` for rows ``lo:hi``, padded to ``rows``."""
        if g is None:
            return None
        arr = np.asarray(g(t_now) if callable(g) else g, dtype=np.float64)
        if arr.ndim < (3 if is_matrix else 1):
            return arr  # shared by every path
        if arr.shape[0] != paths:
            raise ValueError(
                f"a per-path gain needs leading dimension paths = {paths}, found {arr.shape}"
            )
        part = arr[lo:hi]
        if rows > hi - lo:
            part = np.concatenate([part, np.repeat(part[-1:], rows - (hi - lo), axis=0)])
        return part

    def record(idx: int, st: np.ndarray, lo: int, hi: int) -> None:
        x = st[: hi - lo].astype(np.float64)
        dis[lo:hi, idx] = (disagreement(x) ** 2).sum(axis=(1, 2))
        avg[lo:hi, idx] = network_average(x)

    for lo in range(0, paths, chunk_paths):
        hi = min(paths, lo + chunk_paths)
        blocks = range(lo // block_paths, -(-hi // block_paths))
        # Pad the last block so each generator owns exactly block_paths rows.
        rows = len(blocks) * block_paths
        chunk_rngs = [rngs[b] for b in blocks]
        if x0 is None:
            state = np.concatenate(
                [r.standard_normal((block_paths, n_agents, n)) for r in chunk_rngs]
            ).astype(sde.dtype)
        else:
            full = np.broadcast_to(x0, (paths, n_agents, n)) if x0.ndim == 2 else x0
            state = np.zeros((rows, n_agents, n), dtype=sde.dtype)
            state[: hi - lo] = full[lo:hi]
        alive = np.ones(rows, dtype=bool)
        died = np.full(rows, np.inf)
        record(0, state, lo, hi)
        max_sub = max(1, max_normals // max(1, sde.num_brownian * rows))
        buffers: dict[int, np.ndarray] = {}
        for r in range(1, n_rec):
            t_now = float(record_steps[r - 1] * dt)
            todo = record_steps[r] - record_steps[r - 1]
            g = chunk_gain(gain, False, t_now, lo, hi, rows)
            gm = chunk_gain(gain_matrix, True, t_now, lo, hi, rows)
            while todo > 0:
                sub = min(todo, max_sub)
                if sub not in buffers:
                    buffers[sub] = np.empty((sub, rows, sde.num_brownian), dtype=sde.dtype)
                normals = sde.draw_normals(chunk_rngs, rows, sub, out=buffers[sub])
                res = sde.integrate(state, sub * dt, normals, gain=g, gain_matrix=gm)
                died[res.diverged & alive] = times[r]
                alive &= ~res.diverged
                state = np.where(alive[:, None, None], res.state, state)
                todo -= sub
            record(r, state, lo, hi)
        dtime[lo:hi] = died[: hi - lo]
    return SimulationResult(times=times, disagreement=dis, average=avg, diverged_time=dtime)
