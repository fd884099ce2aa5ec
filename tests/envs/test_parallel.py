"""Tests of the PettingZoo env ``NoisyConsensus-v0``."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium.utils import seeding
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from consensus_env import parallel_env
from consensus_env.envs import noisy_consensus_v0
from consensus_env.envs.parallel import (
    NOISY_CONSENSUS_ID,
    PARALLEL_ENVS,
    NoisyConsensusParallelEnv,
    make_parallel,
    nominal_scale,
)
from consensus_env.scenario.spec import Scenario, get_scenario
from consensus_env.sim.dynamics import ConsensusSDE


def random_actions(env: NoisyConsensusParallelEnv, rng: np.random.Generator) -> dict:
    dim = env.action_space(env.possible_agents[0]).shape[0]
    return {a: rng.uniform(-1, 1, dim).astype(np.float32) for a in env.agents}


def split_obs(env: NoisyConsensusParallelEnv, obs: np.ndarray) -> dict[str, np.ndarray]:
    ab = env.agent_batch
    d, n, a = ab.max_degree, ab.state_dim, ab.action_dim
    return {
        "meas": obs[: d * n].reshape(d, n),
        "mask": obs[d * n : d * n + d],
        "log_q": obs[d * n + d],
        "last": obs[d * n + d + 1 : d * n + d + 1 + a],
        "frac": obs[-1],
    }


# ----------------------------------------------------------------- API
@pytest.mark.parametrize(
    "config",
    [
        {},
        {"scenario": "hetero_star8", "action_mode": "control"},
        {"scenario": "ring10", "reward_scope": "local", "reward": "log", "state_dim": 2},
        {
            "scenario": {
                "graph": "watts_strogatz",
                "graph_params": {"num_agents": 8, "k": 2, "p": 0.5},
                "resample_graph": True,
            }
        },
    ],
    ids=["hetero_ring10", "star_control", "local_log_2d", "resampled_graph"],
)
def test_parallel_api(config: dict, run_unmodified: Any) -> None:
    run_unmodified(parallel_api_test, parallel_env(**config), num_cycles=60)


def test_aec_api(run_unmodified: Any) -> None:
    run_unmodified(api_test, parallel_to_aec(parallel_env(horizon=1.0)), num_cycles=30)
    assert noisy_consensus_v0.raw_env().possible_agents == [f"agent_{i}" for i in range(10)]


def test_registry_and_module() -> None:
    env = make_parallel(NOISY_CONSENSUS_ID, scenario="hetero_star8")
    assert isinstance(env, NoisyConsensusParallelEnv)
    assert env.scenario.name == "hetero_star8"
    assert NOISY_CONSENSUS_ID in PARALLEL_ENVS
    assert noisy_consensus_v0.parallel_env is parallel_env
    with pytest.raises(ValueError, match="registered ids"):
        make_parallel("consensus_env/Nope-v0")


def test_spaces_cached_finite_and_contain_observations() -> None:
    env = parallel_env(scenario="hetero_star8")
    a0, a1 = env.possible_agents[:2]
    assert env.observation_space(a0) is env.observation_space(a0)
    assert env.action_space(a0) is env.action_space(a0)
    assert env.action_space(a0) is not env.action_space(a1)  # seeding one does not seed all
    space = env.observation_space(a0)
    assert space.dtype == np.float32 and np.all(np.isfinite(space.low))
    assert np.all(np.isfinite(space.high))
    assert env.action_space(a0).dtype == np.float32
    assert tuple(env.action_space(a0).low) == (-1.0,) and tuple(env.action_space(a0).high) == (
        1.0,
    )
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    while env.agents:
        for a, o in obs.items():
            assert o.dtype == np.float32 and env.observation_space(a).contains(o), a
        obs, *_ = env.step(random_actions(env, rng))


def test_invalid_arguments_and_actions() -> None:
    with pytest.raises(ValueError, match="action_mode"):
        parallel_env(action_mode="matrix")
    with pytest.raises(ValueError, match="reward_scope"):
        parallel_env(reward_scope="global")
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="ansi")
    with pytest.raises(ValueError, match="unknown scenario"):
        parallel_env(scenario="nope")
    with pytest.raises(ValueError, match="measurement_clip"):
        parallel_env(measurement_clip=0.0)
    env = parallel_env()
    env.reset(seed=0)
    acts = {a: np.zeros(1, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="missing"):
        env.step({a: v for a, v in acts.items() if a != "agent_3"})
    with pytest.raises(ValueError, match="unexpected"):
        env.step({**acts, "agent_99": np.zeros(1)})
    with pytest.raises(ValueError, match="entr"):
        env.step({**acts, "agent_0": np.zeros(3)})
    with pytest.raises(ValueError, match="finite"):
        env.step({**acts, "agent_0": np.array([np.nan])})


# --------------------------------------------------------- determinism
def rollout(env: NoisyConsensusParallelEnv, seed: int | None, action_seed: int) -> list:
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    trace = [(obs, infos)]
    while env.agents:
        trace.append(env.step(random_actions(env, rng)))
    return trace


def assert_same(t1: list, t2: list) -> None:
    assert len(t1) == len(t2)
    for s1, s2 in zip(t1, t2, strict=True):
        for d1, d2 in zip(s1, s2, strict=True):
            assert d1.keys() == d2.keys()
            for k in d1:
                if isinstance(d1[k], dict):
                    assert d1[k].keys() == d2[k].keys()
                    for kk in d1[k]:
                        np.testing.assert_array_equal(d1[k][kk], d2[k][kk])
                else:
                    np.testing.assert_array_equal(d1[k], d2[k])


@pytest.mark.parametrize("config", [{}, {"scenario": "unknown_sigma", "action_mode": "control"}])
def test_multistep_determinism(config: dict) -> None:
    e1, e2 = parallel_env(**config), parallel_env(**config)
    t1, t2 = rollout(e1, 7, 1), rollout(e2, 7, 1)
    assert len(t1) == e1.scenario.max_steps + 1
    assert_same(t1, t2)
    # reset() without a seed continues the stream: identical across the two envs ...
    t1b, t2b = rollout(e1, None, 2), rollout(e2, None, 2)
    assert_same(t1b, t2b)
    # ... and a different episode from the seeded one.
    assert not np.array_equal(t1b[0][0]["agent_0"], t1[0][0]["agent_0"])
    # A different seed gives a different episode.
    t3 = rollout(parallel_env(**config), 8, 1)
    assert not np.array_equal(t3[1][0]["agent_0"], t1[1][0]["agent_0"])


def test_common_random_numbers_across_actions() -> None:
    """Policies that never diverge see the same Brownian increments (same draws)."""
    sc = get_scenario("hetero_ring10")
    e1, e2 = parallel_env(scenario=sc), parallel_env(scenario=sc)
    e1.reset(seed=5)
    e2.reset(seed=5)
    for _ in range(3):
        e1.step({a: np.array([-0.5], np.float32) for a in e1.agents})
        e2.step({a: np.array([0.5], np.float32) for a in e2.agents})
    # Both generators have been advanced by exactly the same number of draws.
    assert e1.np_random.bit_generator.state == e2.np_random.bit_generator.state


# ------------------------------------------- observation = integrator's report
@pytest.mark.parametrize("preset", ["hetero_ring10", "hetero_star8"])
def test_observation_equals_independent_integrator_run(preset: str) -> None:
    seed = 11
    env = parallel_env(scenario=preset, horizon=0.5)
    sc = env.scenario
    obs, _ = env.reset(seed=seed)
    # Independent run: same RNG order (initial state, sensing interval, steps).
    rng = seeding.np_random(seed)[0]
    net = sc.build_network()
    sde = ConsensusSDE(net, sc.build_noise(net), sc.state_dim)
    x = sc.sample_initial_state(rng)[None]
    res = sde.step(x, sc.control_interval, sc.substeps, rng, gain=0.0, measure=True)
    np.testing.assert_array_equal(res.state, x)  # zero-gain sensing interval: no motion
    meas = res.measurements[0]
    off = net.channel_offsets
    scale = np.sqrt(2.0) * sc.init_scale  # nominal RMS of x_j - x_i for N(0, init_scale^2)
    act_rng = np.random.default_rng(0)
    step = 0
    while True:
        for i, agent in enumerate(env.possible_agents):
            parts = split_obs(env, obs[agent])
            own = meas[off[i] : off[i + 1]]  # channels of receiver i, senders ascending
            deg = own.shape[0]
            expected = np.clip(own / scale, -100, 100)
            np.testing.assert_allclose(parts["meas"][:deg], expected, rtol=2e-6, atol=1e-6)
            assert np.all(parts["meas"][deg:] == 0)
            q = (own**2).sum(-1).mean()
            np.testing.assert_allclose(parts["log_q"], np.log(q / scale**2), atol=2e-5)
            np.testing.assert_allclose(parts["frac"], step / sc.max_steps, atol=1e-7)
        if not env.agents:
            break
        acts = random_actions(env, act_rng)
        gains = sc.gain_from_action(np.array([acts[a][0] for a in env.possible_agents]))
        obs, _, _, _, infos = env.step(acts)
        res = sde.step(x, sc.control_interval, sc.substeps, rng, gain=gains[None], measure=True)
        x, meas = res.state, res.measurements[0]
        step += 1
        np.testing.assert_allclose(env.engine.state, x, rtol=1e-12, atol=1e-12)
        for i, a in enumerate(env.possible_agents):
            assert infos[a]["gain"] == pytest.approx(gains[i])
            np.testing.assert_allclose(
                split_obs(env, obs[a])["last"], acts[a], rtol=1e-6, atol=1e-7
            )
    assert step == sc.max_steps


def test_nominal_scale() -> None:
    assert nominal_scale(get_scenario("ring10", init_scale=2.0)) == pytest.approx(2 * np.sqrt(2))
    sc = get_scenario("ring10", init="uniform", init_scale=3.0)
    assert nominal_scale(sc) == pytest.approx(3 * np.sqrt(2 / 3))
    x = [[0.0], [1.0], [3.0]]
    sc = Scenario(graph="path", graph_params={"num_agents": 3}, init="fixed", init_state=x)
    # channels: 0<-1 (1), 1<-0 (-1), 1<-2 (2), 2<-1 (-2): RMS sqrt((1+1+4+4)/4)
    assert nominal_scale(sc) == pytest.approx(np.sqrt(2.5))


def test_noise_free_sensing_observes_relative_states() -> None:
    """With sigma = 0 the sensing interval measures exactly x_j - x_i."""
    env = parallel_env(scenario="hetero_star8", noise="homogeneous", sigma=0.0, sigma_links=[])
    obs, _ = env.reset(seed=2)
    x = env.engine.state[0, :, 0]
    nbrs = env.agent_batch.neighbours(0)
    for i, a in enumerate(env.possible_agents):
        rel = np.array([x[j] - x[i] for j in nbrs[i] if j >= 0])
        s = np.sqrt(2.0) * env.scenario.init_scale
        np.testing.assert_allclose(
            split_obs(env, obs[a])["meas"][: rel.size, 0], rel / s, rtol=1e-5
        )


def test_padding_and_mask_on_star() -> None:
    env = parallel_env(scenario="hetero_star8")
    ab = env.agent_batch
    assert ab.max_degree == 7
    nbrs = ab.neighbours(0)
    np.testing.assert_array_equal(nbrs[0], np.arange(1, 8))
    for leaf in range(1, 8):
        np.testing.assert_array_equal(nbrs[leaf], [0, -1, -1, -1, -1, -1, -1])
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        p = split_obs(env, obs["agent_0"])
        np.testing.assert_array_equal(p["mask"], np.ones(7))
        assert np.all(p["meas"] != 0)
        for leaf in range(1, 8):
            p = split_obs(env, obs[f"agent_{leaf}"])
            np.testing.assert_array_equal(p["mask"], [1, 0, 0, 0, 0, 0, 0])
            assert p["meas"][0, 0] != 0 and np.all(p["meas"][1:] == 0)
            # one neighbour, its own channel, normalised by the nominal scale
            m = env.engine.measurements[0, env.engine.network.channel_index(leaf, 0), 0]
            assert p["meas"][0, 0] == pytest.approx(m / ab.nominal_scale, rel=1e-5)
        obs, *_ = env.step(random_actions(env, rng))


def test_resampled_graph_tables_follow_each_episode() -> None:
    sc = Scenario(
        graph="watts_strogatz",
        graph_params={"num_agents": 8, "k": 2, "p": 0.7},
        resample_graph=True,
    )
    env = parallel_env(scenario=sc)
    seen = set()
    for seed in range(4):
        env.reset(seed=seed)
        net = env.engine.network_of(0)
        nbrs = env.agent_batch.neighbours(0)
        adj = net.adjacency(sparse=False)
        for i in range(8):
            np.testing.assert_array_equal(nbrs[i][nbrs[i] >= 0], np.flatnonzero(adj[i]))
        seen.add(tuple(map(tuple, np.argwhere(adj))))
    assert len(seen) > 1


# ------------------------------------------------------------- reward / info
def test_team_and_local_rewards() -> None:
    env = parallel_env(scenario="hetero_star8")
    env.reset(seed=4)
    _, rew, _, _, infos = env.step({a: np.array([0.2], np.float32) for a in env.agents})
    vals = set(rew.values())
    assert len(vals) == 1
    (r,) = vals
    d = infos["agent_0"]["disagreement_sq"]
    assert r == pytest.approx(-d / env.engine.delta0_sq[0])
    assert r == infos["agent_0"]["team_reward"]

    env = parallel_env(scenario="hetero_star8", reward_scope="local")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs, rew, _, _, _ = env.step(random_actions(env, rng))
        assert len(set(rew.values())) > 1
        for a in env.agents:
            # ms local reward = -q_i / s^2 = -exp(observed log ratio)
            assert rew[a] == pytest.approx(-np.exp(split_obs(env, obs[a])["log_q"]), rel=1e-4)


def test_local_log_reward_telescopes() -> None:
    env = parallel_env(scenario="hetero_ring10", reward_scope="local", reward="log")
    env.reset(seed=9)
    q_sense = env.agent_batch.q[0].copy()
    total = dict.fromkeys(env.agents, 0.0)
    rng = np.random.default_rng(3)
    while env.agents:
        _, rew, *_ = env.step(random_actions(env, rng))
        for a, r in rew.items():
            total[a] += r
    # sum of -(1/2) log(q_t / q_{t-1}) = -(1/2) log(q_T / q_sensing)
    for i, a in enumerate(env.possible_agents):
        log_qt = np.log(env.agent_batch.q[0, i])
        assert total[a] == pytest.approx(-0.5 * (log_qt - np.log(q_sense[i])), abs=1e-8)


def test_drift_reported_and_average_preserved_with_equal_gains() -> None:
    base = {"scenario": "hetero_ring10", "noise": "homogeneous", "sigma": 0.0, "sigma_links": []}
    env = parallel_env(**base)
    env.reset(seed=0)
    avg0 = env.engine.state[0].mean(axis=0)
    for _ in range(5):
        *_, infos = env.step({a: np.array([0.3], np.float32) for a in env.agents})
    assert infos["agent_0"]["drift"] < 1e-12  # equal gains preserve the average
    env.reset(seed=0)
    acts = {a: np.array([-1.0 + 0.2 * i], np.float32) for i, a in enumerate(env.agents)}
    for _ in range(5):
        *_, infos = env.step(acts)
    drift = np.linalg.norm(env.engine.state[0].mean(axis=0) - avg0)
    assert drift > 1e-3
    assert infos["agent_5"]["drift"] == pytest.approx(drift)


# --------------------------------------------------------------- episode end
def test_truncation_removes_agents() -> None:
    env = parallel_env(horizon=0.5)
    env.reset(seed=0)
    for t in range(5):
        _, _, term, trunc, infos = env.step({a: np.zeros(1, np.float32) for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (t == 4)
    assert env.agents == [] and not infos["agent_0"]["diverged"]
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_divergence_terminates_all_agents() -> None:
    env = parallel_env(
        scenario="hetero_ring10", gain_low=40.0, gain_high=50.0, divergence_threshold=5.0
    )
    obs, _ = env.reset(seed=1)
    for _ in range(env.scenario.max_steps):
        obs, rew, term, trunc, infos = env.step({a: np.ones(1, np.float32) for a in env.agents})
        if any(term.values()):
            break
    assert all(term.values()) and len(term) == 10
    assert not any(trunc.values())
    assert all(info["diverged"] for info in infos.values())
    assert all(np.isfinite(r) for r in rew.values())
    for a, o in obs.items():
        assert env.observation_space(a).contains(o)
    assert env.agents == []


# ---------------------------------------------------------------- control mode
def test_control_mode_moves_states_by_the_documented_input() -> None:
    env = parallel_env(scenario="hetero_star8", action_mode="control")
    assert env.action_space("agent_0").shape == (1,)
    env.reset(seed=6)
    ab = env.agent_batch
    c = env.scenario.gain_range[1] * ab.degree[0] * np.sqrt(2.0) * env.scenario.init_scale
    x0 = env.engine.state[0, :, 0].copy()
    acts = {a: np.array([0.1 * (i - 3)], np.float32) for i, a in enumerate(env.agents)}
    _, _, _, _, infos = env.step(acts)
    u = np.array([float(acts[a][0]) for a in env.possible_agents]) * c
    np.testing.assert_allclose(env.engine.state[0, :, 0], x0 + u * env.scenario.control_interval)
    assert infos["agent_2"]["control"][0] == pytest.approx(u[2])


# ------------------------------------------------------------------ render
def test_render_rgb_array_and_none() -> None:
    env = parallel_env(render_mode="rgb_array", horizon=0.3)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(1, np.float32) for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env = parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning):
        assert env.render() is None


def _trajectory(env: Any, seed: int, steps: int) -> list[bytes]:
    """Observations, rewards, ends, infos and states of a seeded rollout, as bytes."""
    obs, info = env.reset(seed=seed)
    out = [np.stack(list(obs.values())).tobytes(), repr(info).encode()]
    rng = np.random.default_rng(seed + 1)
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            out.append(np.stack(list(obs.values())).tobytes())
        acts = {
            a: rng.uniform(-1.3, 1.3, env.action_space(a).shape).astype(np.float32)
            for a in env.agents
        }
        obs, rew, term, trunc, info = env.step(acts)
        out += [np.stack(list(obs.values())).tobytes(), repr((rew, term, trunc, info)).encode()]
        out.append(env.state().tobytes())
    return out


@pytest.mark.parametrize(
    ("config", "taken"),
    [
        ({}, "numba"),
        ({"scenario": "ring10", "reward": "log", "sigma": 2.5}, "numba"),
        ({"reward_scope": "local", "link_stats": True, "share_reciprocal": True}, "numba"),
        ({"scenario": "hetero_star8"}, "numpy"),
        ({"scenario": "unknown_sigma"}, "numpy"),
        ({"action_mode": "control"}, "numpy"),
    ],
)
def test_default_backend_reproduces_numpy_bit_for_bit(config: dict, taken: str) -> None:
    pytest.importorskip("numba")
    env = NoisyConsensusParallelEnv(**config)
    assert env.backend == taken
    assert (env.backend_reason is None) == (taken == "numba")
    assert (env.agent_batch._fast is not None) == (taken == "numba")
    named = NoisyConsensusParallelEnv(backend="numpy", **config)
    assert named.agent_batch._fast is None
    assert _trajectory(env, 5, 45) == _trajectory(named, 5, 45)
