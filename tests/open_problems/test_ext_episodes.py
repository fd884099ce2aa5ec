"""The open-problem scenario fields in the environments: exact moments vs episodes."""

import math

import gymnasium as gym
import numpy as np
import pytest

from consensus_env.envs.episode_batch import EpisodeBatch
from consensus_env.model.noise import HomogeneousNoise
from consensus_env.open_problems.delay import DelayedConsensus
from consensus_env.open_problems.discrete import DiscreteConsensus
from consensus_env.open_problems.laws import BernoulliFading
from consensus_env.open_problems.leader import LeaderTracking
from consensus_env.open_problems.link_failure import LinkFailures
from consensus_env.scenario.spec import PRESETS, resolve_scenario

OPEN_PRESETS = ("fading_ring10", "link_failure_ring10", "delay_ring10", "leader_ring10")


def _episodes(sc, gain, steps, envs=3000, seed=0):
    batch = EpisodeBatch(sc, envs)
    batch.reset(np.arange(envs), [np.random.default_rng([seed, i]) for i in range(envs)])
    x0 = batch.state.copy()
    for _ in range(steps):
        batch.step(gain=np.full(envs, gain))
    return x0, batch.state


def _z(samples, exact):
    return (samples.mean() - exact) / (samples.std(ddof=1) / math.sqrt(samples.size))


def _msd(x):
    return ((x - x.mean(axis=1, keepdims=True)) ** 2).sum(axis=(1, 2))


def test_link_failure_episodes_match_exact_moments():
    sc = resolve_scenario("link_failure_ring10", graph_params={"num_agents": 6})
    lf = LinkFailures(
        sc.build_network(), sc.build_noise(), 0.7, dt=sc.control_interval, substeps=sc.substeps
    )
    _, x = _episodes(sc, 2.0, 10)
    assert abs(_z(_msd(x), lf.second_moment(2.0, 10)[-1])) < 4


def test_markov_link_failure_episodes_match_exact_moments():
    sc = resolve_scenario(
        "link_failure_ring10",
        graph_params={"num_agents": 5},
        link_failure={"p": 0.6, "recover": 0.3},
    )
    lf = LinkFailures(
        sc.build_network(),
        sc.build_noise(),
        0.6,
        recover=0.3,
        dt=sc.control_interval,
        substeps=sc.substeps,
    )
    _, x = _episodes(sc, 2.0, 10)
    assert abs(_z(_msd(x), lf.second_moment(2.0, 10)[-1])) < 4


def test_fading_episodes_match_the_discrete_recursion():
    sc = resolve_scenario("fading_ring10", graph_params={"num_agents": 6})
    dc = DiscreteConsensus(sc.build_network(), BernoulliFading(0.7))
    eps = 0.5
    _, x = _episodes(sc, eps * 0.7, 15)  # action gain k = eps p
    assert abs(_z(_msd(x), dc.second_moment(eps, 15)[-1])) < 4


def test_delay_episodes_match_the_augmented_recursion():
    sc = resolve_scenario("delay_ring10", graph_params={"num_agents": 5})
    dc = DelayedConsensus(sc.build_network(), sc.build_noise(), 4, h=sc.dt)
    _, x = _episodes(sc, 1.0, 6)
    assert abs(_z(_msd(x), dc.second_moment(1.0, 6 * sc.substeps)[-1])) < 4


def test_leader_episodes_match_the_tracking_recursion():
    sc = resolve_scenario("leader_ring10", graph_params={"num_agents": 6})
    lt = LeaderTracking(sc.build_network(), HomogeneousNoise(sc.sigma), 0, velocity=0.2)
    x0, x = _episodes(sc, 1.5, 10)
    e = x[:, 1:] - x[:, :1]
    exact = lt.em_error(1.5, sc.dt, 10 * sc.substeps)[-1]
    assert abs(_z((e**2).sum(axis=(1, 2)), exact)) < 4
    # the leader ignored its gain and moved at the set velocity
    assert np.allclose(x[:, 0] - x0[:, 0], 0.2 * 10 * sc.control_interval)


@pytest.mark.parametrize("name", OPEN_PRESETS)
def test_presets_run_in_both_environments_with_common_random_numbers(name):
    from consensus_env.envs import noisy_consensus_v0

    env = gym.make("consensus_env/GainTuning-v0", scenario=name)
    runs = []
    for a in (-0.5, -0.5, 0.2):
        env.reset(seed=3)
        obs, rew = [], []
        for _ in range(5):
            o, r, *_ = env.step(np.full(env.action_space.shape, a, dtype=np.float32))
            obs.append(o)
            rew.append(r)
        runs.append(np.array(rew))
    assert np.array_equal(runs[0], runs[1])  # same seed, same action: same episode
    assert not np.array_equal(runs[0], runs[2])
    pz = noisy_consensus_v0.parallel_env(scenario=name)
    pz.reset(seed=0)
    _, rewards, *_ = pz.step({a: pz.action_space(a).sample() for a in pz.agents})
    assert all(np.isfinite(list(rewards.values())))


