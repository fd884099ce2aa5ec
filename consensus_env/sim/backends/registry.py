"""The one resolver of ``backend=``: names to :class:`~consensus_env.sim.backends.protocol.Ops`
classes.

Adding a back end is one class implementing the protocol and one entry in
:data:`BACKENDS`; nothing outside :mod:`consensus_env.sim.backends` tests the
name.
"""

from __future__ import annotations

from typing import Any

from consensus_env.sim.backends.numpy_ops import NumbaOps, NumpyOps
from consensus_env.sim.backends.protocol import Ops
from consensus_env.sim.backends.torch_ops import TorchOps

__all__ = ["BACKENDS", "backend_class", "make_ops", "resolve_backend"]

#: Back ends accepted by ``ConsensusSDE(backend=...)``, by name.
BACKENDS: dict[str, type[Ops]] = {
    NumpyOps.name: NumpyOps,
    TorchOps.name: TorchOps,
    NumbaOps.name: NumbaOps,
}


def backend_class(backend: Any) -> type[Ops]:
    """The :class:`Ops` class named by ``backend`` (its capabilities, without building it).

    Raises
    ------
    ValueError
        ``backend`` is not a key of :data:`BACKENDS`.
    """
    cls = BACKENDS.get(backend) if isinstance(backend, str) else None
    if cls is None:
        raise ValueError(f"backend must be one of {tuple(BACKENDS)}, found {backend!r}")
    return cls


def resolve_backend(backend: Any, dtype: Any = None, device: Any = None) -> Ops:
    """The ops object of ``backend`` in ``dtype`` on ``device`` (checked by the class)."""
    return backend_class(backend)(dtype, device)


#: The former name of :func:`resolve_backend`.
make_ops = resolve_backend
