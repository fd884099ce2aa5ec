"""consensus-env: multi-agent consensus with relative-state-dependent noise.

Simulator, theory toolkit and reinforcement-learning environments for the
model of Li, Wu and Zhang, "Multi-Agent Consensus With Relative-State-Dependent
Measurement Noises".  See ``DESIGN.md`` in the shared folder and README.md.
"""

from consensus_env.dynamics import (
    ConsensusSDE,
    IntervalResult,
    SimulationResult,
    disagreement,
    network_average,
    simulate,
)
from consensus_env.envs.parallel import make_parallel, parallel_env
from consensus_env.envs.registration import register_envs
from consensus_env.network import Network, make_network
from consensus_env.noise import (
    ChannelNoise,
    FunctionNoise,
    HomogeneousNoise,
    MatrixNoise,
    NoiseModel,
    gaussian_fading,
    log_quantizer,
)

__version__ = "0.1.0"

register_envs()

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
