"""A central learner of per-agent gains in ``compare``: env choice, pairing, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.base import AgentGains, Policy, StepContext
from consensus_env.scenario.spec import get_scenario
from training.compare.run import compare, learner_env, load_rl_policy
from training.env_factory import GAIN_TUNING_ID, NOISY_CONSENSUS_ID
from training.evaluate import evaluate

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)


class _CentralGains(Policy):
    """Fixed per-agent gains played by a central policy: actions (B, N)."""

    multi_agent = False

    def __init__(self, sc, gains, name):
        self.sc, self.values, self.name = sc, np.asarray(gains, float), name

    def act(self, obs: np.ndarray, ctx: StepContext) -> np.ndarray:
        a = self.sc.action_from_gain(self.values)
        return np.repeat(a[None], ctx.step.shape[0], axis=0).astype(np.float32)


def test_central_policy_runs_on_the_same_episodes_as_per_agent_ones() -> None:
    sc = get_scenario("hetero_ring10", **FAST)
    g = np.linspace(0.4, 6.0, sc.num_agents)
    per, cen = AgentGains(sc, g, name="per-agent"), _CentralGains(sc, g, "central")
    rep = evaluate([per, cen], sc, episodes=12, seed=7, multi_agent=True)
    a, b = rep.rollouts["per-agent"], rep.rollouts["central"]
    assert b.gains.shape == a.gains.shape == (12, sc.max_steps, sc.num_agents)
    np.testing.assert_array_equal(a.returns, b.returns)  # same initial states and noise
    np.testing.assert_allclose(b.gains, np.broadcast_to(g, b.gains.shape), rtol=1e-6)
    # Different gains on the same episodes: a paired, nonzero difference.
    other = _CentralGains(sc, np.full(sc.num_agents, 0.7), "common")
    rep2 = evaluate([per, other], sc, episodes=12, seed=7, multi_agent=True)
    assert not np.array_equal(rep2.rollouts["common"].returns, a.returns)


def test_learner_env_defaults_and_errors() -> None:
    het, ring = get_scenario("hetero_ring10"), get_scenario("ring10")
    assert learner_env(het) == NOISY_CONSENSUS_ID and learner_env(ring) == GAIN_TUNING_ID
    assert learner_env(het, GAIN_TUNING_ID) == GAIN_TUNING_ID
    with pytest.raises(ValueError, match="action_mode 'scalar'"):
        learner_env(ring, NOISY_CONSENSUS_ID)
    with pytest.raises(ValueError, match="'control'"):
        learner_env(get_scenario("hetero_ring10", action_mode="control"), GAIN_TUNING_ID)
    with pytest.raises(ValueError, match="env must be one of"):
        learner_env(het, "CartPole-v1")


def test_mappo_refuses_the_central_env(tmp_path: Path) -> None:
    sc = get_scenario("hetero_ring10", **FAST)
    with pytest.raises(ValueError, match="mappo"):
        compare(sc, algo="mappo", env=GAIN_TUNING_ID, out_dir=tmp_path, progress_bar=False)
    assert not any(tmp_path.iterdir())  # refused before any folder was claimed


def test_compare_trains_and_evaluates_a_central_learner(tmp_path: Path) -> None:
    sc = get_scenario("hetero_ring10", **FAST)
    res = compare(
        sc,
        env=GAIN_TUNING_ID,
        budget=60,
        timesteps=400,
        episodes=8,
        out_dir=tmp_path,
        progress_bar=False,
    )
    names = [r["policy"] for r in res.report.rows]
    assert "PPO (central)" in names and "PPO (central) + safety layer" in names
    assert res.report.rollouts["PPO (central)"].gains.shape[-1] == sc.num_agents
    assert res.summary["train_env"] == GAIN_TUNING_ID
    assert (res.out_dir / "agent_gains.png").exists()
    model = res.out_dir / res.summary["model"]
    pol = load_rl_policy(model, model.parent / "vecnormalize.pkl", sc)
    assert pol.multi_agent is False  # plays on the central env
    from training.cli import _policy_from_spec

    safe = _policy_from_spec(f"safe:model:{model}", sc)
    rep = evaluate([safe, pol], sc, episodes=4, seed=3, multi_agent=True)
    assert safe.multi_agent is False and rep.rollouts[safe.name].gains.shape[-1] == sc.num_agents


def test_bundled_central_gains_settings_load() -> None:
    from importlib import resources

    from training.hyperparams import load_hyperparams

    path = Path(str(resources.files("training") / "hyperparams" / "ppo_agent_gains.yml"))
    hp = load_hyperparams("ppo", GAIN_TUNING_ID, path)
    assert hp["n_steps"] * hp["n_envs"] % hp["batch_size"] == 0  # whole minibatches
    with pytest.raises(ValueError, match="no settings"):
        load_hyperparams("ppo", NOISY_CONSENSUS_ID, path)
