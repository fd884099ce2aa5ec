"""Simulation: the one Euler-Maruyama integrator, split by job -- the SDE API
(``sde``), its argument checks (``contract``), the loop (``euler``), the layouts
(``layouts``), the random streams (``streams``), the Monte Carlo driver
(``driver``), the results (``results``), all re-exported by ``dynamics`` -- its
array back ends behind one protocol (``backends``) and sample Lyapunov exponents
(``lyapunov``).  Reads the model only."""
