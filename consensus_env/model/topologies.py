"""Named topologies: the graph builders of :func:`~consensus_env.model.network.make_network`.

Each entry of :data:`TOPOLOGIES` builds a graph from its parameters: ``ring``,
``path``, ``star`` and ``complete`` as their :class:`Links` (NetworkX's
``cycle_graph``, ``path_graph``, ``star_graph`` and ``complete_graph`` edge sets,
built with numpy, so that the default scenario loads no NetworkX), the others
as a :class:`networkx.Graph` (NetworkX is imported on first use).  Each checks
its values (sizes at most
:data:`~consensus_env.constants.NAMED_TOPOLOGY_MAX_AGENTS` agents and
:data:`~consensus_env.constants.NAMED_TOPOLOGY_MAX_LINKS` links, probabilities in
``[0, 1]``, integer seeds); :func:`check_topology_params` checks their names.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from consensus_env.constants import NAMED_TOPOLOGY_MAX_AGENTS, NAMED_TOPOLOGY_MAX_LINKS

if TYPE_CHECKING:
    import networkx as nx

__all__ = ["TOPOLOGIES", "Links", "check_topology_params", "networkx_adjacency"]


class Links(NamedTuple):
    """An unweighted connected graph as its undirected links.

    Attributes
    ----------
    num_agents : int
        ``N``.
    links : ndarray of int64, shape (M, 2)
        Each undirected link ``{i, j}`` once (``a_ij = a_ji = 1``), no self-loops.
    """

    num_agents: int
    links: np.ndarray


def _nx() -> Any:
    """NetworkX, imported on first use (about a quarter of a second)."""
    import networkx

    return networkx


#: Real scalar types accepted as numbers (bool excluded separately).
_REAL = (int, float, np.integer, np.floating)


def _int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, found {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, found {value}")
    return int(value)


def _agents(name: str, value: Any, minimum: int) -> int:
    """A graph size: an integer in ``[minimum, NAMED_TOPOLOGY_MAX_AGENTS]``."""
    n = _int(name, value, minimum)
    if n > NAMED_TOPOLOGY_MAX_AGENTS:
        raise ValueError(
            f"{name} must be <= {NAMED_TOPOLOGY_MAX_AGENTS} for a named topology (NetworkX "
            f"builds larger graphs in minutes and gigabytes), found {n}; pass a sparse "
            "adjacency matrix instead"
        )
    return n


def _links(topology: str, expected: float) -> None:
    """Refuse a named topology with more than ``NAMED_TOPOLOGY_MAX_LINKS`` (expected) links."""
    if expected > NAMED_TOPOLOGY_MAX_LINKS:
        raise ValueError(
            f"{topology} would have {expected:.3g} links, more than "
            f"{NAMED_TOPOLOGY_MAX_LINKS} for a named topology (NetworkX builds them in "
            "minutes and gigabytes); pass a sparse adjacency matrix instead"
        )


def _prob(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, _REAL):
        raise TypeError(f"{name} must be a probability in [0, 1], found {value!r}")
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], found {value!r}")
    return v


def _seed(value: Any) -> int | None:
    """A graph seed: ``None`` (fresh entropy) or an integer (NetworkX's own check
    says only that the value "cannot be used to generate a random.Random")."""
    if value is None:
        return None
    return _int("seed", value, 0)


def _bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be True or False, found {value!r}")
    return bool(value)


def _ring(num_agents: int) -> Links:
    """``cycle_graph(N)``: links ``{i, i + 1 mod N}``."""
    n = _agents("num_agents", num_agents, 3)
    i = np.arange(n, dtype=np.int64)
    return Links(n, np.stack([i, (i + 1) % n], axis=1))


def _path(num_agents: int) -> Links:
    """``path_graph(N)``: links ``{i, i + 1}``, ``i < N - 1``."""
    n = _agents("num_agents", num_agents, 2)
    i = np.arange(n - 1, dtype=np.int64)
    return Links(n, np.stack([i, i + 1], axis=1))


def _star(num_agents: int) -> Links:
    """``star_graph(N - 1)``: hub 0, links ``{0, j}``, ``j = 1..N-1``."""
    n = _agents("num_agents", num_agents, 2)
    j = np.arange(1, n, dtype=np.int64)
    return Links(n, np.stack([np.zeros_like(j), j], axis=1))


def _complete(num_agents: int) -> Links:
    """``complete_graph(N)``: every link ``{i, j}``, ``i < j``."""
    n = _agents("num_agents", num_agents, 2)
    _links("complete", n * (n - 1) / 2)
    i, j = np.triu_indices(n, k=1)
    return Links(n, np.stack([i, j], axis=1).astype(np.int64))


def _grid(rows: int, cols: int, periodic: bool = False) -> nx.Graph:
    r, c = _int("rows", rows, 1), _int("cols", cols, 1)
    _agents("rows * cols", r * c, 1)
    nx = _nx()
    g = nx.grid_2d_graph(r, c, periodic=_bool("periodic", periodic))
    return nx.convert_node_labels_to_integers(g, ordering="sorted")


def _erdos_renyi(num_agents: int, p: float, seed: int | None = None) -> nx.Graph:
    n = _agents("num_agents", num_agents, 2)
    prob = _prob("p", p)
    _links("erdos_renyi", prob * n * (n - 1) / 2)
    return _nx().gnp_random_graph(n, prob, seed=_seed(seed))


def _watts_strogatz(num_agents: int, k: int, p: float, seed: int | None = None) -> nx.Graph:
    n = _agents("num_agents", num_agents, 3)
    kk = _int("k", k, 2)
    if kk >= n:
        raise ValueError(f"watts_strogatz needs k < num_agents, found k={kk}, N={n}")
    if kk % 2:
        # NetworkX joins k // 2 neighbours on each side: an odd k is silently k - 1.
        raise ValueError(
            f"watts_strogatz needs an even k (k / 2 ring neighbours on each side), found k={kk}"
        )
    _links("watts_strogatz", n * kk / 2)
    prob, sd = _prob("p", p), _seed(seed)
    return _nx().connected_watts_strogatz_graph(n, kk, prob, tries=200, seed=sd)


def _random_regular(num_agents: int, degree: int, seed: int | None = None) -> nx.Graph:
    n = _agents("num_agents", num_agents, 2)
    d = _int("degree", degree, 1)
    if d >= n or (n * d) % 2:
        raise ValueError(
            f"random_regular needs degree < num_agents and num_agents*degree even, "
            f"found degree={d}, N={n}"
        )
    _links("random_regular", n * d / 2)
    return _nx().random_regular_graph(d, n, seed=_seed(seed))


#: Named topologies accepted by :func:`make_network` and their builders.
TOPOLOGIES = {
    "ring": _ring,
    "path": _path,
    "star": _star,
    "complete": _complete,
    "grid": _grid,
    "erdos_renyi": _erdos_renyi,
    "watts_strogatz": _watts_strogatz,
    "random_regular": _random_regular,
}


def check_topology_params(topology: str, params: Mapping[str, Any], *, what: str = "") -> None:
    """Check that ``params`` are the parameter names of the named ``topology``.

    Only the names are checked here (missing required ones, unknown ones);
    the values are checked when the graph is built.  ``what`` prefixes the
    message (e.g. ``"scenario field 'graph_params': "``).

    Raises
    ------
    ValueError
        ``topology`` is not in :data:`TOPOLOGIES`.
    TypeError
        A required parameter is missing or an unknown one is given.
    """
    key = topology.lower().replace("-", "_") if isinstance(topology, str) else topology
    if key not in TOPOLOGIES:
        known = sorted(TOPOLOGIES)
        raise ValueError(f"{what}unknown topology {topology!r}; expected one of {known}")
    sig = inspect.signature(TOPOLOGIES[key])
    names = list(sig.parameters)
    required = [n for n, p in sig.parameters.items() if p.default is inspect.Parameter.empty]
    missing = [n for n in required if n not in params]
    unknown = sorted(str(k) for k in params if k not in names)
    if missing or unknown:
        problems = ([f"missing {missing}"] if missing else []) + (
            [f"unknown {unknown}"] if unknown else []
        )
        raise TypeError(
            f"{what}topology {key!r} takes parameters {names} (required: {required}); found "
            f"{sorted(str(k) for k in params)}: {', '.join(problems)}"
        )


def networkx_adjacency(graph: nx.Graph, weight: str | None) -> tuple[Any, str]:
    """The CSR adjacency and the name of an undirected :class:`networkx.Graph`.

    Nodes are numbered ``0..N-1`` in ``graph.nodes`` order; with ``weight=None``
    every edge has ``a_ij = 1``, otherwise the named edge attribute is ``a_ij``.

    Raises
    ------
    TypeError
        Not a networkx graph, or a weight that is not a real number.
    ValueError
        Directed or multi-graph, or fewer than 2 nodes.
    """
    nx = _nx()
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
            if isinstance(w, bool) or not isinstance(w, _REAL):
                raise TypeError(
                    f"edge attribute {weight!r} must be a real number (the weight a_ij), "
                    f"found {w!r} on edge ({u!r}, {v!r})"
                )
    adjacency = nx.to_scipy_sparse_array(graph, weight=weight, format="csr")
    name = graph.name or f"networkx graph ({graph.number_of_nodes()} nodes)"
    return adjacency, name
