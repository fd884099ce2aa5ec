"""Array back ends of the integrator, re-exported from their modules.

:class:`~consensus_env.sim.backends.numpy_ops.NumpyOps` (the default),
:class:`~consensus_env.sim.backends.numpy_ops.NumbaOps` and
:class:`~consensus_env.sim.backends.torch_ops.TorchOps` implement the
:class:`~consensus_env.sim.backends.protocol.Ops` protocol; they differ only in
array calls -- allocation, ``matmul`` with an output buffer, gather,
sparse-times-dense, elementwise products -- never in the arithmetic.  The
Python array API standard (``array_api_compat``) would cover the elementwise
calls, but not the sparse scatter, the ``out=`` products the loop relies on, or
torch generators; hence this small shim.
"""

from __future__ import annotations

from consensus_env.sim.backends.numpy_ops import NumbaOps, NumpyOps
from consensus_env.sim.backends.protocol import Ops
from consensus_env.sim.backends.registry import BACKENDS, make_ops, resolve_backend
from consensus_env.sim.backends.torch_ops import TorchOps, is_torch_tensor

__all__ = [
    "BACKENDS",
    "NumbaOps",
    "NumpyOps",
    "Ops",
    "TorchOps",
    "is_torch_tensor",
    "make_ops",
    "resolve_backend",
]
