"""The integrator's public names in one place (the import path other code uses).

The simulator is split by job: the SDE API :class:`ConsensusSDE`
(:mod:`consensus_env.sim.sde`), its argument checks
(:mod:`consensus_env.sim.contract`), the Euler-Maruyama loop
(:mod:`consensus_env.sim.euler`), the dense/sparse layouts
(:mod:`consensus_env.sim.layouts`), the random streams
(:mod:`consensus_env.sim.streams`), the Monte Carlo driver :func:`simulate`
(:mod:`consensus_env.sim.driver`) and the result types
(:mod:`consensus_env.sim.results`); the array back ends live in
:mod:`consensus_env.sim.backends`.  This module re-exports them.
"""

from __future__ import annotations

from consensus_env.sim.driver import MAX_SIMULATION_STEPS, simulate
from consensus_env.sim.layouts import DENSE_AGENTS
from consensus_env.sim.results import (
    IntervalResult,
    SimulationResult,
    disagreement,
    network_average,
)
from consensus_env.sim.sde import ConsensusSDE, GainLike
from consensus_env.sim.streams import CHUNK_NORMALS

__all__ = [
    "CHUNK_NORMALS",
    "DENSE_AGENTS",
    "MAX_SIMULATION_STEPS",
    "ConsensusSDE",
    "GainLike",
    "IntervalResult",
    "SimulationResult",
    "disagreement",
    "network_average",
    "simulate",
]
