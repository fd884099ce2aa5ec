"""The rows of ``compare``: its scenarios, the baselines that apply, and the learner's env.

The scenarios (presets, also named by the letters of :data:`ALIASES`) and
their baselines are listed in :mod:`training.compare`; :func:`baselines` and
:func:`adaptive_baselines` pick them for a scenario, :func:`learner_env` the
env a learner trains on, and :func:`load_rl_policy` turns a saved SB3 model
into a policy of the same evaluation.
"""

from __future__ import annotations

from typing import Any

from agents.base import Policy
from agents.baselines import (
    exact_optimal_agent_gains,
    exact_optimal_constant,
    exact_optimal_schedule,
    k_star_policy,
    oracle_k_star_policy,
    small_gain_policy,
)
from agents.safety import SafetyLayer
from consensus_env.scenario.open_problem_fields import has_open_problem_fields
from consensus_env.scenario.returns import supports_exact_return
from consensus_env.scenario.spec import Scenario, resolve_scenario
from training.env_factory import ENV_IDS, GAIN_TUNING_ID, NOISY_CONSENSUS_ID, is_multi_agent
from training.learners.sb3_policy import load_rl_policy

__all__ = [
    "ALIASES",
    "EVAL_SEED",
    "adaptive_baselines",
    "baselines",
    "compare_scenario",
    "is_multi_agent",
    "learner_env",
    "load_rl_policy",
]

ALIASES = {"a": "ring10", "b": "hetero_ring10", "c": "unknown_sigma", "d": "speed_vs_error"}

#: Evaluation episodes are seeded from here on (training uses small seeds).
EVAL_SEED = 1_000_000


def compare_scenario(spec: Any) -> Scenario:
    """The scenario of ``compare``: a preset, its letter (:data:`ALIASES`), a
    :class:`Scenario`, a mapping or a file, resolved once."""
    if isinstance(spec, str) and spec in ALIASES:
        spec = ALIASES[spec]
    return resolve_scenario(spec)


def learner_env(sc: Scenario, env: str | None = None) -> str:
    """The env id the learner of ``compare`` trains on.

    Default: ``NoisyConsensus-v0`` (one shared policy per agent) for per-agent
    scenarios, ``GainTuning-v0`` (one central tuner) otherwise.  A per-agent
    scenario with ``action_mode="gain"`` may also be learned centrally on
    ``GainTuning-v0``: one policy sees the network-level features and outputs
    all ``N`` gains ``k_i = map(a_i)``; it is evaluated on the central env,
    whose episodes of a given seed are the per-agent env's (same initial
    states and Brownian increments), so its row is paired with every other.

    Raises
    ------
    ValueError
        Unknown env id; ``GainTuning-v0`` for ``action_mode="control"`` (no
        central counterpart); ``NoisyConsensus-v0`` for a scenario with one
        central gain (``action_mode`` ``"scalar"`` or ``"matrix"``).
    """
    multi = is_multi_agent(sc)
    if env is None:
        return NOISY_CONSENSUS_ID if multi else GAIN_TUNING_ID
    if env not in ENV_IDS:
        raise ValueError(f"env must be one of {sorted(ENV_IDS)}, found {env!r}")
    if env == GAIN_TUNING_ID and sc.action_mode == "control":
        raise ValueError(
            f"env {GAIN_TUNING_ID!r} cannot learn scenario {sc.name!r}: its action_mode "
            f"'control' (direct control inputs) exists on {NOISY_CONSENSUS_ID!r} only"
        )
    if env == NOISY_CONSENSUS_ID and not multi:
        raise ValueError(
            f"env {NOISY_CONSENSUS_ID!r} needs per-agent actions (action_mode 'gain' or "
            f"'control'); scenario {sc.name!r} has action_mode {sc.action_mode!r}, a central "
            f"gain: use {GAIN_TUNING_ID!r}"
        )
    return env


def baselines(sc: Scenario, *, segments: int = 10) -> list[Policy]:
    """The baselines that apply to ``sc`` (see the module docstring)."""
    multi = is_multi_agent(sc)
    out: list[Policy] = [k_star_policy(sc, multi_agent=multi)]
    exact = sc.reward == "ms" and sc.reward_clip is None and not sc.resample_graph
    if sc.sigma_range is not None:
        out.append(oracle_k_star_policy(sc, multi_agent=multi))
        if sc.reward == "ms" and sc.reward_clip is None and not multi:
            from agents.robust import exact_optimal_averaged_schedule

            out.extend(exact_optimal_averaged_schedule(sc, segments=segments))
    elif not multi:
        out.append(small_gain_policy(sc))
    if has_open_problem_fields(sc):  # exact returns of common gains only
        if supports_exact_return(sc):
            out.append(exact_optimal_constant(sc, multi_agent=multi))
            # schedules need one interval operator per distinct gain: not for link
            # failures, whose operators average over all 2^M link states
            if not multi and not sc.link_failure:
                out.append(exact_optimal_schedule(sc, segments=segments))
        return out
    if exact and sc.sigma_range is None:
        out.append(exact_optimal_constant(sc, multi_agent=multi))
        if multi:
            out.append(exact_optimal_agent_gains(sc))
        else:
            out.append(exact_optimal_schedule(sc, segments=segments))
    out.extend(adaptive_baselines(sc))
    return out


def adaptive_baselines(sc: Scenario) -> list[Policy]:
    """The adaptive baselines (estimate sigma online) that apply to ``sc``.

    Heterogeneous per-agent scenarios get ``adaptive k*`` at each agent's local
    estimate and the adaptive exact-optimal per-agent gains; scenarios with an
    unknown ``sigma`` get ``adaptive k*`` and the adaptive exact-optimal gain at
    the pooled estimate.  Both play behind the safety layer
    (:class:`~agents.safety.SafetyLayer`, ``"<name> + safety layer"``): alone,
    an estimate that is still poor on a noisy link sends rare episodes past the
    m.s. limit (on a 12-agent random geometric graph, adaptive k* alone lost
    9.1 to k* in the mean and the adaptive exact-optimal gains 7.8e10).  They
    are preceded by the certified adaptive ``k*``
    (:class:`~agents.adaptive_certified.CertifiedAdaptiveKStar`: it moves from
    the conservative ``k*`` only as the estimate's confidence allows, inside the
    closed-loop certificate) where it applies.  None where the estimator does
    not apply (symmetric coupling, nonlinear or matrix noise, redrawn graphs);
    a baseline the layer cannot certify is left out.
    """
    from agents.adaptive import AdaptiveExact, AdaptiveKStar
    from agents.adaptive_certified import CertifiedAdaptiveKStar

    multi = is_multi_agent(sc)
    hetero = multi and sc.noise == "channel"
    if not (hetero or sc.sigma_range is not None):
        return []
    scope = "local" if hetero else "central"
    out: list[Policy] = []
    try:
        out.append(CertifiedAdaptiveKStar(sc, multi_agent=multi, scope=scope))
    except ValueError:
        pass
    try:
        if multi:
            inner = [
                AdaptiveKStar(sc, multi_agent=True, scope=scope),
                AdaptiveExact(sc, multi_agent=True),
            ]
        else:
            inner = [AdaptiveKStar(sc), AdaptiveExact(sc)]
    except ValueError:
        return out
    for policy in inner:
        try:
            out.append(SafetyLayer(policy, sc, multi_agent=multi))
        except ValueError:
            pass
    return out
