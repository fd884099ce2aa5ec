"""Library learners: RecurrentPPO on both envs (shapes, determinism, save/load/resume)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from consensus_env.scenario.spec import get_scenario
from training.compare.run import load_rl_policy
from training.evaluate import rollout
from training.learners.registry import is_recurrent, learner_class
from training.learners.sb3 import TrainConfig, train

pytest.importorskip("sb3_contrib")

FAST = dict(horizon=1.0, control_interval=0.1, substeps=5)


def _cfg(tmp: Path, env_id: str, scenario: str, **kw) -> TrainConfig:
    return TrainConfig(
        algo="recurrent_ppo",
        env_id=env_id,
        scenario=get_scenario(scenario, **FAST).to_dict(),
        out_dir=tmp,
        total_timesteps=kw.pop("total_timesteps", 400),
        n_envs=kw.pop("n_envs", 4),
        eval_every=0,
        progress_bar=False,
        checkpoint_every=kw.pop("checkpoint_every", 10**9),
        **kw,
    )


@pytest.mark.parametrize(
    "env_id, scenario, multi",
    [
        ("consensus_env/GainTuning-v0", "ring10", False),
        ("consensus_env/NoisyConsensus-v0", "hetero_ring10", True),
    ],
)
def test_recurrent_ppo_trains_saves_and_plays_back(tmp_path, env_id, scenario, multi):
    res = train(_cfg(tmp_path, env_id, scenario))
    sc = get_scenario(scenario, **FAST)
    pol = load_rl_policy(res.model_path, res.vecnormalize_path, sc, name="rppo")
    assert pol.recurrent and type(pol.model).__name__ == "RecurrentPPO"
    r1 = rollout(pol, sc, episodes=6, seed=3, multi_agent=multi)
    r2 = rollout(pol, sc, episodes=6, seed=3, multi_agent=multi)
    np.testing.assert_array_equal(r1.returns, r2.returns)  # deterministic playback
    # Batches of another size: the same episodes up to float32 LSTM round-off.
    r3 = rollout(pol, sc, episodes=6, seed=3, multi_agent=multi, num_envs=2)
    np.testing.assert_allclose(r1.returns, r3.returns, rtol=1e-5)
    shape = (6, sc.max_steps, 10) if multi else (6, sc.max_steps)
    assert r1.gains.shape == shape and np.all(np.isfinite(r1.returns))


def test_recurrent_ppo_resume_equals_uninterrupted(tmp_path, interrupt_at):
    env_id = "consensus_env/GainTuning-v0"
    full = train(_cfg(tmp_path / "full", env_id, "ring10", total_timesteps=800, n_envs=4))
    cfg = _cfg(
        tmp_path / "cut", env_id, "ring10", total_timesteps=800, n_envs=4, checkpoint_every=400
    )
    with pytest.raises(KeyboardInterrupt):
        train(cfg, callbacks=[interrupt_at(600)])
    resumed = train(cfg, resume=True)
    assert resumed.timesteps == full.timesteps
    import torch

    a = learner_class("recurrent_ppo").load(full.model_path, device="cpu").policy.state_dict()
    b = learner_class("recurrent_ppo").load(resumed.model_path, device="cpu").policy.state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_learner_errors():
    assert is_recurrent("recurrent_ppo") and not is_recurrent("ppo")
    with pytest.raises(ValueError, match="unknown algorithm"):
        learner_class("a2c")
    with pytest.raises(ValueError, match="supports"):
        TrainConfig(algo="sac", env_id="consensus_env/NoisyConsensus-v0").validate()
