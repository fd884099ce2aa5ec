"""Divergence is the worst outcome under every reward (the terminal penalty)."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_env.envs.episode_batch import EpisodeBatch
from consensus_env.envs.rewards import divergence_penalty
from consensus_env.scenario.spec import get_scenario

GAINS = [0.0, 0.01, 0.3, 1.0, 2.22, 5.0, 20.0, 1e3, 1e5, 1e8, 1e10]


def _returns(sc, gain: float, episodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
    eng = EpisodeBatch(sc, episodes)
    eng.reset(np.arange(episodes), [np.random.default_rng(s) for s in range(episodes)])
    total = np.zeros(episodes)
    live = np.ones(episodes, dtype=bool)
    diverged = np.zeros(episodes, dtype=bool)
    for _ in range(sc.max_steps):
        out = eng.step(gain=np.full(episodes, gain))
        total += np.where(live, out.reward, 0.0)
        diverged |= live & out.terminated
        live &= ~(out.terminated | out.truncated)
        if not live.any():
            break
    return total, diverged


@pytest.mark.parametrize(
    "overrides",
    [
        {"reward": "ms"},
        {"reward": "log"},
        {"reward": "ms", "reward_clip": 5.0},
        {"reward": "log", "reward_clip": 0.5},
        {"reward": "ms", "effort_weight": 1e-3, "drift_weight": 1.0},
        {"reward": "ms", "divergence_threshold": 1e3},
    ],
    ids=["ms", "log", "ms-clip", "log-clip", "ms-effort-drift", "ms-theta1e3"],
)
def test_a_diverging_constant_gain_never_scores_above_a_stable_one(overrides: dict) -> None:
    sc = get_scenario("ring10", gain_high=1e12, horizon=2.0, **overrides)
    stable, diverging = [], []
    for k in GAINS:
        ret, div = _returns(sc, k)
        stable.extend(ret[~div])
        diverging.extend(ret[div])
    assert stable and diverging  # both kinds occur, so the check can fail
    assert np.all(np.isfinite(diverging))
    assert max(diverging) < min(stable)


def test_penalty_is_monotone_in_how_early_and_how_hard() -> None:
    sc = get_scenario("ring10", horizon=2.0)
    theta_sq = sc.divergence_threshold**2
    steps = np.arange(1, sc.max_steps + 1)
    one = np.ones_like(steps, dtype=float)
    early = divergence_penalty(
        sc, steps, value=2 * theta_sq * one, reference=one, previous=one, blown_up=one < 0
    )
    assert np.all(np.diff(early) > 0)  # later divergence: less negative
    rho = np.array([1.0 + 1e-9, 2.0, 1e3, 1e20, np.inf])
    hard = divergence_penalty(
        sc,
        np.full(rho.size, 3),
        value=rho * theta_sq,
        reference=np.ones(rho.size),
        previous=np.ones(rho.size),
        blown_up=np.zeros(rho.size, dtype=bool),
    )
    assert np.all(np.diff(hard) < 0) and np.all(np.isfinite(hard))
    blown = divergence_penalty(
        sc,
        np.array([3]),
        value=np.ones(1),
        reference=np.ones(1),
        previous=np.ones(1),
        blown_up=np.ones(1, dtype=bool),
    )
    assert blown[0] <= hard.min()
    # At least the reward of the steps left held at the threshold (ms: -theta^2 each).
    np.testing.assert_allclose(early[-1], -theta_sq * (1 + np.log(2) / 50))


def test_both_envs_pay_the_penalty() -> None:
    from consensus_env.envs.gain_tuning import GainTuningEnv
    from consensus_env.envs.parallel import NoisyConsensusParallelEnv

    kw = {"gain_high": 1e12, "horizon": 2.0}
    env = GainTuningEnv("ring10", **kw)
    env.reset(seed=0)
    _, r, term, _, _ = env.step(np.ones(1, np.float32))
    assert term and r <= -env.scenario.max_steps * env.scenario.divergence_threshold**2
    for scope in ("team", "local"):
        penv = NoisyConsensusParallelEnv("hetero_ring10", reward_scope=scope, **kw)
        penv.reset(seed=0)
        _, rew, terms, _, _ = penv.step({a: np.ones(1, np.float32) for a in penv.agents})
        assert all(terms.values())
        bound = -penv.scenario.max_steps * penv.scenario.divergence_threshold**2
        assert all(v <= bound for v in rew.values())


def test_evaluation_ranks_a_diverging_gain_last() -> None:
    from agents.baselines import fixed_gain_policy, k_star_policy
    from training.evaluate import evaluate

    sc = get_scenario("ring10", gain_high=1e12, horizon=2.0)
    rep = evaluate([k_star_policy(sc), fixed_gain_policy(sc, 1e10)], sc, episodes=4, seed=5)
    ro = list(rep.rollouts.values())
    assert ro[1].diverged.all() and not ro[0].diverged.any()
    assert ro[1].returns.max() < ro[0].returns.min()


def test_episodes_that_do_not_diverge_never_touch_the_penalty(monkeypatch) -> None:
    """The version history's claim: only diverging episodes score differently.

    With the penalty replaced by a function that raises, stable episodes of
    both envs (team and local rewards) run to the end; a diverging one raises,
    so the replacement is the one the envs call."""
    from consensus_env.envs import episode_batch as core
    from consensus_env.envs.gain_tuning import GainTuningEnv
    from consensus_env.envs.parallel import NoisyConsensusParallelEnv

    def forbidden(*args, **kwargs):
        raise AssertionError("divergence_penalty called")

    monkeypatch.setattr(core, "divergence_penalty", forbidden)
    kw = {"gain_high": 1e12, "horizon": 2.0}
    env = GainTuningEnv("ring10", **kw)
    k_star = 10 / (2 * 9 * env.scenario.sigma**2)
    stable = env.scenario.action_from_gain(np.array([k_star])).astype(np.float32)
    env.reset(seed=0)
    trunc = False
    while not trunc:
        *_, term, trunc, info = env.step(stable)
        assert not term and not info["diverged"]
    env.reset(seed=0)
    with pytest.raises(AssertionError, match="divergence_penalty called"):
        env.step(np.ones(1, np.float32))
    for scope in ("team", "local"):
        penv = NoisyConsensusParallelEnv("hetero_ring10", reward_scope=scope, horizon=2.0)
        penv.reset(seed=0)
        act = penv.scenario.action_from_gain(np.array([0.5])).astype(np.float32)
        while penv.agents:
            *_, terms, _, _ = penv.step({a: act for a in penv.agents})
            assert not any(terms.values())
