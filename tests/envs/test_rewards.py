"""The one reward function: its defining equations, and both env kinds use it."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.envs.parallel import parallel_env
from consensus_env.envs.rewards import REWARD_BOUND, step_reward
from consensus_env.envs.vector import GainTuningVectorEnv
from consensus_env.scenario.spec import resolve_scenario


def test_step_reward_equations() -> None:
    v, v0, vp = np.array([0.5, 2.0]), np.array([1.0, 4.0]), np.array([1.0, 1.0])
    ms = resolve_scenario("ring10")
    np.testing.assert_array_equal(
        step_reward(ms, v, reference=v0, previous=vp, effort=0.0), -v / v0
    )
    lg = resolve_scenario("ring10", reward="log")
    np.testing.assert_allclose(
        step_reward(lg, v, reference=v0, previous=vp, effort=0.0), -0.5 * np.log(v / vp)
    )
    weighted = resolve_scenario("ring10", drift_weight=3.0, effort_weight=0.5)
    drift = np.array([0.2, 0.4])
    got = step_reward(weighted, v, reference=v0, previous=vp, effort=np.ones(2), drift_sq=drift)
    np.testing.assert_allclose(got, -v / v0 - 3.0 * drift / v0 - 0.5)
    # The drift term only with drift_sq (the local reward has none).
    np.testing.assert_allclose(
        step_reward(weighted, v, reference=v0, previous=vp, effort=np.ones(2)), -v / v0 - 0.5
    )
    clipped = resolve_scenario("ring10", reward_clip=0.25)
    assert np.all(np.abs(step_reward(clipped, v, reference=v0, previous=vp, effort=0.0)) <= 0.25)


def test_step_reward_is_always_finite() -> None:
    sc = resolve_scenario("ring10")
    with np.errstate(divide="ignore", invalid="ignore"):
        r = step_reward(
            sc,
            np.array([np.nan, np.inf, 1.0]),
            reference=np.array([1.0, 1.0, 0.0]),
            previous=np.ones(3),
            effort=0.0,
        )
    assert np.all(np.isfinite(r))
    assert r[0] == -REWARD_BOUND and r[1] == -REWARD_BOUND and r[2] == -REWARD_BOUND


@pytest.mark.parametrize("reward", ["ms", "log"])
def test_envs_score_with_step_reward(reward: str) -> None:
    """Gymnasium team reward and PettingZoo local reward recomputed from their inputs."""
    venv = GainTuningVectorEnv(2, "ring10", reward=reward, horizon=0.3, effort_weight=0.1)
    venv.reset(seed=0)
    eng = venv.engine
    prev = eng.delta_sq.copy()
    _, r, *_ = venv.step(np.zeros((2, 1), np.float32))
    k = venv.scenario.gain_from_action(np.zeros(2))
    want = step_reward(
        venv.scenario,
        eng.delta_sq,
        reference=eng.delta0_sq,
        previous=prev,
        effort=k**2,
        drift_sq=eng.drift_sq,
    )
    np.testing.assert_array_equal(r, want)

    env = parallel_env(reward_scope="local", reward=reward, horizon=0.3, effort_weight=0.1)
    env.reset(seed=0)
    ab = env.agent_batch
    q_prev = np.maximum(ab.q.copy(), 1e-300)
    _, rew, *_ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    k = env.scenario.gain_from_action(np.zeros(1))
    want = step_reward(
        env.scenario, np.maximum(ab.q, 1e-300), reference=ab.q0, previous=q_prev, effort=k**2
    )[0]
    np.testing.assert_array_equal(np.array(list(rew.values())), want)
