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

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from consensus_env.constants import DENSE_SPECTRUM_LIMIT
from consensus_env.model.topologies import TOPOLOGIES, Links, check_topology_params

if TYPE_CHECKING:
    import networkx as nx
    import scipy.sparse as sp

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
        from consensus_env.model.adjacency import check_adjacency, csr_adjacency

        a = csr_adjacency(adjacency)
        n_comp = check_adjacency(a, allow_disconnected)
        coo = a.tocoo()
        return cls._from_channels(coo.row, coo.col, coo.data, a.shape[0], name, n_comp)

    @classmethod
    def _from_channels(
        cls,
        rows: np.ndarray,
        cols: np.ndarray,
        data: np.ndarray,
        n_rows: int,
        name: str,
        components: int,
    ) -> Network:
        """The network of the checked entries ``a[rows[e], cols[e]] = data[e]`` (no
        duplicates): channels sorted by receiver, then sender; ``components`` is
        its number of connected components."""
        order = np.lexsort((cols, rows))
        receivers = rows[order].astype(np.int64)
        senders = cols[order].astype(np.int64)
        weights = data[order].astype(np.float64)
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
        net._cache["components"] = int(components)
        return net

    @classmethod
    def _from_links(cls, built: Links, name: str) -> Network:
        """The unweighted network of a named topology's links (connected by construction)."""
        u, v = built.links[:, 0], built.links[:, 1]
        rows, cols = np.concatenate([u, v]), np.concatenate([v, u])
        return cls._from_channels(rows, cols, np.ones(rows.size), built.num_agents, name, 1)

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
        from consensus_env.model.topologies import networkx_adjacency

        adjacency, name = networkx_adjacency(graph, weight)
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
        if sparse is None:
            sparse = n > DENSE_SPECTRUM_LIMIT
        if sparse:
            import scipy.sparse as sp

            return sp.csr_matrix((self.weights, (self.receivers, self.senders)), shape=(n, n))
        a = np.zeros((n, n))
        a[self.receivers, self.senders] = self.weights  # one entry per channel
        return a

    def laplacian(self, *, sparse: bool | None = None) -> np.ndarray | sp.csr_matrix:
        """Laplacian ``L = D - A`` (section II); sparse by default above
        ``DENSE_SPECTRUM_LIMIT`` agents."""
        n = self.num_agents
        if sparse is None:
            sparse = n > DENSE_SPECTRUM_LIMIT
        if sparse:
            import scipy.sparse as sp

            return (sp.diags(self.degrees) - self.adjacency(sparse=True)).tocsr()
        return np.diag(self.degrees) - self.adjacency(sparse=False)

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
            from consensus_env.model.sparse_spectrum import sparse_extremes

            lam2, lam_n = sparse_extremes(self.laplacian(sparse=True).tocsc())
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
        import networkx as nx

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
            built = TOPOLOGIES[key](**params)
        except TypeError as exc:
            raise TypeError(f"bad parameters for topology {spec!r}: {exc}") from None
        label = ", ".join(f"{k}={v}" for k, v in params.items())
        if isinstance(built, Links):
            return Network._from_links(built, f"{key}({label})")
        built.name = f"{key}({label})"
        return Network.from_networkx(built, allow_disconnected=allow_disconnected)
    if params:
        raise TypeError(f"parameters {sorted(params)} only apply to named topologies")
    if spec is None or isinstance(spec, Mapping | bool | int | float | np.generic):
        raise TypeError(
            "spec must be a topology name, a networkx graph, a Network or an adjacency "
            f"matrix, found {type(spec).__name__} {spec!r}"
        )
    nx_module = sys.modules.get("networkx")  # a graph of networkx means networkx is loaded
    if nx_module is not None and isinstance(spec, nx_module.Graph):
        return Network.from_networkx(spec, allow_disconnected=allow_disconnected)
    return Network.from_adjacency(spec, allow_disconnected=allow_disconnected)