def test_bad_open_problem_fields():
    cases = [
        ({"link_failure": {"p": 0.0}}, "link_failure.p"),
        ({"link_failure": {"p": 1.5}}, "link_failure.p"),
        ({"link_failure": {"q": 0.5}}, "link_failure"),
        ({"delay_steps": -1}, "delay_steps"),
        ({"delay_steps": 2.5}, "delay_steps"),
        ({"leader": {"agent": 10}}, "leader.agent"),
        ({"leader": {"agent": -1}}, "leader.agent"),
        ({"channel_law": {"kind": "student_t", "df": 1.5}}, "infinite variance"),
        ({"channel_law": {"kind": "bernoulli", "p": 0.5}}, "sigma"),
    ]
    for fields, match in cases:
        with pytest.raises(ValueError, match=match):
            resolve_scenario("ring10", **fields)
    with pytest.raises(ValueError, match="substeps"):
        resolve_scenario("fading_ring10", substeps=2)


def test_presets_are_listed():
    assert set(OPEN_PRESETS) <= set(PRESETS)


@pytest.mark.parametrize(
    ("name", "overrides", "gain"),
    [
        ("fading_ring10", {"graph_params": {"num_agents": 5}, "horizon": 8.0}, 0.3),
        ("link_failure_ring10", {"graph_params": {"num_agents": 5}, "horizon": 1.0}, 2.0),
        (
            "link_failure_ring10",
            {
                "graph_params": {"num_agents": 4},
                "horizon": 1.0,
                "link_failure": {"p": 0.6, "recover": 0.3},
            },
            2.0,
        ),
        ("delay_ring10", {"graph_params": {"num_agents": 5}, "horizon": 0.6}, 1.0),
        ("leader_ring10", {"graph_params": {"num_agents": 5}, "horizon": 1.0}, 1.5),
        (
            "leader_ring10",
            {
                "graph_params": {"num_agents": 5},
                "horizon": 1.0,
                "init_scale": 0.5,
                "leader": {"agent": 2, "velocity": 1.0},
            },
            1.5,
        ),
    ],
)
def test_exact_expected_return_matches_episode_returns(name, overrides, gain):
    from agents.baselines import exact_expected_return

    sc = resolve_scenario(name, **overrides)
    exact = exact_expected_return(sc, np.full(sc.max_steps, gain))
    envs = 4000
    batch = EpisodeBatch(sc, envs)
    batch.reset(np.arange(envs), [np.random.default_rng([9, i]) for i in range(envs)])
    total = np.zeros(envs)
    for _ in range(sc.max_steps):
        total += batch.step(gain=np.full(envs, gain)).reward
    assert abs(_z(total, exact)) < 4, (total.mean(), exact)


def test_exact_optimal_constant_baseline_for_an_open_problem():
    from agents.baselines import exact_expected_return, exact_optimal_constant
    from training.compare.run import baselines

    sc = resolve_scenario("delay_ring10", graph_params={"num_agents": 4}, horizon=1.0)
    pol = exact_optimal_constant(sc)
    best = exact_expected_return(sc, np.full(sc.max_steps, pol.gain))
    for k in np.linspace(*sc.gain_range, 9)[1:]:
        assert exact_expected_return(sc, np.full(sc.max_steps, k)) <= best + 1e-9
    names = [p.name for p in baselines(sc)]
    assert "exact-optimal constant" in names and "exact-optimal schedule" in names
    sched = next(p for p in baselines(sc) if p.name == "exact-optimal schedule")
    assert sched.exact_value >= best - 1e-9  # the schedule is at least as good as the constant
    lf = resolve_scenario("link_failure_ring10", graph_params={"num_agents": 4}, horizon=0.5)
    assert "exact-optimal schedule" not in [p.name for p in baselines(lf)]
    combo = resolve_scenario("delay_ring10", link_failure={"p": 0.5})
    assert exact_expected_return(combo, np.full(combo.max_steps, 1.0)) is None


def test_simulate_cli_summary_runs_the_open_problem_chain():
    from consensus_env.envs.rollout import simulate_scenario
    from training.simulate import monte_carlo_summary

    sc = resolve_scenario("link_failure_ring10", graph_params={"num_agents": 5})
    res = simulate_scenario(sc, 2.0, paths=3000, horizon=1.0, seed=1)
    lf = LinkFailures(sc.build_network(), sc.build_noise(), 0.7)
    exact = lf.second_moment(2.0, 10)[-1]
    assert abs((res.msd[-1] - exact) / res.msd_se[-1]) < 4
    # k* = 2.22 is m.s. unstable under delay_ring10's delay (exact limit 1.43)
    summary, _ = monte_carlo_summary(PRESETS["delay_ring10"], paths=300, horizon=3.0)
    assert summary["dt"] == PRESETS["delay_ring10"].dt and summary["msd_log_slope"] > 0
