"""Baselines against the theory functions and the exact returns against Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import AgentGains, ConstantGain, GainSchedule, StepContext
from agents.baselines import (
    exact_expected_return,
    exact_optimal_constant,
    exact_optimal_schedule,
    fixed_gain_policy,
    k_star_policy,
    oracle_k_star_policy,
    small_gain_policy,
)
from consensus_env.scenario.spec import get_scenario
from consensus_env.theory import k_star, small_gain_condition
from training.evaluate import evaluate

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)


def test_k_star_and_small_gain_match_theory() -> None:
    sc = get_scenario("ring10")
    net = sc.build_network()
    noise = sc.build_noise(net)
    assert k_star_policy(sc).gain == pytest.approx(k_star(net, noise))
    sg = small_gain_policy(sc)
    assert sg.gain == pytest.approx(1 / (2 * 0.5**2))
    assert small_gain_condition(net, noise, sg.gain).holds
    # Heterogeneous channels: k* at sigma_bar, still inside Theorem 3.2's range.
    het = get_scenario("hetero_ring10")
    kb = k_star_policy(het, multi_agent=True).gain
    assert kb == pytest.approx(10 / (2 * 9 * 1.2**2))
    hnet = het.build_network()
    assert small_gain_condition(hnet, het.build_noise(hnet), kb).holds


def test_policies_map_gains_to_actions() -> None:
    sc = get_scenario("ring10")
    ctx = StepContext(step=np.zeros(3, dtype=int), privileged={"sigma": np.array([0.2, 0.5, 1.0])})
    a = fixed_gain_policy(sc, 2.0).act(np.zeros((3, 5)), ctx)
    np.testing.assert_allclose(sc.gain_from_action(a), 2.0, rtol=1e-6)
    oracle = oracle_k_star_policy(sc).gains(ctx)
    np.testing.assert_allclose(oracle, 10 / (2 * 9 * np.array([0.2, 0.5, 1.0]) ** 2))
    sched = GainSchedule(sc, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(sched.gains(StepContext(step=np.array([0, 2, 7]))), [1, 3, 3])
    # Matrix action mode: K = k I_n exactly.
    from consensus_env.envs.gain_tuning import gain_matrix_from_action

    mat = get_scenario("ring10", action_mode="matrix", state_dim=2)
    acts = fixed_gain_policy(mat, 2.0).act(np.zeros((3, 5)), ctx)
    expected = np.broadcast_to(2.0 * np.eye(2), (3, 2, 2))
    np.testing.assert_allclose(gain_matrix_from_action(mat, acts), expected, atol=1e-5)
    het = get_scenario("hetero_ring10")
    ag = AgentGains(het, np.linspace(0.1, 1.0, 10))
    acts = ag.act(np.zeros((2, 10, 4)), StepContext(step=np.zeros(2, dtype=int)))
    assert acts.shape == (2, 10, 1)
    with pytest.raises(ValueError, match="one gain per agent"):
        AgentGains(het, [1.0, 2.0])
    with pytest.raises(TypeError, match="closed loop"):
        oracle_k_star_policy(sc).schedule(3)


@pytest.mark.parametrize("name", ["ring10", "speed_vs_error", "hetero_ring10"])
def test_exact_return_matches_monte_carlo(name: str) -> None:
    """z-test: the moment engine's exact E[return] against CRN Monte Carlo of the env."""
    sc = get_scenario(name, **FAST)
    multi = sc.action_mode == "gain"
    if multi:
        pol = AgentGains(sc, np.linspace(0.3, 1.2, sc.num_agents))
    else:
        pol = ConstantGain(sc, 1.7)
    exact = exact_expected_return(sc, pol.schedule(sc.max_steps))
    rep = evaluate([pol], sc, episodes=3000, seed=0, multi_agent=multi)
    ret = rep.rollouts[pol.name].returns
    z = (ret.mean() - exact) / (ret.std(ddof=1) / np.sqrt(ret.size))
    assert abs(z) < 4.0, (ret.mean(), exact)
    # A wrong gain is detected by the same test.
    wrong = exact_expected_return(sc, pol.schedule(sc.max_steps) * 0.4)
    assert abs((ret.mean() - wrong) / (ret.std(ddof=1) / np.sqrt(ret.size))) > 4.0


def test_exact_optimisers_are_optimal() -> None:
    sc = get_scenario("speed_vs_error", **FAST)
    best = exact_optimal_constant(sc)
    steps = sc.max_steps
    for dk in (-0.05, 0.05):
        other = exact_expected_return(sc, np.full(steps, best.gain + dk))
        assert other <= best.exact_value + 1e-9
    sched = exact_optimal_schedule(sc, segments=4)
    assert sched.exact_value >= best.exact_value - 1e-9
    assert exact_expected_return(sc, sched.schedule(steps)) == pytest.approx(sched.exact_value)


def test_exact_return_not_defined_for_log_or_clip() -> None:
    sc = get_scenario("unknown_sigma")
    assert exact_expected_return(sc, np.ones(sc.max_steps)) is None
    clipped = get_scenario("ring10", reward_clip=1.0)
    assert exact_expected_return(clipped, np.ones(clipped.max_steps)) is None
    with pytest.raises(ValueError, match="schedule needs"):
        exact_expected_return(get_scenario("ring10"), np.ones(3))


def test_policy_exact_return_is_that_of_the_gains_the_env_applies() -> None:
    """k* above the gain range is played at the bound: its exact return is the bound's,
    and it agrees with the env's Monte Carlo (z-test)."""
    from agents.baselines import policy_expected_return

    sc = get_scenario("ring10", **FAST, gain_high=1.5)
    pol = k_star_policy(sc)
    assert pol.gain > sc.gain_range[1]
    exact = policy_expected_return(sc, pol)
    at_bound = exact_expected_return(sc, np.full(sc.max_steps, sc.gain_range[1]))
    assert exact == at_bound
    assert exact != exact_expected_return(sc, pol.schedule(sc.max_steps))
    rep = evaluate([pol], sc, episodes=2000, seed=0)
    ret = rep.rollouts[pol.name].returns
    assert abs((ret.mean() - exact) / (ret.std(ddof=1) / np.sqrt(ret.size))) < 4.0
