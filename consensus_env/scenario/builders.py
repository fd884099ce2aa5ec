"""What a :class:`~consensus_env.scenario.spec.Scenario` builds: its graph, its noise
model, and the per-episode draws (``sigma`` and the initial state).

The noise model comes from the scenario's noise kind
(:data:`consensus_env.model.noise.NOISE_KINDS`), so a new kind needs no change here.
The :class:`Scenario` methods of the same names call these functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from consensus_env.model.network import Network, make_network
from consensus_env.model.noise import NOISE_KINDS, NoiseModel, NoiseSpecError

__all__ = ["build_network", "build_noise", "sample_initial_state", "sample_sigma"]


def build_network(sc: Any, rng: np.random.Generator | None = None) -> Network:
    """The communication graph; random topologies are seeded from ``rng``
    when ``resample_graph`` (else from ``graph_params["seed"]``).

    Raises
    ------
    ValueError
        ``resample_graph`` without ``rng``, or a graph that cannot be built
        (naming the scenario and the field).
    """
    params = dict(sc.graph_params)
    if sc.resample_graph:
        if rng is None:
            raise ValueError("resample_graph needs an rng to draw the graph from")
        params["seed"] = int(rng.integers(2**31 - 1))
    try:
        if sc.graph == "adjacency":
            return Network.from_adjacency(sc.adjacency, name=f"{sc.name} adjacency")
        return make_network(sc.graph, **params)
    except (TypeError, ValueError) as exc:
        field_name = "adjacency" if sc.graph == "adjacency" else "graph_params"
        raise ValueError(
            f"scenario {sc.name!r}: field {field_name!r}: cannot build the graph: {exc}"
        ) from None


def build_noise(sc: Any, network: Network | None = None) -> NoiseModel:
    """The noise model at the nominal ``sigma`` (per-link kinds need ``network``,
    built from the scenario when not given; a per-episode ``sigma`` enters the
    integrator as ``noise_scale``).

    Raises
    ------
    ValueError
        A field of the noise kind that does not fit the graph (naming the scenario).
    """
    try:
        return NOISE_KINDS[sc.noise].model(sc, lambda: network or sc.build_network())
    except NoiseSpecError as exc:
        raise ValueError(f"scenario {sc.name!r}: {exc}") from None


def sample_sigma(sc: Any, rng: np.random.Generator) -> float | None:
    """This episode's homogeneous ``sigma``, ``U[sigma_range]`` (``None`` when not randomised)."""
    if sc.sigma_range is None:
        return None
    lo, hi = sc.sigma_range
    return float(rng.uniform(lo, hi))


def sample_initial_state(sc: Any, rng: np.random.Generator) -> np.ndarray:
    """An initial state, shape (N, n): ``N(0, init_scale^2)``, ``U[-init_scale,
    init_scale]`` i.i.d., or a copy of ``init_state``."""
    shape = (sc.num_agents, sc.state_dim)
    if sc.init == "normal":
        return sc.init_scale * rng.standard_normal(shape)
    if sc.init == "uniform":
        return rng.uniform(-sc.init_scale, sc.init_scale, shape)
    state = np.asarray(sc.init_state, dtype=np.float64)
    if state.shape != shape:
        raise ValueError(f"init_state must have shape {shape}, found {state.shape}")
    return state.copy()
