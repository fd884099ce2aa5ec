"""Array back ends of the integrator: numpy and torch ops (``ops``) and the numba kernels
(``numba_kernel``)."""
