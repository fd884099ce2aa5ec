"""Memory layouts of one integrator interval: how states and channels are laid out,
gathered, scattered and broadcast.

Up to :data:`DENSE_AGENTS` agents (every preset) a back end with the
``batch_major`` capability runs :class:`DenseLayout`: a batch-major copy
``(B, n, N)`` whose gather and scatter are dense matrix products (BLAS).
Otherwise :class:`SparseLayout` runs an agent-major copy ``(N, n, B)`` whose
gather is a row copy and whose scatter is one sparse-times-dense product.
Nothing of size ``batch x N x E`` is ever built.  Both layouts evaluate the
same arithmetic; operators are built once with numpy/scipy and handed to the
back end's :class:`~consensus_env.sim.backends.protocol.Ops`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from consensus_env.model.network import Network
from consensus_env.model.noise import BoundNoise
from consensus_env.sim.backends.protocol import Ops

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["DENSE_AGENTS", "DenseLayout", "Layout", "SparseLayout", "make_layout"]


#: Up to this many agents the integrator runs batch-major with dense
#: difference/scatter operators (BLAS products); above it, agent-major with a
#: sparse scatter.  Both layouts evaluate the same arithmetic.
DENSE_AGENTS = 32


class Layout:
    """Memory layout of one interval: how to gather, scatter and broadcast.

    :class:`DenseLayout` keeps states as ``(B, n, N)`` and channels as
    ``(B, n, E)``; :class:`SparseLayout` keeps ``(N, n, B)`` and ``(E, n, B)``.
    In both, the channel axis of a per-channel coefficient array is where
    :meth:`expand` broadcasts it against the ``n`` axis.  Operators are built
    once with numpy/scipy and handed to the back end's ``ops``.
    """

    #: Axis permutation from the interface ``(B, N, n)`` to the internal layout.
    to_axes: tuple[int, int, int]
    #: Axis of the paths in the internal layout.
    path_axis: int

    def __init__(self, network: Network, noise: BoundNoise, ops: Ops) -> None:
        self.ops = ops
        self.n_agents = network.num_agents
        self.n_channels = network.num_channels
        self.bidx = None if noise.coupling == "independent" else ops.index(noise.brownian_index)
        self.dtype = dtype = ops.np_dtype
        self._sigma = noise.sigma.astype(dtype) if noise.kind == "scalar" else None
        self._homogeneous = noise.kind == "scalar" and noise.is_homogeneous
        self._mats = ops.dense(noise.matrices) if noise.kind == "matrix" else None
        self.from_axes = tuple(int(a) for a in np.argsort(self.to_axes))
        self._ops_cache: dict[Any, Any] = {}

    def _cached(self, key: Any, build: Callable[[], Any]) -> Any:
        if key not in self._ops_cache:
            if len(self._ops_cache) > 32:
                self._ops_cache.clear()
            self._ops_cache[key] = build()
        return self._ops_cache[key]

    def to_internal(self, x: Any) -> Any:
        """A C-contiguous *copy* of ``x`` (B, N, n) in the internal layout."""
        if not self.ops.native(x):
            x = self.ops.from_numpy(np.asarray(x))
        return self.ops.permuted_copy(x, self.to_axes)

    def from_internal(self, internal: Any) -> Any:
        """States (or channel arrays) back to ``(B, N or E, n)``."""
        return self.ops.permuted(internal, self.from_axes)

    def _paths(self, paths: Any) -> Any:
        shape = [1, 1, 1]
        shape[self.path_axis] = -1
        return paths.reshape(shape)

    def peak(self, state: Any) -> Any:
        """``max |x|`` per path."""
        axes = tuple(a for a in range(3) if a != self.path_axis)
        return self.ops.amax_abs(state, axes)

    def restore(self, state: Any, start: Any, paths: Any) -> None:
        """Put the flagged paths back to their state at the interval start."""
        self.ops.copy_where(state, start, self._paths(paths))

    def zero_paths(self, acc: Any, paths: Any) -> None:
        """Zero the flagged paths of a channel accumulator."""
        self.ops.copy_where(acc, 0.0, self._paths(paths))

    @staticmethod
    def expand(coef: Any) -> Any:
        """Broadcast a per-channel coefficient against the ``n`` axis."""
        return coef.reshape(coef.shape[0], 1, coef.shape[1])  # a view with plain strides

    def function_intensity(self, rel: Any, noise: BoundNoise, axes: tuple[int, ...]) -> Any:
        """``f(rel)`` of a numpy callable: internal channel layout -> (..., E, n) and back."""
        f = np.asarray(noise.function(self.ops.to_numpy(rel).transpose(axes)))
        return self.ops.from_numpy(np.array(f.transpose(np.argsort(axes)), dtype=self.dtype))


class DenseLayout(Layout):
    to_axes = (0, 2, 1)  # states (B, n, N), channels (B, n, E)
    path_axis = 0

    def __init__(self, network: Network, noise: BoundNoise, ops: Ops) -> None:
        super().__init__(network, noise, ops)
        dtype = self.dtype
        e = np.arange(network.num_channels)
        diff = np.zeros((network.num_agents, network.num_channels), dtype=dtype)
        np.add.at(diff, (network.senders, e), 1.0)
        np.add.at(diff, (network.receivers, e), -1.0)
        self._diff = ops.dense(diff)  # rel = x @ diff
        scat = np.zeros((network.num_channels, network.num_agents), dtype=dtype)
        scat[e, network.receivers] = network.weights
        self._scat_np = scat  # v = incr @ scat
        self._lap_np = network.laplacian(sparse=False).astype(dtype)

    def channel_shape(self, batch: int, n: int) -> tuple[int, ...]:
        return (batch, n, self.n_channels)

    def coef_shape(self, batch: int) -> tuple[int, ...]:
        return (batch, self.n_channels)

    def channel_normals(self, slab: Any) -> Any:
        return slab if self.bidx is None else slab[:, self.bidx]

    def channel_scale(self, sqrt_h: float, batch: int) -> Any:
        if self._homogeneous:
            return float(self._sigma[0]) * sqrt_h
        return self.ops.dense(np.tile(self._sigma * sqrt_h, (batch, 1)))  # (B, E)

    def path_vector(self, values: Any) -> Any:
        return values[:, None]

    def gather(self, state: Any, out: Any) -> None:
        b, n, _ = state.shape
        self.ops.matmul(state.reshape(b * n, -1), self._diff, out=out.reshape(b * n, -1))

    def scatter_operator(self, scale: float, channel: np.ndarray | None = None) -> Any:
        """``scale * a_e (* channel_e)``: channels -> receivers, ``v = incr @ op``."""
        if channel is None:
            return self._cached(("scat", scale), lambda: self.ops.dense(self._scat_np * scale))
        return self._cached(
            ("scat-ch", scale, channel.tobytes()),
            lambda: self.ops.dense(self._scat_np * (scale * channel.astype(self.dtype))[:, None]),
        )

    def flow_operator(self, scale: float) -> Any:
        """``-scale L`` (symmetric), applied as ``v = x @ op``."""
        return self._cached(("flow", scale), lambda: self.ops.dense(-scale * self._lap_np))

    def scatter(self, incr: Any, out: Any, op: Any) -> None:
        b, n, _ = incr.shape
        self.ops.matmul(incr.reshape(b * n, -1), op, out=out.reshape(b * n, -1))

    def bind_gather(self, state: Any, out: Any) -> Callable[[], None]:
        """:meth:`gather` of these two buffers, as a call without arguments."""
        b, n, _ = state.shape
        return functools.partial(
            self.ops.matmul, state.reshape(b * n, -1), self._diff, out=out.reshape(b * n, -1)
        )

    def bind_scatter(self, incr: Any, out: Any, op: Any) -> Callable[[], None]:
        """:meth:`scatter` of these buffers and operator, as a call without arguments."""
        b, n, _ = incr.shape
        return functools.partial(
            self.ops.matmul, incr.reshape(b * n, -1), op, out=out.reshape(b * n, -1)
        )

    def split_substep(
        self, bufs: Any, flow: Any, scales: tuple[float, np.ndarray, float]
    ) -> Callable[[Any], None]:
        """One split-form substep on fixed buffers, as a function of the channel normals.

        ``bufs`` holds the ``state``, ``rel`` and ``v`` buffers; ``scales`` is
        ``(noise_scale, sigma, flow_scale)``.  ``rel = x D``; ``rel *= z``;
        ``x += rel @ S - flow_scale x L`` with ``S = noise_scale a_e sigma_e``
        (channels -> receivers).
        """
        state, rel, v = bufs.state, bufs.rel, bufs.v
        noise_scale, sigma, flow_scale = scales
        ops, diff, expand = self.ops, self._diff, self.expand
        noise_op = self.scatter_operator(noise_scale, sigma)
        flow_op = self.flow_operator(flow_scale)
        b, n, _ = state.shape
        s2, r2, v2, f2 = (a.reshape(b * n, -1) for a in (state, rel, v, flow))

        def substep(z: Any) -> None:
            ops.matmul(s2, diff, out=r2)
            rel.__imul__(expand(z))
            ops.add_flow_and_noise(s2, r2, noise_op, flow_op, v2, f2, left=False)

        return substep

    def intensity(self, rel: Any, noise: BoundNoise) -> Any:
        if self._mats is not None:
            return self.ops.einsum("eij,bje->bie", self._mats, rel)
        return self.function_intensity(rel, noise, (0, 2, 1))

    def gain(self, kind: str, k: Any) -> Any:
        if kind == "scalar" and k.ndim == 1:
            return k[:, None, None]
        if kind == "scalar" and k.ndim == 3:  # (N, 1, B) agent-major from _gain
            return self.ops.permuted(k, (2, 1, 0))
        return k

    def apply_gain(self, kind: str, k: Any, v: Any) -> Any:
        if kind == "scalar":
            v *= k
            return v
        if kind in ("matrix", "path_matrix"):
            return k @ v
        return self.ops.einsum("bNij,bjN->biN", k, v)


class SparseLayout(Layout):
    to_axes = (1, 2, 0)  # states (N, n, B), channels (E, n, B)
    path_axis = 2

    def __init__(
        self, network: Network, noise: BoundNoise, ops: Ops, dense_ops: bool = False
    ) -> None:
        import scipy.sparse as sp  # this layout only: the dense one runs without scipy

        super().__init__(network, noise, ops)
        dtype = self.dtype
        self._dense_ops = dense_ops
        e = network.num_channels
        self._diff_np = diff = sp.csr_matrix(
            (
                np.r_[np.ones(e), -np.ones(e)].astype(dtype),
                (np.r_[np.arange(e), np.arange(e)], np.r_[network.senders, network.receivers]),
            ),
            shape=(e, network.num_agents),
        )
        # r = x_snd - x_rcv: row indices and the same map as an operator D (the
        # back end's gather_diff takes either).
        self._pairs = (ops.index(network.senders), ops.index(network.receivers), self._as_op(diff))
        self._scat_np = sp.csr_matrix(
            (network.weights.astype(dtype), (network.receivers, np.arange(network.num_channels))),
            shape=(network.num_agents, network.num_channels),
        )
        self._lap_np = network.laplacian(sparse=True).astype(dtype)
        self._weights = network.weights.astype(dtype)  # a_e, channel order

    def _as_op(self, a: sp.spmatrix) -> Any:
        """A scipy operator in the back end's form (dense on small graphs)."""
        return self.ops.dense(a.toarray()) if self._dense_ops else self.ops.sparse(a)

    def channel_shape(self, batch: int, n: int) -> tuple[int, ...]:
        return (self.n_channels, n, batch)

    def coef_shape(self, batch: int) -> tuple[int, ...]:
        return (self.n_channels, batch)

    def channel_normals(self, slab: Any) -> Any:
        return slab.T if self.bidx is None else slab.T[self.bidx]

    def channel_scale(self, sqrt_h: float, batch: int) -> Any:
        if self._homogeneous:
            return float(self._sigma[0]) * sqrt_h
        return self.ops.dense(np.repeat((self._sigma * sqrt_h)[:, None], batch, axis=1))

    @staticmethod
    def path_vector(values: Any) -> Any:
        return values

    def gather(self, state: Any, out: Any) -> None:
        self.ops.gather_diff(state, self._pairs, out)

    def scatter_operator(self, scale: float, channel: np.ndarray | None = None) -> Any:
        """``scale * a_e (* channel_e)``: channels -> receivers, ``v = op @ incr``."""
        if channel is None:
            return self._cached(("scat", scale), lambda: self._as_op(self._scat_np * scale))
        import scipy.sparse as sp

        return self._cached(
            ("scat-ch", scale, channel.tobytes()),
            lambda: self._as_op(self._scat_np @ sp.diags(scale * channel.astype(self.dtype))),
        )

    def flow_operator(self, scale: float) -> Any:
        """``-scale L``, applied as ``v = op @ x``."""
        return self._cached(("flow", scale), lambda: self._as_op(-scale * self._lap_np))

    def scatter(self, incr: Any, out: Any, op: Any) -> None:
        e, n, b = incr.shape
        self.ops.spmm(op, incr.reshape(e, n * b), out.reshape(out.shape[0], n * b))

    def bind_gather(self, state: Any, out: Any) -> Callable[[], None]:
        """:meth:`gather` of these two buffers, as a call without arguments."""
        return functools.partial(self.ops.gather_diff, state, self._pairs, out)

    def bind_scatter(self, incr: Any, out: Any, op: Any) -> Callable[[], None]:
        """:meth:`scatter` of these buffers and operator, as a call without arguments."""
        e, n, b = incr.shape
        return functools.partial(
            self.ops.spmm, op, incr.reshape(e, n * b), out.reshape(out.shape[0], n * b)
        )

    def split_substep(
        self, bufs: Any, flow: Any, scales: tuple[float, np.ndarray, float], normals: Any = None
    ) -> Callable[..., None]:
        """One split-form substep on fixed buffers, as a function of the channel normals.

        ``bufs`` holds the ``state`` and ``rel`` buffers; ``scales`` is
        ``(noise_scale, sigma, flow_scale)``; ``flow`` is unused (the flow
        comes out of the stacked product below).

        With ``normals`` (torch: the ``(E, B)`` buffer that ``draw()`` refills)
        it returns ``run(count, draw)`` instead, which runs ``count`` substeps,
        each ``draw()`` and then the substep on that buffer.

        With the stacked operator ``[D; I - flow_scale L]`` one product gives
        ``[rel; x - flow_scale L x]``; then ``rel *= z`` and ``x = (x - flow_scale
        L x) + S rel`` with ``S = noise_scale a_e sigma_e`` (channels -> receivers):
        two products and a multiply per substep.  On a back end with the
        ``scatter_by_index`` capability (torch) the last product is an
        ``index_add_`` by receiver (``S``'s weights multiplied into ``z`` first
        unless they are all equal), which torch runs faster than its sparse CSR
        product or, on small graphs, a dense ``addmm``.
        """
        state, e = bufs.state, bufs.rel.shape[0]
        noise_scale, sigma, flow_scale = scales
        noise_op = self.scatter_operator(noise_scale, sigma)
        m, n, b = state.shape

        def build() -> Any:
            import scipy.sparse as sp

            eye = sp.eye(m, dtype=self.dtype, format="csr")
            return self._as_op(sp.vstack([self._diff_np, eye - flow_scale * self._lap_np]).tocsr())

        stack = self._cached(("stack", flow_scale), build)
        both = self.ops.empty((e + m, n * b))
        if self.ops.scatter_by_index:
            w = self._weights * noise_scale
            w = w * sigma.astype(self.dtype)  # a_e sigma_e noise_scale, channel order
            if not np.all(w == w[0]):
                substep = self._weighted_substep(state, stack, both, w)
            elif normals is not None:
                return self._indexed_run(state, stack, both, float(w[0]), flow_scale, normals)
            else:
                substep = self._indexed_substep(state, stack, both, float(w[0]))
        else:
            substep = self._product_substep(state, stack, both, noise_op)
        if normals is None:
            return substep

        def run_each(count: int, draw: Callable[[], None]) -> None:
            for _ in range(count):
                draw()
                substep(normals)

        return run_each

    def _product_substep(self, state: Any, stack: Any, both: Any, noise_op: Any) -> Callable:
        """``[rel; base] = stack x``, ``rel *= z``, ``x = base + S rel`` (two products)."""
        ops = self.ops
        m, n, b = state.shape
        e = both.shape[0] - m
        r2, base = both[:e], both[e:]
        r3, s2 = r2.reshape(e, n, b), state.reshape(m, n * b)

        def substep(z: Any) -> None:
            ops.spmm(stack, s2, out=both)
            r3.__imul__(z.reshape(e, 1, b))
            ops.addmm(base, noise_op, r2, out=s2)

        return substep

    def _weighted_substep(self, state: Any, stack: Any, both: Any, w: np.ndarray) -> Callable:
        """Unequal ``S`` weights: multiplied into ``z``, then an indexed add by receiver."""
        ops = self.ops
        m, n, b = state.shape
        e = both.shape[0] - m
        r2, base = both[:e], both[e:]
        r3, s2, base3 = r2.reshape(e, n, b), state.reshape(m, n * b), base.reshape(m, n, b)
        rcv = self._pairs[1]
        w_col = ops.dense(w[:, None])
        zw = ops.empty((e, b))

        def substep(z: Any) -> None:
            ops.spmm(stack, s2, out=both)
            ops.multiply(z, w_col, out=zw)
            r3.__imul__(zw.reshape(e, 1, b))
            base3.index_add_(0, rcv, r3)
            s2.copy_(base)

        return substep

    def _indexed_substep(self, state: Any, stack: Any, both: Any, alpha: float) -> Callable:
        """Equal ``S`` weights ``alpha``: ``x = base + alpha sum_e rel_e`` by receiver."""
        m, n, b = state.shape
        e = both.shape[0] - m
        r2, base = both[:e], both[e:]
        r3, s2 = r2.reshape(e, n, b), state.reshape(m, n * b)
        rcv = self._pairs[1]
        mm, mul_, index_add_, copy_ = (
            self.ops.torch.mm,
            r3.mul_,
            base.reshape(m, n, b).index_add_,
            s2.copy_,
        )

        def substep(z: Any) -> None:
            mm(stack, s2, out=both)
            mul_(z.reshape(e, 1, b))
            index_add_(0, rcv, r3, alpha=alpha)
            copy_(base)

        return substep

    def _indexed_run(
        self, state: Any, stack: Any, both: Any, alpha: float, flow_scale: float, normals: Any
    ) -> Callable[[int, Callable[[], None]], None]:
        """``run(count, draw)`` of :meth:`_indexed_substep` on the fixed ``normals`` buffer.

        With equal link weights ``a_e`` and ``beta = flow_scale a_e != 0``,
        ``x += beta sum_e r_e (1 + (alpha / beta) z_e)``: ``-h k L x`` and the
        noise in one scatter, from ``D x`` alone (no ``[D; I - hkL]`` stack).
        """
        m, n, b = state.shape
        e = both.shape[0] - m
        r2, base = both[:e], both[e:]
        r3, s2 = r2.reshape(e, n, b), state.reshape(m, n * b)
        rcv, mm = self._pairs[1], self.ops.torch.mm
        weights = self._weights
        z_ = normals if n == 1 else normals.reshape(e, 1, b)
        rr = r2 if n == 1 else r3  # 2-D views when n = 1 (faster kernels)
        beta = flow_scale * float(weights[0])
        if beta != 0 and np.all(weights == weights[0]):
            diff, ratio = self._pairs[2], alpha / beta
            addcmul_, x_add_ = rr.addcmul_, (s2 if n == 1 else state).index_add_

            def run(count: int, draw: Callable[[], None]) -> None:
                for _ in range(count):
                    draw()
                    mm(diff, s2, out=r2)
                    addcmul_(rr, z_, value=ratio)
                    x_add_(0, rcv, rr, alpha=beta)

            return run
        mul_, copy_ = rr.mul_, s2.copy_
        add_ = base.index_add_ if n == 1 else base.reshape(m, n, b).index_add_

        def run(count: int, draw: Callable[[], None]) -> None:
            for _ in range(count):
                draw()
                mm(stack, s2, out=both)
                mul_(z_)
                add_(0, rcv, rr, alpha=alpha)
                copy_(base)

        return run

    def intensity(self, rel: Any, noise: BoundNoise) -> Any:
        if self._mats is not None:
            return self._mats @ rel
        return self.function_intensity(rel, noise, (2, 0, 1))

    @staticmethod
    def gain(kind: str, k: Any) -> Any:
        return k

    def apply_gain(self, kind: str, k: Any, v: Any) -> Any:
        if kind == "scalar":
            v *= k
            return v
        if kind == "matrix":
            return k @ v
        if kind == "path_matrix":
            return self.ops.einsum("bij,njb->nib", k, v)
        return self.ops.einsum("bnij,njb->nib", k, v)


def make_layout(network: Network, noise: BoundNoise, ops: Ops) -> Layout:
    """The layout of ``ops`` for ``network``: batch-major (dense BLAS) on small
    graphs of a ``batch_major`` back end; agent-major otherwise, with dense
    operators on small graphs (torch's GEMMs are faster with the paths innermost)."""
    small = network.num_agents <= DENSE_AGENTS
    if ops.batch_major and small:
        return DenseLayout(network, noise, ops)
    return SparseLayout(network, noise, ops, dense_ops=small)
