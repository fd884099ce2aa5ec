"""Exact second moments: the dense moment engine and exact optimiser (``dense``) and the
sparse Euler-Maruyama moments for large networks (``sparse``).  Reads the model only."""
