"""Communication graphs: Laplacian, directed measurement channels and spectrum.

The paper (section II) models the information flow as an undirected graph
``G = {V, A}`` with 0-1 adjacency ``a_ij`` (``a_ij = 1`` when agent ``i``
receives information from agent ``j``), degrees ``deg_i = sum_j a_ij`` and
Laplacian ``L = D - A`` with eigenvalues ``0 = l_1 <= l_2 <= ... <= l_N``
(``l_2 > 0`` iff ``G`` is connected).

Each ordered pair ``(i, j)`` with ``a_ij > 0`` is a *directed measurement
channel*: agent ``i`` (the receiver) measures agent ``j`` (the sender) through
its own noisy channel ``y_ji``.  Channels are stored sorted by receiver, so the
channels of agent ``i`` are the contiguous slice
``channel_offsets[i]:channel_offsets[i + 1]`` (the per-agent observation
tables of the PettingZoo env rely on this).  Each
channel also knows its undirected link, which the symmetric Brownian coupling
of Assumption 4.1 (``w_ji = w_ij``) uses.

Positive weights other than 1 are accepted (the footnote of section II: the
results extend to nonnegative weights); ``is_unweighted`` tells theory code
whether the 0-1 assumption of the paper holds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import networkx as nx
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from consensus_env.constants import (
    DENSE_SPECTRUM_LIMIT,
    SPECTRUM_LU_FILL,
    SPECTRUM_MAXITER,
    SPECTRUM_TOL,
)
from consensus_env.model.topologies import TOPOLOGIES, check_topology_params

__all__ = [
    "TOPOLOGIES",
    "Network",
    "Spectrum",
    "check_topology_params",
    "make_network",
]


@dataclass(frozen=True)
class Spectrum:
    """Laplacian spectrum.

    Attributes
    ----------
    eigenvalues : ndarray, shape (N,) or None
        All eigenvalues in ascending order (``None`` above
        ``DENSE_SPECTRUM_LIMIT`` agents).
    lambda2 : float
        Algebraic connectivity ``l_2(L)``.
    lambdaN : float
        Largest eigenvalue ``l_N(L)``.
    phi : ndarray, shape (N, N-1) or None
        Orthonormal eigenvectors ``phi = [phi_2, ..., phi_N]`` of the nonzero
        eigenvalues (the disagreement basis of section III); ``None`` above
        ``DENSE_SPECTRUM_LIMIT``.  For a disconnected graph the columns span
        the complement of ``1`` but are not all eigenvectors of nonzero eigenvalues.
    computed : bool
        ``False`` when a sparse eigensolver did not converge within its
        iteration cap (see :meth:`Network.spectrum`); the value it could not
        certify is then ``nan``, never a guess.
    """

    eigenvalues: np.ndarray | None
    lambda2: float
    lambdaN: float
    phi: np.ndarray | None
    computed: bool = True


@dataclass(frozen=True, eq=False)
class Network:
    """An undirected weighted graph with its directed measurement channels.

    Build one with :meth:`from_adjacency`, :meth:`from_networkx` or
    :func:`make_network`; the constructor itself expects already validated
    arrays.

    Attributes
    ----------
    num_agents : int
        ``N``.
    receivers, senders : ndarray of int64, shape (E,)
        Channel ``e`` is agent ``receivers[e]`` measuring ``senders[e]``
        (``E = 2 * num_links``); sorted by receiver, then sender.
    weights : ndarray of float64, shape (E,)
        ``a_ij`` of each channel.
    links : ndarray of int64, shape (M, 2)
        Undirected links ``(i, j)`` with ``i < j``.
    channel_link : ndarray of int64, shape (E,)
        Index into ``links`` of each channel.
    channel_offsets : ndarray of int64, shape (N + 1,)
        Channels of agent ``i`` are ``channel_offsets[i]:channel_offsets[i+1]``.
    name : str
        Human-readable description.
    """

    num_agents: int
    receivers: np.ndarray
    senders: np.ndarray
    weights: np.ndarray
    links: np.ndarray
    channel_link: np.ndarray
    channel_offsets: np.ndarray
    name: str = "graph"
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ build
    @classmethod
    def from_adjacency(
        cls,
        adjacency: Any,
        *,
        allow_disconnected: bool = False,
        name: str = "adjacency",
    ) -> Network:
        """Build a network from a symmetric adjacency matrix (dense or sparse).

        Parameters
        ----------
        adjacency : array_like or scipy.sparse matrix, shape (N, N)
            ``a_ij >= 0``, symmetric, zero diagonal.
        allow_disconnected : bool
            Accept a disconnected graph (``l_2 = 0``; consensus is impossible,
            which is sometimes what one wants to show).
        name : str
            Description stored on the network.

        Raises
        ------
        ValueError
            Not square, fewer than 2 nodes, NaN/inf, negative weights,
            self-loops, asymmetric (directed) adjacency, no edges, or a
            disconnected graph (its components are named) unless allowed.
        """
        a = _csr_adjacency(adjacency)
        n_comp = _check_adjacency(a, allow_disconnected)
        n_rows = a.shape[0]
        coo = a.tocoo()
        order = np.lexsort((coo.col, coo.row))
        receivers = coo.row[order].astype(np.int64)
        senders = coo.col[order].astype(np.int64)
        weights = coo.data[order].astype(np.float64)
        lo = np.minimum(receivers, senders)
        hi = np.maximum(receivers, senders)
        link_keys, channel_link = np.unique(lo * n_rows + hi, return_inverse=True)
        links = np.stack([link_keys // n_rows, link_keys % n_rows], axis=1).astype(np.int64)
        offsets = np.zeros(n_rows + 1, dtype=np.int64)
        np.cumsum(np.bincount(receivers, minlength=n_rows), out=offsets[1:])
        net = cls(
            num_agents=n_rows,
            receivers=receivers,
            senders=senders,
            weights=weights,
            links=links,
            channel_link=channel_link.astype(np.int64),
            channel_offsets=offsets,
            name=name,
        )
        net._cache["components"] = int(n_comp)
        return net

    @classmethod
    def from_networkx(
        cls, graph: nx.Graph, *, allow_disconnected: bool = False, weight: str | None = None
    ) -> Network:
        """Build a network from an undirected :class:`networkx.Graph`.

        Nodes are relabelled ``0..N-1`` in ``graph.nodes`` order.  With
        ``weight=None`` every edge has ``a_ij = 1`` (the paper's setting);
        otherwise the named edge attribute is the weight.

        Raises
        ------
        TypeError
            Not a networkx graph.
        ValueError
            Directed or multi-graph, or any check of :meth:`from_adjacency`.
        """
        if not isinstance(graph, nx.Graph):
            raise TypeError(f"expected a networkx.Graph, found {type(graph).__name__}")
        if graph.is_directed():
            raise ValueError(
                "expected an undirected graph, found a directed one "
                f"({type(graph).__name__}); use graph.to_undirected() if that is intended"
            )
        if graph.is_multigraph():
            raise ValueError("multigraphs are not supported; expected a simple graph")
        if graph.number_of_nodes() < 2:
            raise ValueError(
                f"a network needs at least 2 agents, found a graph with "
                f"{graph.number_of_nodes()} nodes"
            )
        if weight is not None:
            for u, v, w in graph.edges(data=weight, default=1):
                if isinstance(w, bool) or not isinstance(
                    w, int | float | np.integer | np.floating
                ):
                    raise TypeError(
                        f"edge attribute {weight!r} must be a real number (the weight a_ij), "
                        f"found {w!r} on edge ({u!r}, {v!r})"
                    )
        adjacency = nx.to_scipy_sparse_array(graph, weight=weight, format="csr")
        name = graph.name or f"networkx graph ({graph.number_of_nodes()} nodes)"
        return cls.from_adjacency(adjacency, allow_disconnected=allow_disconnected, name=name)

    # ------------------------------------------------------------ properties
    @property
    def num_channels(self) -> int:
        """Number of directed measurement channels ``E``."""
        return int(self.receivers.shape[0])

    @property
    def num_links(self) -> int:
        """Number of undirected links ``M = E / 2``."""
        return int(self.links.shape[0])

    @cached_property
    def degrees(self) -> np.ndarray:
        """Weighted degrees ``deg_i = sum_j a_ij``, shape (N,)."""
        return np.bincount(self.receivers, weights=self.weights, minlength=self.num_agents)

    @property
    def max_degree(self) -> float:
        """Maximum (weighted) degree ``d(G)``."""
        return float(self.degrees.max())

    @cached_property
    def neighbor_counts(self) -> np.ndarray:
        """Number of neighbours ``|N_i|`` of each agent, shape (N,)."""
        return np.diff(self.channel_offsets)

    @property
    def is_unweighted(self) -> bool:
        """Whether every ``a_ij`` is 0 or 1, as the paper assumes."""
        return bool(np.all(self.weights == 1.0))

    @property
    def is_connected(self) -> bool:
        """Whether the graph is connected."""
        return self._cache.get("components", 1) == 1

    def adjacency(self, *, sparse: bool | None = None) -> np.ndarray | sp.csr_matrix:
        """Adjacency matrix ``A``; sparse by default above ``DENSE_SPECTRUM_LIMIT`` agents."""
        n = self.num_agents
        a = sp.csr_matrix((self.weights, (self.receivers, self.senders)), shape=(n, n))
        if sparse is None:
            sparse = n > DENSE_SPECTRUM_LIMIT
        return a if sparse else a.toarray()

    def laplacian(self, *, sparse: bool | None = None) -> np.ndarray | sp.csr_matrix:
        """Laplacian ``L = D - A`` (section II); sparse by default above
        ``DENSE_SPECTRUM_LIMIT`` agents."""
        n = self.num_agents
        a = self.adjacency(sparse=True)
        lap = (sp.diags(self.degrees) - a).tocsr()
        if sparse is None:
            sparse = n > DENSE_SPECTRUM_LIMIT
        return lap if sparse else lap.toarray()

    def spectrum(self) -> Spectrum:
        """Laplacian spectrum ``l_2``, ``l_N`` and the basis ``phi`` (cached).

        Dense ``eigh`` up to ``DENSE_SPECTRUM_LIMIT`` agents
        (:mod:`consensus_env.constants`).  Above it, no
        eigenvectors, and each of ``l_N`` and ``l_2`` from bounded work:

        1. Lanczos (``scipy.sparse.linalg.eigsh``) on ``L`` (for ``l_N``) or
           on ``l_N I - L`` restricted to ``1^perp`` (for ``l_2``), at most
           ``SPECTRUM_MAXITER`` restarts -- fast when the extreme
           eigenvalue is well separated (expanders, random graphs);
        2. for thin graphs (reverse Cuthill-McKee bandwidth ``b`` with
           ``N b <=`` ``SPECTRUM_LU_FILL``), first: shift-invert on a sparse LU factorisation
           (``scipy.sparse.linalg.splu``): ``(L - s I)^{-1}`` with ``s`` just
           above the Gershgorin bound ``2 max_i d_i`` for ``l_N``, and
           ``P (L + d I)^{-1} P`` with ``P`` the projector on ``1^perp`` and
           a tiny ``d > 0`` for ``l_2`` -- fast on long, thin graphs (rings,
           paths, grids), where Lanczos stalls on clustered eigenvalues
           (Lanczos is the fallback);
        3. an eigenvalue is reported only if its eigenvector's residual
           ``||L v - l v|| <= SPECTRUM_TOL * 2 max_i d_i``; otherwise it is
           ``nan`` and ``computed`` is ``False`` ("not computed").

        Rings of 10^5 agents take a few seconds.
        """
        if "spectrum" in self._cache:
            return self._cache["spectrum"]
        n = self.num_agents
        if n <= DENSE_SPECTRUM_LIMIT:
            vals, vecs = np.linalg.eigh(self.laplacian(sparse=False))
            vals = np.clip(vals, 0.0, None)
            vals[0] = 0.0
            phi = self._disagreement_basis(vals, vecs)
            spec = Spectrum(vals, float(vals[1]), float(vals[-1]), phi)
        else:
            lam2, lam_n = _sparse_extremes(self.laplacian(sparse=True).tocsc())
            ok = bool(np.isfinite(lam2) and np.isfinite(lam_n))
            spec = Spectrum(None, lam2, lam_n, None, computed=ok)
        self._cache["spectrum"] = spec
        return spec

    def _disagreement_basis(self, vals: np.ndarray, vecs: np.ndarray) -> np.ndarray:
        """Orthonormal basis of ``1^perp`` made of Laplacian eigenvectors."""
        n = self.num_agents
        ones = np.full(n, 1.0 / np.sqrt(n))
        if self.is_connected:
            phi = vecs[:, 1:].copy()
        else:
            # The null space is larger than span(1): rotate it so that 1/sqrt(N)
            # is the first null vector and keep the others.
            n0 = int(np.sum(vals < 1e-9 * max(1.0, vals[-1])))
            null = vecs[:, :n0]
            q, _ = np.linalg.qr(np.column_stack([ones, null]))
            phi = np.column_stack([q[:, 1:n0], vecs[:, n0:]])
        # Fix signs for reproducibility: the largest-magnitude entry is positive.
        idx = np.argmax(np.abs(phi), axis=0)
        signs = np.sign(phi[idx, np.arange(phi.shape[1])])
        signs[signs == 0] = 1.0
        return phi * signs

    def to_networkx(self) -> nx.Graph:
        """The graph as a :class:`networkx.Graph` (weights on attribute ``weight``)."""
        g = nx.Graph(name=self.name)
        g.add_nodes_from(range(self.num_agents))
        mask = self.receivers < self.senders
        for i, j, w in zip(
            self.receivers[mask], self.senders[mask], self.weights[mask], strict=True
        ):
            g.add_edge(int(i), int(j), weight=float(w))
        return g

    def channel_index(self, receiver: int, sender: int) -> int:
        """Index of the channel in which ``receiver`` measures ``sender``.

        Raises
        ------
        KeyError
            If the two agents are not neighbours.
        """
        lo, hi = self.channel_offsets[receiver], self.channel_offsets[receiver + 1]
        pos = lo + int(np.searchsorted(self.senders[lo:hi], sender))
        if pos >= hi or self.senders[pos] != sender:
            raise KeyError(f"agents {receiver} and {sender} are not neighbours")
        return pos

    def reverse_channels(self) -> np.ndarray:
        """Permutation ``r`` with channel ``r[e]`` = (sender, receiver) of channel ``e``."""
        if "reverse" not in self._cache:
            n = self.num_agents
            key = self.receivers * n + self.senders
            rkey = self.senders * n + self.receivers
            self._cache["reverse"] = np.searchsorted(key, rkey)
        return self._cache["reverse"]

    def __repr__(self) -> str:
        return (
            f"Network(name={self.name!r}, N={self.num_agents}, links={self.num_links}, "
            f"max_degree={self.max_degree:g})"
        )


# ------------------------------------------------------------ adjacency checks
def _csr_adjacency(adjacency: Any) -> sp.csr_matrix:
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


def _check_adjacency(a: sp.csr_matrix, allow_disconnected: bool) -> int:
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


def _eigsh_pair(op: Any, which: str, v0: np.ndarray) -> tuple[float, np.ndarray] | None:
    """One extreme eigenpair by capped Lanczos, or ``None`` if it did not converge."""
    try:
        vals, vecs = spla.eigsh(
            op, k=1, which=which, v0=v0, maxiter=SPECTRUM_MAXITER, tol=SPECTRUM_TOL
        )
    except spla.ArpackNoConvergence:
        return None
    return float(vals[0]), vecs[:, 0]


def _certified(lap: Any, lam: float, vec: np.ndarray, scale: float) -> bool:
    """Whether ``(lam, vec)`` is an eigenpair of ``lap`` to ``SPECTRUM_TOL * scale``."""
    norm = float(np.linalg.norm(vec))
    if not np.isfinite(lam) or norm == 0:
        return False
    res = float(np.linalg.norm(lap @ vec - lam * vec)) / norm
    return res <= SPECTRUM_TOL * scale * 10


def _thin(lap: Any) -> bool:
    """Whether a sparse LU of ``lap`` is cheap: reverse Cuthill-McKee bandwidth ``b``
    with ``N b <= SPECTRUM_LU_FILL`` (rings, paths, grids; not expanders)."""
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    perm = reverse_cuthill_mckee(lap.tocsr(), symmetric_mode=True)
    where = np.empty_like(perm)
    where[perm] = np.arange(perm.size)
    coo = lap.tocoo()
    band = int(np.abs(where[coo.row] - where[coo.col]).max(initial=0))
    return lap.shape[0] * max(band, 1) <= SPECTRUM_LU_FILL


def _sparse_extremes(lap: Any) -> tuple[float, float]:
    """``(l_2, l_N)`` of a sparse Laplacian by bounded work (see ``Network.spectrum``)."""
    n = lap.shape[0]
    bound = max(2.0 * float(lap.diagonal().max()), 1e-300)
    v0 = np.cos(np.arange(n) * 0.7 + 0.3)  # fixed start: reproducible
    ones = np.full(n, 1.0 / np.sqrt(n))
    eye = sp.identity(n, format="csc")
    thin = _thin(lap)

    def project(v: np.ndarray) -> np.ndarray:
        return v - ones * (ones @ v)

    def top_lanczos() -> float:
        got = _eigsh_pair(lap, "LA", v0)
        if got is not None and _certified(lap, got[0], got[1], bound):
            return got[0]
        return np.nan

    def top_shift_invert() -> float:
        shift = bound * (1.0 + 1e-6)
        try:
            lu = spla.splu((lap - shift * eye).tocsc())
        except RuntimeError:  # singular factor
            return np.nan
        op = spla.LinearOperator((n, n), matvec=lu.solve, dtype=np.float64)
        got = _eigsh_pair(op, "SA", v0)
        if got is not None and got[0] < 0:
            lam = shift + 1.0 / got[0]
            if _certified(lap, lam, got[1], bound):
                return lam
        return np.nan

    def second_lanczos(lam_n: float) -> float:
        if not np.isfinite(lam_n):
            return np.nan
        op = spla.LinearOperator(
            (n, n), matvec=lambda v: project(lam_n * project(v) - lap @ project(v)), dtype=float
        )
        got = _eigsh_pair(op, "LA", project(v0))
        if got is not None:
            lam = max(lam_n - got[0], 0.0)
            if _certified(lap, lam, project(got[1]), bound):
                return lam
        return np.nan

    def second_shift_invert() -> float:
        delta = bound * 1e-8
        try:
            lu = spla.splu((lap + delta * eye).tocsc())
        except RuntimeError:
            return np.nan
        op = spla.LinearOperator(
            (n, n), matvec=lambda v: project(lu.solve(project(v))), dtype=np.float64
        )
        got = _eigsh_pair(op, "LA", project(v0))
        if got is not None and got[0] > 0:
            lam = max(1.0 / got[0] - delta, 0.0)
            if _certified(lap, lam, project(got[1]), bound):
                return lam
        return np.nan

    # Thin graphs: shift-invert first (Lanczos stalls on their clustered
    # eigenvalues); others: Lanczos only (their LU would fill in).
    lam_n = top_shift_invert() if thin else np.nan
    if not np.isfinite(lam_n):
        lam_n = top_lanczos()
    lam2 = second_shift_invert() if thin else np.nan
    if not np.isfinite(lam2):
        lam2 = second_lanczos(lam_n)
    return float(lam2), float(lam_n)


def make_network(
    spec: str | nx.Graph | Network | np.ndarray | sp.spmatrix | Sequence[Sequence[float]],
    /,
    *,
    allow_disconnected: bool = False,
    **params: Any,
) -> Network:
    """Build a :class:`Network` from a name, a networkx graph or an adjacency matrix.

    Parameters
    ----------
    spec : str, networkx.Graph, Network or array_like
        A topology name from :data:`TOPOLOGIES` (``"ring"``, ``"path"``,
        ``"star"``, ``"complete"`` take ``num_agents``; ``"grid"`` takes
        ``rows``, ``cols`` and optional ``periodic``; ``"erdos_renyi"`` takes
        ``num_agents``, ``p``, ``seed``; ``"watts_strogatz"`` takes
        ``num_agents``, ``k``, ``p``, ``seed``; ``"random_regular"`` takes
        ``num_agents``, ``degree``, ``seed``), a graph, or an adjacency matrix.
    allow_disconnected : bool
        Accept a disconnected graph.
    **params
        Parameters of the named topology.

    Examples
    --------
    >>> make_network("ring", num_agents=10).spectrum().lambda2  # doctest: +ELLIPSIS
    0.38196...
    """
    if isinstance(spec, Network):
        if params:
            raise TypeError(f"unexpected parameters for an existing Network: {sorted(params)}")
        return spec
    if isinstance(spec, str):
        key = spec.lower().replace("-", "_")
        check_topology_params(spec, params)
        try:
            graph = TOPOLOGIES[key](**params)
        except TypeError as exc:
            raise TypeError(f"bad parameters for topology {spec!r}: {exc}") from None
        label = ", ".join(f"{k}={v}" for k, v in params.items())
        graph.name = f"{key}({label})"
        return Network.from_networkx(graph, allow_disconnected=allow_disconnected)
    if params:
        raise TypeError(f"parameters {sorted(params)} only apply to named topologies")
    if spec is None or isinstance(spec, Mapping | bool | int | float | np.generic):
        raise TypeError(
            "spec must be a topology name, a networkx graph, a Network or an adjacency "
            f"matrix, found {type(spec).__name__} {spec!r}"
        )
    if isinstance(spec, nx.Graph):
        return Network.from_networkx(spec, allow_disconnected=allow_disconnected)
    return Network.from_adjacency(spec, allow_disconnected=allow_disconnected)
