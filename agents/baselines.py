"""Analytic and exact-optimal gain baselines, and exact expected returns.

Baselines (all :class:`~agents.base.GainPolicy` objects):

* :func:`k_star_policy` -- the paper's ``k* = N / (2 (N-1) sigma^2)``
  (remark after Corollary 4.1), at ``sigma_bar`` when channels differ
  (:func:`consensus_env.theory.k_star_sigma_bar`).
* :func:`small_gain_policy` -- a gain inside Theorem 3.2's range
  ``0 < k < N / ((N-1) sigma_bar^2)``: our documented choice is
  ``k = 1 / (2 sigma_bar^2)``, the midpoint of the N-independent sufficient
  range ``0 < k sigma_bar^2 < 1`` of the remark after Theorem 3.2 (it needs
  no knowledge of ``N`` or the graph).
* :func:`fixed_gain_policy` -- a user gain.
* :func:`exact_optimal_constant` / :func:`exact_optimal_schedule` /
  :func:`exact_optimal_agent_gains` -- the constant gain, the open-loop
  piecewise-constant schedule and the per-agent constant gains that maximise
  the *exact* expected return of the scenario (moment engine).
* :func:`oracle_k_star_policy` -- ``k*`` at the episode's true ``sigma``
  (an oracle for scenarios whose ``sigma`` is redrawn and unknown).

Exact expected return
---------------------
For the ``ms`` reward the return of an open-loop gain sequence ``k_1..k_K`` is

    E[R] = - sum_k E[ ||delta(t_k)||^2 + w ||avg x(t_k) - avg x(0)||^2 ] / ||delta(0)||^2
           - effort_weight sum_k effort(k_k),

and since the state is linear in ``x(0)`` given the noise, each term is a
linear functional of ``Q_0 = E[delta(0) delta(0)^T / ||delta(0)||^2]``.
:func:`exact_expected_return` runs the Euler-Maruyama moment recursion (EM)
of :class:`~consensus_env.exact.dense.MomentEngine` at the scenario's integration
step, from that ``Q_0`` (exact ``Pi / ((N-1) n)`` for i.i.d. normal initial
states by isotropy; an average over 4096 fixed samples otherwise): it is the
expectation of exactly what the environment computes.  It ignores the
divergence cut-off (negligible for stable gains) and is ``None`` for the
``log`` reward or a ``reward_clip``, which are not linear in the moments.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence

import numpy as np

from agents.base import AgentGains, ConstantGain, GainSchedule, OracleGain
from consensus_env.constants import TINY
from consensus_env.exact.dense import GainOptimum, MomentEngine, minimise_gains
from consensus_env.exact.returns import em_schedule_return
from consensus_env.exact.schedule_gradient import em_sequence_cost
from consensus_env.model.network import Network
from consensus_env.scenario.open_problem_fields import has_open_problem_fields
from consensus_env.scenario.returns import open_problem_expected_return
from consensus_env.scenario.spec import Scenario
from consensus_env.theory import k_star_sigma_bar

__all__ = [
    "exact_expected_return",
    "exact_optimal_agent_gains",
    "exact_optimal_constant",
    "exact_optimal_schedule",
    "fixed_gain_policy",
    "k_star_policy",
    "oracle_k_star_policy",
    "policy_expected_return",
    "small_gain_policy",
]


def _model(scenario: Scenario) -> tuple[Network, object]:
    if scenario.resample_graph:
        raise ValueError(
            f"scenario {scenario.name!r} redraws its graph each episode; analytic baselines "
            "need one fixed graph"
        )
    net = scenario.build_network()
    return net, scenario.build_noise(net).bind(net, scenario.state_dim)


def k_star_policy(scenario: Scenario, *, multi_agent: bool = False) -> ConstantGain:
    """``k*`` of the paper at the scenario's nominal ``sigma_bar``."""
    net, noise = _model(scenario)
    k = k_star_sigma_bar(net, noise, scenario.state_dim)
    return ConstantGain(scenario, k, multi_agent=multi_agent, name="k* (paper)")


def small_gain_policy(scenario: Scenario, *, multi_agent: bool = False) -> ConstantGain:
    """``k = 1 / (2 sigma_bar^2)``, inside Theorem 3.2's range (see the module docstring)."""
    _, noise = _model(scenario)
    if noise.sigma_bar == 0:
        raise ValueError("the small-gain choice 1/(2 sigma_bar^2) needs sigma_bar > 0")
    k = 1.0 / (2.0 * noise.sigma_bar**2)
    return ConstantGain(scenario, k, multi_agent=multi_agent, name="small-gain k=1/(2σ̄²)")


