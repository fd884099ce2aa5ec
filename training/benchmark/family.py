"""A seeded family of random heterogeneous consensus scenarios.

Draw ``i`` of split ``s`` (``"train"`` or ``"heldout"``) of family seed ``f``
comes from its own generator ``numpy.random.default_rng([f, code(s), i])``:
a draw never depends on how many others are made, and the two splits never
share a stream.  Each draw is an ordinary :class:`~consensus_env.scenario.spec.Scenario`
(built and validated by the scenario machinery):

Graph
    The kind cycles with ``i`` through :data:`GRAPH_KINDS`, so every few
    draws cover all of them; ``N`` is uniform on ``[N_MIN, N_MAX]``.

    * ``erdos_renyi``: ``G(N, p)`` with ``p = c ln N / N``, ``c ~ U[1.2, 2.5]``
      (capped at 0.9), the named topology of :mod:`consensus_env.model.network`
      with its seed; a disconnected draw is redrawn with the next seed.
    * ``watts_strogatz``: ``k = 2`` or ``4`` ring neighbours, rewiring
      ``p ~ U[0.1, 0.5]`` (NetworkX's connected variant).
    * ``grid``: ``rows x cols`` with ``2 <= rows <= cols`` and ``6 <= rows
      cols <= 16`` (``N`` is then the product).
    * ``random_geometric``: ``N`` points uniform in the unit square, linked
      within radius ``r = sqrt(c ln N / (pi N))``, ``c ~ U[1.5, 3]``,
      redrawn until connected; stored as an explicit ``adjacency``.
    * ``random_tree``: a uniformly random labelled tree (Pruefer sequence),
      stored as an explicit ``adjacency``.

Noise (``noise="channel"``, independent channels)
    Every link's ``sigma`` is drawn log-uniform on :data:`SIGMA_RANGE`
    (``[0.15, 0.6]``); then ``1`` to ``3`` links (at most a quarter of them)
    are made very noisy, ``sigma`` log-uniform on :data:`NOISY_SIGMA_RANGE`
    (``[0.9, 1.5]``).  ``sigma_links`` lists every link, so the scenario
    file states the whole noise model.

Task
    Per-agent gains (``action_mode="gain"``) on ``[0.05, 8]`` with the log
    mapping, as the heterogeneous presets; the ``ms`` reward (exact returns
    exist); horizon 5, control interval 0.1, 10 substeps, normal initial
    states.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from consensus_env.scenario.spec import Scenario

__all__ = [
    "GRAPH_KINDS",
    "NOISY_SIGMA_RANGE",
    "N_MAX",
    "N_MIN",
    "SIGMA_RANGE",
    "SPLITS",
    "Draw",
    "describe",
    "draw_scenario",
    "draw_split",
]

#: Graph kinds, in the order draws cycle through them.
GRAPH_KINDS = ("erdos_renyi", "random_geometric", "watts_strogatz", "random_tree", "grid")
#: Range of the number of agents.
N_MIN, N_MAX = 6, 16
#: Log-uniform range of an ordinary link's ``sigma``.
SIGMA_RANGE = (0.15, 0.6)
#: Log-uniform range of a very noisy link's ``sigma``.
NOISY_SIGMA_RANGE = (0.9, 1.5)
#: The splits and their stream codes.
SPLITS = {"train": 0, "heldout": 1}
#: Gain range (log mapping), as the heterogeneous presets.
GAIN_RANGE = (0.05, 8.0)
_GRID_SHAPES = tuple((r, c) for r in range(2, 5) for c in range(r, 9) if N_MIN <= r * c <= N_MAX)
_MAX_TRIES = 200


@dataclass(frozen=True)
class Draw:
    """One scenario of the family.

    Attributes
    ----------
    split : str
        ``"train"`` or ``"heldout"``.
    index : int
        Index within the split.
    kind : str
        Graph kind (:data:`GRAPH_KINDS`).
    scenario : Scenario
        The scenario (validated).
    noisy_links : tuple of (int, int)
        The links made very noisy.
    """

    split: str
    index: int
    kind: str
    scenario: Scenario
    noisy_links: tuple[tuple[int, int], ...]

    @property
    def name(self) -> str:
        """The scenario's name (one path component)."""
        return self.scenario.name


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, found {value!r}")
    return int(value)


def _log_uniform(rng: np.random.Generator, lo: float, hi: float, size: int) -> np.ndarray:
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size))


