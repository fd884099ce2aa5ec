"""Gain policies: the protocol, the analytic and exact baselines, the adaptive policies
that estimate the noise online, the robust open-loop gains and the safety layer.

Every policy is importable from here::

    from agents import k_star_policy, AdaptiveKStar, SafetyLayer
"""

from __future__ import annotations

from agents.adaptive import (
    AdaptiveExact,
    AdaptiveKStar,
    EstimateFeedback,
    ExactAgentReturn,
    NoiseEstimator,
    estimator_moments,
)
from agents.base import (
    AgentGains,
    ConstantGain,
    GainPolicy,
    GainSchedule,
    Policy,
    SB3Policy,
    StepContext,
)
from agents.baselines import (
    exact_expected_return,
    exact_optimal_agent_gains,
    exact_optimal_constant,
    exact_optimal_schedule,
    fixed_gain_policy,
    k_star_policy,
    oracle_k_star_policy,
    policy_expected_return,
    small_gain_policy,
)
from agents.robust import averaged_return, exact_optimal_averaged_schedule
from agents.safety import SafetyLayer

__all__ = [
    "AdaptiveExact",
    "AdaptiveKStar",
    "AgentGains",
    "ConstantGain",
    "EstimateFeedback",
    "ExactAgentReturn",
    "GainPolicy",
    "GainSchedule",
    "NoiseEstimator",
    "Policy",
    "SB3Policy",
    "SafetyLayer",
    "StepContext",
    "averaged_return",
    "estimator_moments",
    "exact_expected_return",
    "exact_optimal_agent_gains",
    "exact_optimal_averaged_schedule",
    "exact_optimal_constant",
    "exact_optimal_schedule",
    "fixed_gain_policy",
    "k_star_policy",
    "oracle_k_star_policy",
    "policy_expected_return",
    "small_gain_policy",
]
