"""Array back ends of the integrator: the few array calls it makes, per library.

:class:`~consensus_env.sim.dynamics.ConsensusSDE` builds its operators once with
numpy/scipy (one set-up, one set of equations) and runs the Euler-Maruyama
loop through an *ops* object: :class:`NumpyOps` (the default) or
:class:`TorchOps` (CPU or CUDA, float32 or float64).  The two differ only in
array calls -- allocation, ``matmul`` with an output buffer, gather,
sparse-times-dense, elementwise products -- never in the arithmetic.

torch is imported only when a torch back end is made, so ``import
consensus_env`` does not import it.  The Python array API standard
(``array_api_compat``) would cover the elementwise calls, but not the sparse
scatter, the ``out=`` products the loop relies on, or torch generators; hence
this small shim.
"""

from __future__ import annotations

import sys
import warnings
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["BACKENDS", "NumpyOps", "TorchOps", "is_torch_tensor", "make_ops"]

#: Back ends accepted by ``ConsensusSDE(backend=...)`` (``"numba"``: numpy arrays
#: and generators, the interval in a compiled kernel; see ``numba_kernel``).
BACKENDS = ("numpy", "torch", "numba")


def is_torch_tensor(a: Any) -> bool:
    """Whether ``a`` is a ``torch.Tensor`` (without importing torch)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(a, torch.Tensor)


def _import_torch() -> Any:
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - torch is a dependency here
        raise ImportError(
            "backend='torch' needs PyTorch (pip install 'torch>=2.3,<2.14'); "
            f"importing it failed: {exc}"
        ) from exc
    return torch


class NumpyOps:
    """numpy/scipy array calls of the integrator (CPU, float64 or float32)."""

    name = "numpy"
    device = None

    def __init__(self, dtype: Any = np.float64) -> None:
        try:
            dt = np.dtype(dtype)
        except TypeError as exc:
            raise ValueError(
                f"dtype for backend='numpy' must be float64 or float32, found {dtype!r}"
            ) from exc
        if dt not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"dtype for backend='numpy' must be float64 or float32, found {dt}")
        self.dtype = dt
        self.np_dtype = dt

    # ------------------------------------------------------------ arrays
    def native(self, a: Any) -> bool:
        """Whether ``a`` is an array of this back end."""
        return isinstance(a, np.ndarray)

    def from_numpy(self, a: np.ndarray, dtype: Any = None) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=self.dtype if dtype is None else dtype)

    def to_numpy(self, a: Any) -> np.ndarray:
        return np.asarray(a)

    def dense(self, a: np.ndarray) -> np.ndarray:
        """An operator built with numpy, in the working dtype."""
        return np.ascontiguousarray(a, dtype=self.dtype)

    def sparse(self, a: sp.spmatrix) -> sp.csr_matrix:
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
    def normal_(self, out: np.ndarray, gen: np.random.Generator) -> None:
        gen.standard_normal(out=out, dtype=self.dtype)


class TorchOps:
    """torch array calls of the integrator (CPU or CUDA, float64 or float32).

    Parameters
    ----------
    dtype : torch.float32, torch.float64, or the numpy/str equivalent
        Working precision.
    device : str or torch.device, optional
        ``"cpu"`` (default), ``"cuda"``, ``"cuda:1"`` ...  A CUDA device that
        is not available is an error, never a silent move to the CPU.
    """

    name = "torch"

    def __getstate__(self) -> dict[str, Any]:
        """Everything but the torch module (modules do not pickle); see :meth:`__setstate__`."""
        state = dict(self.__dict__)
        state.pop("torch", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore the attributes and import torch again (copies, pickles, subprocesses)."""
        self.__dict__.update(state)
        self.torch = _import_torch()

    def __init__(self, dtype: Any = None, device: Any = None) -> None:
        torch = _import_torch()
        self.torch = torch
        table = {
            torch.float32: torch.float32,
            torch.float64: torch.float64,
            "float32": torch.float32,
            "float64": torch.float64,
        }
        key = dtype
        if dtype is None:
            key = torch.float64
        elif not isinstance(dtype, torch.dtype | str):
            try:
                key = np.dtype(dtype).name
            except TypeError:
                key = dtype
        if key not in table:
            raise ValueError(
                f"dtype for backend='torch' must be torch.float32 or torch.float64 "
                f"(or the numpy equivalent), found {dtype!r}"
            )
        self.dtype = table[key]
        self.np_dtype = np.dtype(np.float32 if self.dtype == torch.float32 else np.float64)
        try:
            dev = torch.device("cpu" if device is None else device)
        except (RuntimeError, TypeError) as exc:
            raise ValueError(
                f"device must name a torch device ('cpu', 'cuda', 'cuda:0', ...), found {device!r}"
            ) from exc
        if dev.type == "cuda":
            if not torch.cuda.is_available():
                raise ValueError(
                    f"device {str(dev)!r} requested but torch.cuda.is_available() is False "
                    f"(torch {torch.__version__})"
                )
            if dev.index is not None and dev.index >= torch.cuda.device_count():
                raise ValueError(
                    f"device {str(dev)!r} requested but only {torch.cuda.device_count()} "
                    "CUDA device(s) exist"
                )
        elif dev.type != "cpu":
            raise ValueError(f"device must be a CPU or CUDA device, found {str(dev)!r}")
        self.device = dev

    # ------------------------------------------------------------ arrays
    def native(self, a: Any) -> bool:
        return isinstance(a, self.torch.Tensor)

    def check_device(self, name: str, a: Any) -> None:
        """Reject a tensor on another device (no silent copies between devices)."""
        if a.device.type != self.device.type or (
            self.device.index is not None and a.device.index != self.device.index
        ):
            raise ValueError(
                f"{name} is on device {a.device}, the integrator on {self.device}; move it "
                f"with .to({str(self.device)!r})"
            )

    def from_numpy(self, a: np.ndarray, dtype: Any = None) -> Any:
        arr = np.ascontiguousarray(a)
        t = self.torch.from_numpy(arr)
        return t.to(device=self.device, dtype=self.dtype if dtype is None else dtype)

    def to_numpy(self, a: Any) -> np.ndarray:
        return a.detach().cpu().numpy()

    def dense(self, a: np.ndarray) -> Any:
        return self.from_numpy(np.asarray(a, dtype=self.np_dtype))

    def sparse(self, a: sp.spmatrix) -> Any:
        csr = sp.csr_matrix(a, dtype=self.np_dtype)
        csr.sort_indices()
        torch = self.torch
        with warnings.catch_warnings():  # CSR support is flagged "beta" by torch
            warnings.simplefilter("ignore", UserWarning)
            return torch.sparse_csr_tensor(
                torch.from_numpy(csr.indptr.astype(np.int64)),
                torch.from_numpy(csr.indices.astype(np.int64)),
                torch.from_numpy(csr.data),
                size=csr.shape,
            ).to(self.device)

    def index(self, idx: np.ndarray) -> Any:
        return self.torch.from_numpy(np.asarray(idx, dtype=np.int64)).to(self.device)

    def empty(self, shape: tuple[int, ...]) -> Any:
        return self.torch.empty(shape, dtype=self.dtype, device=self.device)

    def zeros(self, shape: tuple[int, ...]) -> Any:
        return self.torch.zeros(shape, dtype=self.dtype, device=self.device)

    @staticmethod
    def copy(a: Any) -> Any:
        return a.clone()

    def permuted_copy(self, x: Any, axes: tuple[int, ...]) -> Any:
        y = x.permute(*axes)
        out = self.torch.empty(y.shape, dtype=self.dtype, device=self.device)
        out.copy_(y)  # always a copy: the caller's tensor is never written
        return out

    def permuted(self, a: Any, axes: tuple[int, ...]) -> Any:
        return a.permute(*axes).contiguous()

    # -------------------------------------------------------- arithmetic
    def matmul(self, a: Any, b: Any, out: Any) -> None:
        self.torch.matmul(a, b, out=out)

    def spmm(self, op: Any, b: Any, out: Any) -> None:
        self.torch.mm(op, b, out=out)

    def addmm(self, base: Any, op: Any, b: Any, out: Any) -> None:
        self.torch.addmm(base, op, b, out=out)

    def add_flow_and_noise(
        self, x: Any, rel: Any, noise_op: Any, flow_op: Any, tmp: Any, tmp2: Any, left: bool
    ) -> None:
        """``x += rel N + x F`` as two fused ``addmm`` calls (``tmp2`` unused)."""
        addmm = self.torch.addmm
        if left:
            addmm(x, flow_op, x, out=tmp)  # x + F x
            addmm(tmp, noise_op, rel, out=x)  # ... + N rel
        else:
            addmm(x, x, flow_op, out=tmp)
            addmm(tmp, rel, noise_op, out=x)

    def gather_diff(self, state: Any, pairs: Any, out: Any) -> None:
        """``out[e] = state[snd[e]] - state[rcv[e]]`` as one sparse product ``D @ state``
        (faster in torch than two ``index_select`` calls and a subtraction)."""
        diff = pairs[2]
        rows = out.shape[0]
        self.torch.mm(diff, state.reshape(state.shape[0], -1), out=out.reshape(rows, -1))

    def multiply(self, a: Any, b: Any, out: Any) -> None:
        self.torch.mul(a, b, out=out)

    def einsum(self, spec: str, *ops: Any) -> Any:
        return self.torch.einsum(spec, *ops)

    @staticmethod
    def amax_abs(a: Any, axes: tuple[int, ...]) -> Any:
        return a.abs().amax(dim=axes)

    def copy_where(self, dst: Any, src: Any, mask: Any) -> None:
        src_t = src if self.native(src) else self.torch.as_tensor(src, dtype=dst.dtype)
        dst.copy_(self.torch.where(mask, src_t.to(dst.device), dst))

    @staticmethod
    def quiet() -> AbstractContextManager:
        return nullcontext()  # torch does not warn on overflow

    # ------------------------------------------------------------- noise
    def generator(self, seed: int) -> Any:
        """A ``torch.Generator`` on the device, seeded with ``seed``."""
        return self.torch.Generator(device=self.device).manual_seed(int(seed))

    def normal_(self, out: Any, gen: Any) -> None:
        out.normal_(generator=gen)


def make_ops(backend: str, dtype: Any, device: Any) -> NumpyOps | TorchOps:
    """The ops object of ``backend`` (``"numpy"`` or ``"torch"``)."""
    if backend == "numpy":
        if device not in (None, "cpu"):
            raise ValueError(
                f"backend='numpy' runs on the CPU only; device must be None or 'cpu', "
                f"found {device!r} (use backend='torch' for other devices)"
            )
        return NumpyOps(np.float64 if dtype is None else dtype)
    if backend == "torch":
        return TorchOps(dtype, device)
    raise ValueError(f"backend must be one of {BACKENDS}, found {backend!r}")
