"""The numpy back ends of the integrator: :class:`NumpyOps` (numpy/scipy calls)
and :class:`NumbaOps` (the same arrays, the interval in a compiled kernel).

Both implement :class:`~consensus_env.sim.backends.protocol.Ops` on the CPU in
float64 or float32.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["NumbaOps", "NumpyOps"]


class NumpyOps:
    """numpy/scipy array calls of the integrator (CPU, float64 or float32)."""

    name = "numpy"
    host_arrays = True
    native_generator = False
    compiled_interval_kernel = False
    supports_function_noise = True
    noise_kinds = frozenset({"scalar", "matrix", "function"})
    supports_gain_matrix = True
    supports_channel_weight = True
    batch_major = True
    scatter_by_index = False
    generator_names = ("numpy.random.Generator",)
    device = None

    def __init__(self, dtype: Any = None, device: Any = None) -> None:
        if device not in (None, "cpu"):
            raise ValueError(
                f"backend={self.name!r} runs on the CPU only; device must be None or 'cpu', "
                f"found {device!r} (use backend='torch' for other devices)"
            )
        if dtype is None:
            dtype = np.float64
        try:
            dt = np.dtype(dtype)
        except TypeError as exc:
            raise ValueError(
                f"dtype for backend={self.name!r} must be float64 or float32, found {dtype!r}"
            ) from exc
        if dt not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(
                f"dtype for backend={self.name!r} must be float64 or float32, found {dt}"
            )
        self.dtype = dt
        self.np_dtype = dt

    # ------------------------------------------------------------ arrays
    def native(self, a: Any) -> bool:
        """Whether ``a`` is an array of this back end."""
        return isinstance(a, np.ndarray)

    @staticmethod
    def check_device(name: str, a: Any) -> None:
        """numpy arrays live on the host: nothing to check."""

    def from_numpy(self, a: np.ndarray, dtype: Any = None) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=self.dtype if dtype is None else dtype)

    def to_numpy(self, a: Any) -> np.ndarray:
        return np.asarray(a)

    def dense(self, a: np.ndarray) -> np.ndarray:
        """An operator built with numpy, in the working dtype."""
        return np.ascontiguousarray(a, dtype=self.dtype)

    def sparse(self, a: sp.spmatrix) -> sp.csr_matrix:
        import scipy.sparse as sp  # the sparse layouts only

        return sp.csr_matrix(a, dtype=self.dtype)

    def index(self, idx: np.ndarray) -> np.ndarray:
        return np.asarray(idx, dtype=np.int64)

    def empty(self, shape: tuple[int, ...]) -> np.ndarray:
        return np.empty(shape, dtype=self.dtype)

    def zeros(self, shape: tuple[int, ...]) -> np.ndarray:
        return np.zeros(shape, dtype=self.dtype)

    @staticmethod
    def copy(a: np.ndarray) -> np.ndarray:
        return a.copy()

    def permuted_copy(self, x: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
        """A C-contiguous copy of ``x.transpose(axes)`` in the working dtype."""
        return np.array(x.transpose(axes), dtype=self.dtype, order="C")

    @staticmethod
    def permuted(a: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
        return np.ascontiguousarray(a.transpose(axes))

    @staticmethod
    def path_flags(rows: int) -> np.ndarray:
        """``rows`` true flags (paths alive)."""
        return np.ones(rows, dtype=bool)

    @staticmethod
    def where_paths(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per path (leading axis): ``a`` where ``mask``, else ``b``."""
        return np.where(mask[:, None, None], a, b)

    @staticmethod
    def path_summaries(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``||delta||^2`` and the network average of each path of ``x`` (B, N, n), in float64."""
        x = x.astype(np.float64)
        mean = x.mean(axis=-2, keepdims=True)
        return ((x - mean) ** 2).sum(axis=(1, 2)), x.mean(axis=-2)

    # -------------------------------------------------------- arithmetic
    @staticmethod
    def matmul(a: Any, b: Any, out: Any) -> None:
        np.matmul(a, b, out=out)

    @staticmethod
    def spmm(op: sp.csr_matrix, b: np.ndarray, out: np.ndarray) -> None:
        out[...] = op @ b

    @staticmethod
    def addmm(base: Any, op: Any, b: Any, out: Any) -> None:
        """``out = base + op @ b`` (``out`` may not alias ``b``)."""
        prod = op @ b
        np.add(base, prod, out=out)

    @staticmethod
    def add_flow_and_noise(
        x: Any, rel: Any, noise_op: Any, flow_op: Any, tmp: Any, tmp2: Any, left: bool
    ) -> None:
        """``x += rel N + x F`` (``left``: ``x += N rel + F x``), with two scratch buffers."""
        if left:
            tmp[...] = noise_op @ rel
            tmp2[...] = flow_op @ x
        else:
            np.matmul(rel, noise_op, out=tmp)
            np.matmul(x, flow_op, out=tmp2)
        tmp += tmp2
        x += tmp

    @staticmethod
    def gather_diff(state: np.ndarray, pairs: Any, out: np.ndarray) -> None:
        """``out[e] = state[snd[e]] - state[rcv[e]]`` (row gathers)."""
        snd, rcv, _ = pairs
        np.subtract(state[snd], state[rcv], out=out)

    @staticmethod
    def multiply(a: Any, b: Any, out: Any) -> None:
        np.multiply(a, b, out=out)

    @staticmethod
    def einsum(spec: str, *ops: Any) -> Any:
        return np.einsum(spec, *ops)

    @staticmethod
    def amax_abs(a: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
        return np.abs(a).max(axis=axes)

    @staticmethod
    def copy_where(dst: np.ndarray, src: Any, mask: np.ndarray) -> None:
        np.copyto(dst, src, where=mask)

    @staticmethod
    def quiet() -> AbstractContextManager:
        """Silence overflow warnings of paths that blow up (they are flagged)."""
        return np.errstate(over="ignore", invalid="ignore")

    # ------------------------------------------------------------- noise
    @staticmethod
    def generator(seq: np.random.SeedSequence) -> np.random.Generator:
        """``Generator(PCG64(seq))``."""
        return np.random.Generator(np.random.PCG64(seq))

    @staticmethod
    def is_native_generator(g: Any) -> bool:
        """numpy back ends draw with numpy generators only (none of their own)."""
        return False

    def normal_(self, out: np.ndarray, gen: np.random.Generator) -> None:
        gen.standard_normal(out=out, dtype=self.dtype)

    def interval_kernel(self) -> Any:
        """No compiled kernel: the interval runs as the array loop."""
        raise NotImplementedError(f"backend={self.name!r} has no compiled interval kernel")


class NumbaOps(NumpyOps):
    """numpy arrays and generators, the interval in one compiled call.

    :mod:`consensus_env.sim.backends.numba_kernel` (small batches; scalar
    intensities and scalar gains, no channel weights).
    """

    name = "numba"
    compiled_interval_kernel = True
    supports_function_noise = False
    noise_kinds = frozenset({"scalar"})
    supports_gain_matrix = False
    supports_channel_weight = False
    batch_major = False

    def interval_kernel(self) -> Any:
        """The compiled kernel (numba is imported, and the kernel compiled or loaded, here)."""
        from consensus_env.sim.backends import numba_kernel

        return numba_kernel.load()