def fixed_gain_policy(
    scenario: Scenario, gain: float, *, multi_agent: bool = False
) -> ConstantGain:
    """A user-chosen constant gain, inside the scenario's gain range.

    Raises
    ------
    ValueError
        ``gain`` not finite or outside ``scenario.gain_range`` (the env would
        clip it, so the policy would run another gain than its label says).
    """
    if not np.isfinite(gain):
        raise ValueError(f"gain must be finite, found {gain}")
    lo, hi = scenario.gain_range
    if not lo <= gain <= hi:
        raise ValueError(
            f"gain must lie in the scenario's gain range [{lo:g}, {hi:g}] (gain_low, "
            f"gain_high), found {gain:g}"
        )
    return ConstantGain(scenario, float(gain), multi_agent=multi_agent, name=f"fixed k={gain:g}")


def oracle_k_star_policy(scenario: Scenario, *, multi_agent: bool = False) -> OracleGain:
    """``k* = N / (2 (N-1) sigma^2)`` at each episode's *true* ``sigma`` (oracle)."""
    n_agents = scenario.num_agents

    def rule(priv):
        sigma = np.maximum(np.asarray(priv["sigma"], dtype=np.float64), 1e-12)
        return n_agents / (2.0 * (n_agents - 1) * sigma**2)

    return OracleGain(scenario, rule, multi_agent=multi_agent, name="oracle k*(true σ)")


# ------------------------------------------------------------- exact costs
_ENGINES: dict[str, tuple[MomentEngine, np.ndarray]] = {}


def _engine(scenario: Scenario) -> tuple[MomentEngine, np.ndarray]:
    """The moment engine of the scenario and ``Q_0`` (cached per scenario)."""
    key = json.dumps(scenario.to_dict(), sort_keys=True, default=str)
    if key not in _ENGINES:
        _ENGINES[key] = _build_engine(scenario)
    return _ENGINES[key]


def _build_engine(scenario: Scenario) -> tuple[MomentEngine, np.ndarray]:
    net, noise = _model(scenario)
    eng = MomentEngine(net, noise, scenario.state_dim)
    n_agents, n = net.num_agents, scenario.state_dim
    if scenario.init == "normal":
        # Orthonormal basis of 1-perp (x) R^n: its empirical moment is Pi / d,
        # which is E[delta delta^T / ||delta||^2] for isotropic normal states.
        proj = np.eye(n_agents) - 1.0 / n_agents
        vecs = np.linalg.eigh(proj)[1][:, 1:]  # (N, N-1)
        batch = np.einsum("ik,ab->kbia", vecs, np.eye(n)).reshape(-1, n_agents, n)
    else:
        rng = np.random.default_rng(12345)
        samples = np.stack([scenario.sample_initial_state(rng) for _ in range(4096)])
        d = samples - samples.mean(axis=1, keepdims=True)
        norms = np.sqrt((d**2).sum(axis=(1, 2)))
        batch = samples / np.maximum(norms, TINY)[:, None, None]
    return eng, eng.initial_moment(batch)


def exact_expected_return(
    scenario: Scenario, schedule: Sequence[float] | np.ndarray
) -> float | None:
    """Exact expected episode return of an open-loop gain sequence.

    Parameters
    ----------
    scenario : Scenario
        The task (its ``ms`` reward, drift and effort weights, timing).
    schedule : array_like, shape (K,) or (K, N)
        Gain at each of the ``K = scenario.max_steps`` control steps (scalar
        ``K = k I_n`` or per agent).

    Returns
    -------
    float or None
        ``None`` where the return is not a linear functional of the second
        moments (``log`` reward or ``reward_clip`` set).
    """
    if scenario.reward != "ms" or scenario.reward_clip is not None:
        return None
    if has_open_problem_fields(scenario):  # their own exact recursions (or None)
        return open_problem_expected_return(scenario, schedule)
    ks = np.asarray(schedule, dtype=np.float64)
    if ks.shape[0] != scenario.max_steps:
        raise ValueError(f"schedule needs {scenario.max_steps} steps, found {ks.shape[0]}")
    eng, q = _engine(scenario)
    # the env's effort: squared gain of each step averaged over agents, summed in order
    per_step = np.mean((ks**2).reshape(ks.shape[0], -1), axis=1)
    effort = scenario.effort_weight * float(sum(per_step.tolist()))
    total = em_schedule_return(eng, q, scenario.drift_weight, scenario.dt, scenario.substeps, ks)
    return float(total) - effort


def policy_expected_return(scenario: Scenario, policy: object) -> float | None:
    """:func:`exact_expected_return` of an open-loop policy; ``None`` for closed-loop ones.

    The schedule is clipped to ``scenario.gain_range`` first: the env clips
    every action to its range, so the exact return is that of the gains the
    episodes actually apply (k* outside the range is played at the bound).
    """
    if not getattr(policy, "open_loop", False) or not hasattr(policy, "schedule"):
        return None
    lo, hi = scenario.gain_range
    schedule = np.clip(np.asarray(policy.schedule(scenario.max_steps), dtype=np.float64), lo, hi)
    return exact_expected_return(scenario, schedule)


