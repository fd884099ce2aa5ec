"""consensus-env: multi-agent consensus with relative-state-dependent noise.

Simulator, theory toolkit and reinforcement-learning environments for the
model of Li, Wu and Zhang, "Multi-Agent Consensus With Relative-State-Dependent
Measurement Noises".  docs/architecture.md says where each part lives.

Importing the package is light: it loads the simulator (numpy only) and
registers the Gymnasium ids (``consensus_env/GainTuning-v0``) with Gymnasium by
entry-point strings, so no env module is imported before ``gym.make``; it loads
neither scipy, NetworkX, numba, PettingZoo, stable-baselines3 nor torch.  Each is
imported by the code that needs it: scipy's sparse and linear-algebra modules
by the sparse layouts, the large-graph spectra and the exact and open-problem
solvers; NetworkX by the random and grid topologies and the graph adapters;
numba by the compiled back end; ``consensus_env.parallel_env`` and
``consensus_env.make_parallel`` import the PettingZoo env on first use.
"""

from __future__ import annotations

from consensus_env.envs.registration import register_envs
from consensus_env.lazy import lazy_exports
from consensus_env.model.network import Network, make_network
from consensus_env.model.noise import (
    ChannelNoise,
    FunctionNoise,
    HomogeneousNoise,
    MatrixNoise,
    NoiseModel,
    gaussian_fading,
    log_quantizer,
)
from consensus_env.sim.dynamics import (
    ConsensusSDE,
    IntervalResult,
    SimulationResult,
    disagreement,
    network_average,
    simulate,
)

__version__ = "0.1.0"

register_envs()

#: Names served on first access by the module that defines them (PEP 562): the
#: PettingZoo factories (and PettingZoo) are imported only when asked for.
_LAZY = {
    "make_parallel": "consensus_env.envs.parallel",
    "parallel_env": "consensus_env.envs.parallel",
}
__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

__all__ = [
    "ChannelNoise",
    "ConsensusSDE",
    "FunctionNoise",
    "HomogeneousNoise",
    "IntervalResult",
    "MatrixNoise",
    "Network",
    "NoiseModel",
    "SimulationResult",
    "disagreement",
    "gaussian_fading",
    "log_quantizer",
    "make_network",
    "make_parallel",
    "network_average",
    "parallel_env",
    "simulate",
]
