"""Simulation: the one Euler-Maruyama integrator (``dynamics``), its array back ends
(``backends``) and sample Lyapunov exponents (``lyapunov``).  Reads the model only."""
