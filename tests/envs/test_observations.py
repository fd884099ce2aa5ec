"""Observation options and the global state of NoisyConsensus-v0."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils import seeding
from pettingzoo.test import parallel_api_test

from consensus_env.envs.agent_batch import AgentBatch
from consensus_env.envs.observations import ObservationOptions
from consensus_env.envs.parallel import NoisyConsensusParallelEnv
from consensus_env.envs.shared_policy import SharedPolicyVecEnv
from consensus_env.scenario.spec import get_scenario

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)
ALL = dict(share_reciprocal=True, link_stats=True, agent_id=True, degree_feature=True)


@pytest.mark.parametrize(
    "options",
    [
        {},
        ALL,
        dict(link_stats=True, stats_decay=0.5),
        dict(agent_id=True, state_mode="privileged"),
        dict(share_reciprocal=True, state_mode="privileged"),
    ],
)
@pytest.mark.parametrize("scenario", ["hetero_ring10", "hetero_star8"])
def test_parallel_api_over_options(options, scenario, run_unmodified):
    env = NoisyConsensusParallelEnv(scenario, **options, **FAST)
    run_unmodified(parallel_api_test, env, num_cycles=30)
    obs, _ = env.reset(seed=1)
    ab = env.agent_batch
    extra = ObservationOptions(**options).extra_dim(ab.max_degree, ab.num_agents)
    assert env.observation_space("agent_0").shape == (ab.max_degree * 2 + 3 + extra,)
    while env.agents:
        assert env.state_space.contains(env.state())
        for a, o in obs.items():
            assert env.observation_space(a).contains(o)
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})


def test_default_observation_is_unchanged_by_the_options():
    base = NoisyConsensusParallelEnv("hetero_ring10", **FAST)
    full = NoisyConsensusParallelEnv("hetero_ring10", **ALL, **FAST)
    o1, _ = base.reset(seed=3)
    o2, _ = full.reset(seed=3)
    k = base.observation_space("agent_0").shape[0]
    for _ in range(4):
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a][:k])
        act = {a: np.array([0.3], np.float32) for a in base.agents}
        o1, *_ = base.step(act)
        o2, *_ = full.step(act)
    # agent_id and degree entries: one-hot index, then degree / padding width.
    tail = o2["agent_3"][-11:]
    np.testing.assert_array_equal(tail[:10], np.eye(10)[3])
    assert tail[10] == 1.0


def test_reciprocal_statistic_converges_to_its_closed_form_with_frozen_state():
    # Zero gain: the state never moves; n_t / g_t of one link has ratio of
    # expectations sigma^2 / (2 D + sigma^2) (independent channels).
    sc = get_scenario("hetero_ring10", horizon=60.0, gain_low=0.0, gain_mapping="linear")
    b = 8
    ab = AgentBatch(sc, b, observation=dict(share_reciprocal=True, link_stats=True))
    ab.reset(np.arange(b), [seeding.np_random(s)[0] for s in range(b)])
    zero = np.full((b, 10, 1), float(sc.action_from_gain(0.0)))
    for _ in range(599):
        ab.step(zero)
    lf = ab.link_features
    running = np.log(lf.noise_sum / lf.signal_sum)  # (B, N, d)
    d = sc.control_interval
    nbrs = ab.neighbours(0)
    for i, j, sig in [(0, 1, 1.2), (2, 3, 0.3), (5, 6, 0.3)]:
        slot = int(np.flatnonzero(nbrs[i] == j)[0])
        exact = np.log(sig**2 / (2 * d + sig**2))
        # 600 intervals: the ratio of sums has sd ~ 0.1 in log for sigma = 0.3.
        assert np.mean(running[:, i, slot]) == pytest.approx(exact, abs=0.12)
    # The observation carries the clipped running ratio of the sums.
    obs = ab.observe()
    k = 2 * 2 + 3
    np.testing.assert_allclose(obs[:, 0, k + 2 : k + 4], running[:, 0], rtol=1e-5)


def test_state_modes():
    env = NoisyConsensusParallelEnv("hetero_ring10", state_mode="privileged", **FAST)
    env.reset(seed=0)
    s = env.state()
    x = env.engine.state[0, :, 0]
    np.testing.assert_allclose(s[:10], (x - x.mean()) / env.agent_batch.nominal_scale, rtol=1e-5)
    assert s[10] == pytest.approx(0.0, abs=1e-6)  # log(||delta||^2 / ||delta(0)||^2) at reset
    meas = NoisyConsensusParallelEnv("hetero_ring10", **FAST)
    meas.reset(seed=0)
    assert meas.state().shape == (10 * 2 + 10 * 2 + 1,)
    with pytest.raises(RuntimeError, match="reset"):
        NoisyConsensusParallelEnv("hetero_ring10", **FAST).state()


def test_shared_policy_vecenv_carries_the_options():
    venv = SharedPolicyVecEnv("hetero_ring10", 3, seed=0, **ALL, **FAST)
    env = NoisyConsensusParallelEnv("hetero_ring10", **ALL, **FAST)
    assert venv.observation_space == env.observation_space("agent_0")
    obs = venv.reset()
    o, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:10], np.stack([o[a] for a in env.possible_agents]))
    assert venv.global_states().shape == (3, *env.state_space.shape)


def test_bad_options():
    with pytest.raises(TypeError, match="share_reciprocal"):
        NoisyConsensusParallelEnv("hetero_ring10", share_reciprocal="yes")
    with pytest.raises(ValueError, match="stats_decay"):
        NoisyConsensusParallelEnv("hetero_ring10", link_stats=True, stats_decay=1.0)
    with pytest.raises(ValueError, match="state_mode"):
        NoisyConsensusParallelEnv("hetero_ring10", state_mode="truth")
    with pytest.raises(ValueError, match="unknown observation options"):
        ObservationOptions.from_any({"share_reciprocals": True})
