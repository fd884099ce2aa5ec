"""Every named numeric constant of the package, each named after what it bounds.

The environment ids live in :mod:`consensus_env.envs.registration`; the
choices of the scenario fields in :mod:`consensus_env.scenario.spec`.
"""

from __future__ import annotations

__all__ = [
    "DENSE_MOMENT_LIMIT",
    "DENSE_SPECTRUM_LIMIT",
    "FEATURE_LOG_CLIP",
    "FLOAT32_REWARD_BOUND",
    "GAIN_TUNING_ACTION_MODES",
    "GAIN_TUNING_MEASUREMENT_CLIP",
    "MATRIX_FREE_MOMENT_LIMIT",
    "NOISY_CONSENSUS_ACTION_MODES",
    "NOISY_CONSENSUS_MEASUREMENT_CLIP",
    "NOISY_CONSENSUS_REWARD_SCOPES",
    "SPECTRUM_LU_FILL",
    "SPECTRUM_MAXITER",
    "SPECTRUM_TOL",
    "TINY",
]

# ------------------------------------------------------------------ core
#: Largest ``N`` a named topology of :func:`~consensus_env.model.network.make_network`
#: builds (NetworkX takes ~8 s at 10^6 agents, minutes and gigabytes beyond); larger
#: graphs go in as a sparse adjacency matrix.
NAMED_TOPOLOGY_MAX_AGENTS = 10**6
#: Largest (expected) number of links a named topology builds (~15 s in NetworkX).
NAMED_TOPOLOGY_MAX_LINKS = 4 * 10**6
#: Largest number of agents ``N`` for which :class:`~consensus_env.model.network.Network`
#: builds dense ``A``/``L`` by default and computes the full spectrum (``eigh``).
DENSE_SPECTRUM_LIMIT = 2000
#: Restarts of each capped Lanczos run of the sparse spectrum (bounded work).
SPECTRUM_MAXITER = 10
#: Residual ``||L v - l v|| / (2 max_i d_i)`` a sparse eigenpair must reach to be reported.
SPECTRUM_TOL = 1e-8
#: Largest ``N x bandwidth`` (reverse Cuthill-McKee) for which the sparse spectrum
#: factorises ``L`` for shift-invert.
SPECTRUM_LU_FILL = 5 * 10**7
#: Largest ``(N n)^2`` for which :class:`~consensus_env.exact.dense.MomentEngine`
#: builds dense second-moment generators (``N n <= 50``).
DENSE_MOMENT_LIMIT = 2500
#: Largest ``(N n)^2`` the moment engine handles at all (matrix-free; ``N n <= 2000``).
MATRIX_FREE_MOMENT_LIMIT = 4_000_000
#: Floor under squared norms before divisions and logarithms.
TINY = 1e-300

# ------------------------------------------------------- both environments
#: Bound on the magnitude of rewards the SB3 adapters hand to torch (float32):
#: their squares and discounted sums over 10^4 steps stay below float32's 3.4e38.
FLOAT32_REWARD_BOUND = 1e15
#: Bound on the log-scale observation features (finite observation spaces).
FEATURE_LOG_CLIP = 50.0

# ------------------------------------------- consensus_env/GainTuning-v0
#: Action modes of the Gymnasium env and its vector twin.
GAIN_TUNING_ACTION_MODES = ("scalar", "matrix", "gain")
#: Bound on the normalised measurements of ``observation="measurements"``.
GAIN_TUNING_MEASUREMENT_CLIP = 1.0e3

# --------------------------------------- consensus_env/NoisyConsensus-v0
#: Action modes of the PettingZoo env (and the shared-policy VecEnv).
NOISY_CONSENSUS_ACTION_MODES = ("gain", "control")
#: Reward scopes of the PettingZoo env.
NOISY_CONSENSUS_REWARD_SCOPES = ("team", "local")
#: Default bound ``c`` on the normalised measurements in each agent's observation.
NOISY_CONSENSUS_MEASUREMENT_CLIP = 100.0
