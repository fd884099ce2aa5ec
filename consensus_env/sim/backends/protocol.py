"""The ``Ops`` protocol: what an array back end of the integrator provides.

:class:`~consensus_env.sim.dynamics.ConsensusSDE` builds its operators once
with numpy/scipy and runs the Euler-Maruyama loop through an object of this
protocol.  A back end is one class that implements it plus one entry in
:data:`consensus_env.sim.backends.registry.BACKENDS`; the integrator reads the
declared capabilities below and never the back end's name.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["Ops"]


@runtime_checkable
class Ops(Protocol):
    """Array calls and declared capabilities of one back end.

    Capabilities (class attributes)
    -------------------------------
    name : str
        The ``backend=`` string that selects it (reported as ``sde.backend``).
    host_arrays : bool
        The loop's arrays are numpy arrays: numpy inputs need no copy, and
        tensors of other libraries are refused.
    native_generator : bool
        It draws with its own generators (:meth:`generator`) on its device;
        otherwise it draws with numpy generators.
    compiled_interval_kernel : bool
        An interval runs in one compiled call (:meth:`interval_kernel`) instead
        of the array loop.
    supports_function_noise : bool
        A numpy intensity callable runs on its arrays without host round trips.
    noise_kinds : frozenset of str
        The bound-noise kinds (``"scalar"``, ``"matrix"``, ``"function"``) it runs.
    supports_gain_matrix, supports_channel_weight : bool
        Whether it takes gain matrices and per-path channel weights.
    batch_major : bool
        Small graphs run batch-major with dense BLAS products; otherwise the
        agent-major layout is used on every graph.
    scatter_by_index : bool
        The split-form substep scatters by an indexed add (faster than a sparse
        product in that library).
    """

    name: ClassVar[str]
    host_arrays: ClassVar[bool]
    native_generator: ClassVar[bool]
    compiled_interval_kernel: ClassVar[bool]
    supports_function_noise: ClassVar[bool]
    noise_kinds: ClassVar[frozenset[str]]
    supports_gain_matrix: ClassVar[bool]
    supports_channel_weight: ClassVar[bool]
    batch_major: ClassVar[bool]
    scatter_by_index: ClassVar[bool]
    #: Generator types :meth:`is_native_generator` accepts, by name, for messages.
    generator_names: ClassVar[tuple[str, ...]]

    dtype: Any
    np_dtype: np.dtype
    device: Any

    # ------------------------------------------------------------ arrays
    def native(self, a: Any) -> bool: ...
    def check_device(self, name: str, a: Any) -> None: ...
    def from_numpy(self, a: np.ndarray, dtype: Any = None) -> Any: ...
    def to_numpy(self, a: Any) -> np.ndarray: ...
    def dense(self, a: np.ndarray) -> Any: ...
    def sparse(self, a: sp.spmatrix) -> Any: ...
    def index(self, idx: np.ndarray) -> Any: ...
    def empty(self, shape: tuple[int, ...]) -> Any: ...
    def zeros(self, shape: tuple[int, ...]) -> Any: ...
    def copy(self, a: Any) -> Any: ...
    def permuted_copy(self, x: Any, axes: tuple[int, ...]) -> Any: ...
    def permuted(self, a: Any, axes: tuple[int, ...]) -> Any: ...
    def path_flags(self, rows: int) -> Any: ...
    def where_paths(self, mask: Any, a: Any, b: Any) -> Any: ...
    def path_summaries(self, x: Any) -> tuple[np.ndarray, np.ndarray]: ...

    # -------------------------------------------------------- arithmetic
    def matmul(self, a: Any, b: Any, out: Any) -> None: ...
    def spmm(self, op: Any, b: Any, out: Any) -> None: ...
    def addmm(self, base: Any, op: Any, b: Any, out: Any) -> None: ...
    def add_flow_and_noise(
        self, x: Any, rel: Any, noise_op: Any, flow_op: Any, tmp: Any, tmp2: Any, left: bool
    ) -> None: ...
    def gather_diff(self, state: Any, pairs: Any, out: Any) -> None: ...
    def multiply(self, a: Any, b: Any, out: Any) -> None: ...
    def einsum(self, spec: str, *ops: Any) -> Any: ...
    def amax_abs(self, a: Any, axes: tuple[int, ...]) -> Any: ...
    def copy_where(self, dst: Any, src: Any, mask: Any) -> None: ...
    def quiet(self) -> AbstractContextManager: ...

    # ------------------------------------------------------------- noise
    def generator(self, seq: np.random.SeedSequence) -> Any: ...
    def is_native_generator(self, g: Any) -> bool: ...
    def normal_(self, out: Any, gen: Any) -> None: ...
    def interval_kernel(self) -> Any: ...
