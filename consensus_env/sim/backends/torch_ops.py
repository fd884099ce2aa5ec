"""The torch back end of the integrator: :class:`TorchOps` (CPU or CUDA, float32
or float64), an :class:`~consensus_env.sim.backends.protocol.Ops`.

torch is imported only when a torch back end is made, so ``import
consensus_env`` does not import it.
"""

from __future__ import annotations

import sys
import warnings
from contextlib import AbstractContextManager, nullcontext
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["TorchOps", "is_torch_tensor"]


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
    host_arrays = False
    native_generator = True
    compiled_interval_kernel = False
    supports_function_noise = False  # a numpy callable: host round trip per substep
    noise_kinds = frozenset({"scalar", "matrix", "function"})
    supports_gain_matrix = True
    supports_channel_weight = True
    batch_major = False  # its GEMMs are faster with the paths innermost
    scatter_by_index = True  # index_add_ beats its sparse CSR product
    generator_names = ("numpy.random.Generator", "torch.Generator")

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
        import scipy.sparse as sp  # the sparse layouts only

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

    def path_flags(self, rows: int) -> Any:
        """``rows`` true flags (paths alive) on the device."""
        return self.torch.ones(rows, dtype=self.torch.bool, device=self.device)

    def where_paths(self, mask: Any, a: Any, b: Any) -> Any:
        """Per path (leading axis): ``a`` where ``mask``, else ``b``."""
        return self.torch.where(mask[:, None, None], a, b)

    def path_summaries(self, x: Any) -> tuple[np.ndarray, np.ndarray]:
        """``||delta||^2`` and the network average of each path, in float64 on the
        device; only these summaries come to the host."""
        x = x.double()
        mean = x.mean(dim=-2, keepdim=True)
        return self.to_numpy(((x - mean) ** 2).sum(dim=(1, 2))), self.to_numpy(mean[:, 0, :])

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
    def generator(self, seq: np.random.SeedSequence) -> Any:
        """A ``torch.Generator`` on the device, seeded from ``seq`` (its first 63 bits)."""
        seed = int(seq.generate_state(1, np.uint64)[0] >> 1)
        return self.torch.Generator(device=self.device).manual_seed(seed)

    def is_native_generator(self, g: Any) -> bool:
        """Whether ``g`` is a ``torch.Generator`` (on this device's type, else an error)."""
        if not isinstance(g, self.torch.Generator):
            return False
        if g.device.type != self.device.type:
            raise ValueError(
                f"a torch.Generator on {g.device} cannot draw for the integrator on {self.device}"
            )
        return True

    def interval_kernel(self) -> Any:
        """No compiled kernel: the interval runs as the array loop."""
        raise NotImplementedError("backend='torch' has no compiled interval kernel")

    def normal_(self, out: Any, gen: Any) -> None:
        out.normal_(generator=gen)
