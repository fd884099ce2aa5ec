"""The dense exact-moment API in one namespace.

The engine (:class:`~consensus_env.exact.engine.MomentEngine`, equations (M) and
(EM)) lives in :mod:`consensus_env.exact.engine`, its result types in
:mod:`consensus_env.exact.results`, the moment functions in
:mod:`consensus_env.exact.moments`, the one optimiser and its cost spec in
:mod:`consensus_env.exact.optimise`, and the exact-optimal gains by name in
:mod:`consensus_env.exact.optimal`; this module re-exports them.
"""

from __future__ import annotations

from consensus_env.exact.engine import INTERVAL_CACHE_BYTES, MomentEngine, cached_engine
from consensus_env.exact.moments import (
    consensus_value_error,
    em_second_moment,
    expected_cost,
    expected_disagreement,
    ms_decay_rate,
)
from consensus_env.exact.optimal import (
    ms_gain_threshold,
    optimal_agent_gains,
    optimal_constant_gain,
    optimal_schedule,
)
from consensus_env.exact.optimise import CostSpec, default_gain_bounds, minimise_gains
from consensus_env.exact.results import EMMoments, GainOptimum, MSStability
from consensus_env.model.gains import agent_gain_matrices

__all__ = [
    "INTERVAL_CACHE_BYTES",
    "CostSpec",
    "EMMoments",
    "GainOptimum",
    "MSStability",
    "MomentEngine",
    "agent_gain_matrices",
    "cached_engine",
    "consensus_value_error",
    "default_gain_bounds",
    "em_second_moment",
    "expected_cost",
    "expected_disagreement",
    "minimise_gains",
    "ms_decay_rate",
    "ms_gain_threshold",
    "optimal_agent_gains",
    "optimal_constant_gain",
    "optimal_schedule",
]
