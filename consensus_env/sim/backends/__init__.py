"""Array back ends of the integrator behind one protocol (``protocol.Ops``):
numpy and numba (``numpy_ops``), torch (``torch_ops``), the compiled kernels
(``numba_kernel``), and the one resolver of ``backend=`` (``registry``)."""