def _exact_cost(scenario: Scenario, schedule: np.ndarray) -> float:
    """Minus the exact expected return (``1e300`` where it is infinite)."""
    r = exact_expected_return(scenario, schedule)
    if r is None:
        raise ValueError(
            f"scenario {scenario.name!r}: exact returns need the 'ms' reward without clipping"
        )
    return -r if np.isfinite(r) else 1e300


def _exact_cost_and_gradient(
    scenario: Scenario,
    expand: Callable[[np.ndarray], np.ndarray],
    reduce: Callable[[np.ndarray], np.ndarray],
) -> Callable[[np.ndarray], tuple[float, np.ndarray]] | None:
    """``x -> (_exact_cost, gradient)`` from the adjoint sweep of
    :func:`consensus_env.exact.schedule_gradient.em_sequence_cost` (``reduce`` maps a
    per-step gradient back to the variables); ``None`` where that route does
    not apply (open-problem fields, other rewards, past the dense limit)."""
    if scenario.reward != "ms" or scenario.reward_clip is not None:
        return None
    if has_open_problem_fields(scenario):
        return None
    eng, q = _engine(scenario)
    if not eng.dense:
        return None
    w_msd, w_drift = eng.readouts()
    weight = w_msd + scenario.drift_weight * w_drift

    def cost(x: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = em_sequence_cost(
            eng,
            q,
            weight,
            expand(np.asarray(x, dtype=np.float64)),
            scenario.dt,
            scenario.substeps,
            effort_weight=scenario.effort_weight,
        )
        if not np.isfinite(value):
            return 1e300, np.zeros(np.shape(x))
        return value, reduce(grad)

    return cost


def _optimise(
    scenario: Scenario,
    grid: int,
    expand: Callable[[np.ndarray], np.ndarray] | None,
    size: int,
    reduce: Callable[[np.ndarray], np.ndarray] | None = None,
) -> GainOptimum:
    """:func:`consensus_env.exact.dense.minimise_gains` of the exact expected return over
    the scenario's gain range: a constant gain (grid, then Brent to ``1e-4``), and
    with ``expand`` (optimisation variables -> per-step schedule) up to 60
    L-BFGS-B iterations from it, on the exact adjoint gradient where ``reduce``
    (the transpose of ``expand``) is given and the route applies, else on
    finite differences."""
    steps = scenario.max_steps
    vector = None if expand is None else lambda x: _exact_cost(scenario, expand(x))
    exact_grad = None
    if expand is not None and reduce is not None:
        exact_grad = _exact_cost_and_gradient(scenario, expand, reduce)
    return minimise_gains(
        lambda k: _exact_cost(scenario, np.full(steps, k)),
        scenario.gain_range,
        grid=grid,
        xatol=1e-4,
        vector_cost=exact_grad if exact_grad is not None else vector,
        vector_jac=exact_grad is not None,
        size=size,
        maxiter=60,
        fallback=False,
    )


def exact_optimal_constant(
    scenario: Scenario, *, multi_agent: bool = False, grid: int = 33
) -> ConstantGain:
    """The constant gain in the scenario's range maximising the exact expected return.

    A grid over the gain range, then a bounded scalar refinement around the best
    grid point.
    """
    best = _optimise(scenario, grid, None, 0)
    pol = ConstantGain(scenario, best.gain, multi_agent=multi_agent, name="exact-optimal constant")
    pol.exact_value = -best.value
    return pol


def exact_optimal_schedule(
    scenario: Scenario, *, segments: int = 10, multi_agent: bool = False
) -> GainSchedule:
    """The open-loop piecewise-constant schedule (``segments`` equal pieces)
    maximising the exact expected return (L-BFGS-B from the best constant)."""
    steps = scenario.max_steps
    segments = max(1, min(segments, steps))
    idx = np.minimum((np.arange(steps) * segments) // steps, segments - 1)
    best = _optimise(
        scenario,
        33,
        lambda ks: ks[idx],
        segments,
        lambda g: np.bincount(idx, weights=g, minlength=segments),
    )
    pol = GainSchedule(
        scenario, best.gain[idx], multi_agent=multi_agent, name="exact-optimal schedule"
    )
    pol.exact_value = -best.value
    return pol


def exact_optimal_agent_gains(scenario: Scenario) -> AgentGains:
    """Constant per-agent gains ``k_i`` maximising the exact expected return
    (L-BFGS-B from the best common gain; multi-agent env)."""
    steps, n_agents = scenario.max_steps, scenario.num_agents
    best = _optimise(
        scenario,
        33,
        lambda ks: np.broadcast_to(ks, (steps, n_agents)),
        n_agents,
        lambda g: g.sum(axis=0),
    )
    pol = AgentGains(scenario, best.gain, name="exact-optimal per-agent")
    pol.exact_value = -best.value
    return pol