def _graph(kind: str, rng: np.random.Generator) -> dict[str, Any]:
    """Scenario graph fields of one draw (connected)."""
    if kind == "grid":
        rows, cols = _GRID_SHAPES[int(rng.integers(len(_GRID_SHAPES)))]
        fields = {"graph": "grid", "graph_params": {"rows": rows, "cols": cols}}
        return fields
    n = int(rng.integers(N_MIN, N_MAX + 1))
    if kind == "random_tree":
        g = nx.random_labeled_tree(n, seed=int(rng.integers(2**31 - 1)))
        return _adjacency(g)
    if kind == "watts_strogatz":
        k = int(rng.choice([2, 4]))
        p = round(float(rng.uniform(0.1, 0.5)), 3)
        seed = int(rng.integers(2**31 - 1))
        params = {"num_agents": n, "k": k, "p": p, "seed": seed}
        return {"graph": kind, "graph_params": params}  # connected by construction
    for _ in range(_MAX_TRIES):
        seed = int(rng.integers(2**31 - 1))
        if kind == "erdos_renyi":
            p = round(min(0.9, float(rng.uniform(1.2, 2.5)) * math.log(n) / n), 4)
            g = nx.gnp_random_graph(n, p, seed=seed)
            if nx.is_connected(g):
                return {"graph": kind, "graph_params": {"num_agents": n, "p": p, "seed": seed}}
        elif kind == "random_geometric":
            radius = math.sqrt(float(rng.uniform(1.5, 3.0)) * math.log(n) / (math.pi * n))
            g = nx.random_geometric_graph(n, radius, seed=seed)
            if nx.is_connected(g):
                return _adjacency(g)
        else:
            raise ValueError(f"kind must be one of {GRAPH_KINDS}, found {kind!r}")
    raise RuntimeError(f"no connected {kind} graph in {_MAX_TRIES} tries")  # pragma: no cover


def _adjacency(g: nx.Graph) -> dict[str, Any]:
    a = nx.to_numpy_array(g, nodelist=sorted(g.nodes), dtype=float)
    return {"graph": "adjacency", "graph_params": {}, "adjacency": a.astype(int).tolist()}


def draw_scenario(index: int, *, split: str = "heldout", seed: int = 0) -> Draw:
    """Draw ``index`` of ``split`` of the family with seed ``seed`` (module docstring).

    Raises
    ------
    ValueError
        ``split`` not in :data:`SPLITS`; ``index`` or ``seed`` not an integer >= 0.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, found {split!r}")
    index = _check_int("index", index, 0)
    seed = _check_int("seed", seed, 0)
    rng = np.random.default_rng([seed, SPLITS[split], index])
    kind = GRAPH_KINDS[index % len(GRAPH_KINDS)]
    fields = _graph(kind, rng)
    base = Scenario(
        name="probe",
        noise="channel",
        action_mode="gain",
        gain_low=GAIN_RANGE[0],
        gain_high=GAIN_RANGE[1],
        gain_mapping="log",
        **fields,
    )
    net = base.build_network()
    if not net.is_connected:
        raise RuntimeError(f"draw {split}/{index} built a disconnected graph")  # pragma: no cover
    adj = np.asarray(net.adjacency(sparse=False)) > 0
    links = [tuple(map(int, e)) for e in np.argwhere(np.triu(adj, 1))]
    sig = _log_uniform(rng, *SIGMA_RANGE, len(links))
    n_noisy = int(min(rng.integers(1, 4), max(1, len(links) // 4)))
    noisy = np.sort(rng.choice(len(links), size=n_noisy, replace=False))
    sig[noisy] = _log_uniform(rng, *NOISY_SIGMA_RANGE, n_noisy)
    sigma_links = [[i, j, round(float(s), 4)] for (i, j), s in zip(links, sig, strict=True)]
    name = f"{split}{index:02d}-{kind}-N{net.num_agents}"
    sc = base.replace(name=name, sigma=sigma_links[0][2], sigma_links=sigma_links)
    return Draw(split, index, kind, sc, tuple(links[k] for k in noisy.tolist()))


def draw_split(count: int, *, split: str = "heldout", seed: int = 0, start: int = 0) -> list[Draw]:
    """Draws ``start .. start + count - 1`` of ``split`` (:func:`draw_scenario`)."""
    count = _check_int("count", count, 0)
    start = _check_int("start", start, 0)
    return [draw_scenario(start + i, split=split, seed=seed) for i in range(count)]


def describe(draws: Sequence[Draw]) -> list[dict[str, Any]]:
    """JSON-able summaries of draws (name, kind, N, links, sigma range, noisy links)."""
    out = []
    for d in draws:
        s = np.array([x[2] for x in d.scenario.sigma_links])
        out.append(
            {
                "name": d.name,
                "split": d.split,
                "index": d.index,
                "kind": d.kind,
                "num_agents": d.scenario.num_agents,
                "num_links": int(s.size),
                "sigma_min": float(s.min()),
                "sigma_max": float(s.max()),
                "noisy_links": [list(p) for p in d.noisy_links],
            }
        )
    return out
