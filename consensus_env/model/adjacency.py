"""Adjacency matrices given by the user: their conversion to CSR and their checks.

:meth:`~consensus_env.model.network.Network.from_adjacency` calls
:func:`csr_adjacency` and then :func:`check_adjacency`: a network needs a square,
real, finite, nonnegative, symmetric adjacency ``A`` with zero diagonal and at
least one edge, connected unless asked otherwise (``l_2(L) > 0`` iff the graph is
connected, section II of the paper).  The named topologies of
:mod:`consensus_env.model.topologies` that are built from their edges skip these
checks: they hold by construction.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["check_adjacency", "csr_adjacency"]


def csr_adjacency(adjacency: Any) -> sp.csr_matrix:
    """``adjacency`` (dense or sparse) as a float64 CSR matrix.

    Raises
    ------
    TypeError
        Complex or non-numeric entries.
    ValueError
        Ragged rows or a dense array that is not 2-D.
    """
    if sp.issparse(adjacency):
        if np.issubdtype(adjacency.dtype, np.complexfloating):
            raise TypeError("adjacency must be real; found complex weights")
        a = sp.csr_matrix(adjacency, dtype=np.float64)
    else:
        try:
            arr = np.asarray(adjacency)
        except ValueError:  # numpy's "inhomogeneous shape"
            raise ValueError(
                "adjacency must be a square 2-D numeric matrix; found rows of different lengths"
            ) from None
        if np.iscomplexobj(arr):
            raise TypeError("adjacency must be real; found complex weights")
        if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
            raise TypeError(f"adjacency must be a numeric matrix, found dtype {arr.dtype}")
        if arr.ndim != 2:
            raise ValueError(f"adjacency must be a square 2-D matrix, found shape {arr.shape}")
        a = sp.csr_matrix(arr.astype(np.float64))
    return a


def check_adjacency(a: sp.csr_matrix, allow_disconnected: bool) -> int:
    """Check the adjacency of :meth:`Network.from_adjacency` (zeros eliminated in place);
    return its number of connected components.

    Raises
    ------
    ValueError
        Not square, fewer than 2 nodes, NaN/inf, weights past the float range,
        negative weights, self-loops, asymmetric, no edges, or disconnected
        unless ``allow_disconnected``.
    """
    n_rows, n_cols = a.shape
    if n_rows != n_cols:
        raise ValueError(f"adjacency must be square, found shape {a.shape}")
    if n_rows < 2:
        raise ValueError(f"a network needs at least 2 agents, found {n_rows}")
    a.eliminate_zeros()
    data = a.data
    if not np.all(np.isfinite(data)):
        raise ValueError("adjacency contains NaN or inf entries")
    with np.errstate(over="ignore"):
        # Gershgorin: every Laplacian eigenvalue is <= 2 max_i d_i; past the
        # float range the spectrum would be inf or NaN.
        top = 2.0 * float(np.max(np.abs(a).sum(axis=1))) if a.nnz else 0.0
    if not np.isfinite(top):
        raise ValueError(
            "adjacency weights are too large: twice the largest weighted degree "
            f"(sum of a row, largest entry {float(np.max(np.abs(data))):.3g}) is past the "
            "float range, so the Laplacian spectrum cannot be computed; rescale the weights"
        )
    if np.any(data < 0):
        i, j = a.nonzero()
        bad = [(int(r), int(c)) for r, c, v in zip(i, j, data, strict=True) if v < 0][:5]
        raise ValueError(f"adjacency weights must be >= 0; negative entries at {bad}")
    diag = a.diagonal()
    if np.any(diag != 0):
        loops = np.flatnonzero(diag).tolist()[:10]
        raise ValueError(f"self-loops are not allowed; nonzero diagonal at nodes {loops}")
    asym = abs(a - a.T)
    if asym.nnz and asym.max() > 1e-12 * max(1.0, abs(a).max()):
        r, c = asym.nonzero()
        raise ValueError(
            "adjacency must be symmetric (undirected graph); found a_ij != a_ji at "
            f"(i, j) = ({int(r[0])}, {int(c[0])}); directed graphs are not supported"
        )
    if a.nnz == 0:
        raise ValueError("the graph has no edges")
    n_comp, labels = sp.csgraph.connected_components(a, directed=False)
    if n_comp > 1 and not allow_disconnected:
        comps = [np.flatnonzero(labels == c).tolist() for c in range(n_comp)]
        shown = ", ".join(str(c if len(c) <= 8 else [*c[:8], "..."]) for c in comps[:5])
        raise ValueError(
            f"the graph is disconnected: {n_comp} components {shown}"
            f"{' ...' if n_comp > 5 else ''}; consensus needs a connected graph "
            "(pass allow_disconnected=True to accept it anyway)"
        )
    return int(n_comp)
